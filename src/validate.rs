//! Input problems, each naming the JSON pointer (RFC 6901) of the offending field.

use serde::Serialize;

/// One invalid field: where it is and what is wrong with it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct FieldProblem {
    /// JSON pointer of the field in the submitted document, e.g. `/vehicles/0/mass_kg`.
    pub pointer: String,
    /// What is wrong, in words a user can act on.
    pub detail: String,
}

impl std::fmt::Display for FieldProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let pointer = if self.pointer.is_empty() { "/" } else { &self.pointer };
        write!(f, "{pointer}: {}", self.detail)
    }
}

/// The valid range of a number: `[min, max]`, or `(min, max]` when `min_exclusive`. The
/// validation and `GET /v1/limits` (which the web page sets its sliders from) read the same
/// constants of this type.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    /// Smallest valid value (itself invalid when `min_exclusive`).
    pub min: f64,
    /// Largest valid value.
    pub max: f64,
    /// True when `min` itself is outside the range.
    pub min_exclusive: bool,
}

impl Bounds {
    /// `[min, max]`.
    pub const fn closed(min: f64, max: f64) -> Self {
        Self { min, max, min_exclusive: false }
    }

    /// `(min, max]`.
    pub const fn above(min: f64, max: f64) -> Self {
        Self { min, max, min_exclusive: true }
    }

    /// `[−limit, limit]`.
    pub const fn symmetric(limit: f64) -> Self {
        Self::closed(-limit, limit)
    }
}

/// Every problem found in one document; an empty list means valid.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(transparent)]
pub struct Problems(pub Vec<FieldProblem>);

impl Problems {
    /// Record a problem at `pointer`.
    pub fn push(&mut self, pointer: impl Into<String>, detail: impl Into<String>) {
        self.0.push(FieldProblem { pointer: pointer.into(), detail: detail.into() });
    }

    /// True when nothing is wrong.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Require a finite number in `[min, max]` (both inclusive).
    pub fn range(&mut self, pointer: &str, value: f64, min: f64, max: f64, unit: &str) {
        if !value.is_finite() {
            self.push(pointer, "must be a finite number");
        } else if value < min || value > max {
            self.push(pointer, format!("{value} {unit} is outside the valid range [{min}, {max}] {unit}"));
        }
    }

    /// Require a finite number strictly above `min` and at most `max`.
    pub fn above(&mut self, pointer: &str, value: f64, min: f64, max: f64, unit: &str) {
        if !value.is_finite() {
            self.push(pointer, "must be a finite number");
        } else if value <= min || value > max {
            self.push(pointer, format!("{value} {unit} is outside the valid range ({min}, {max}] {unit}"));
        }
    }

    /// Require a finite number inside `bounds` ([`Self::range`] or [`Self::above`]).
    pub fn within(&mut self, pointer: &str, value: f64, bounds: Bounds, unit: &str) {
        if bounds.min_exclusive {
            self.above(pointer, value, bounds.min, bounds.max, unit);
        } else {
            self.range(pointer, value, bounds.min, bounds.max, unit);
        }
    }

    /// Require a finite number (any value).
    pub fn finite(&mut self, pointer: &str, value: f64) {
        if !value.is_finite() {
            self.push(pointer, "must be a finite number");
        }
    }

    /// `Ok(())` when empty, the problems otherwise.
    pub fn into_result(self) -> Result<(), Problems> {
        if self.is_empty() {
            Ok(())
        } else {
            Err(self)
        }
    }
}

impl std::fmt::Display for Problems {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, p) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{p}")?;
        }
        Ok(())
    }
}

impl std::error::Error for Problems {}
