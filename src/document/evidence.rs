//! The `evidence` block of a case document as submitted (degrees, JSON names).
//! [`crate::evidence::Evidence::new`] validates it into SI form.

use serde::{Deserialize, Serialize};
use strum::{EnumString, IntoStaticStr, VariantArray};

use crate::vehicle::Wheel;

/// Measurement σ of each position coordinate of a pose when the item gives none, m: a rest or
/// intermediate CG position located from a scene survey and the vehicle's outline.
pub const DEFAULT_SIGMA_POSITION_M: f64 = 0.15;
/// Measurement σ of a pose heading when the item gives none, degrees.
pub const DEFAULT_SIGMA_HEADING_DEG: f64 = 1.5;
/// Measurement σ of a tyre mark's RMS distance when the mark gives none, m.
pub const DEFAULT_SIGMA_MARK_M: f64 = 0.15;
/// Measurement σ of an EDR value when the target gives none, m/s (≈ 1.1 mph).
pub const DEFAULT_SIGMA_EDR_MPS: f64 = 0.5;

fn default_weight() -> f64 {
    1.0
}

fn default_true() -> bool {
    true
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// The case's `evidence` block. Every list defaults to empty.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct EvidenceSpec {
    /// Rest poses, at most one per vehicle.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rest: Vec<RestEvidence>,
    /// Intermediate poses without times, matched to the closest simulated pose.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub intermediate: Vec<IntermediateEvidence>,
    /// Match each vehicle's intermediate poses in the listed order (t_1 ≤ t_2 ≤ …). Default true.
    #[serde(default = "default_true")]
    pub ordered: bool,
    /// Tyre-mark polylines.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub tire_marks: Vec<TireMarkEvidence>,
    /// Event-data-recorder targets.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub edr: Vec<EdrEvidence>,
}

impl Default for EvidenceSpec {
    fn default() -> Self {
        Self { rest: Vec::new(), intermediate: Vec::new(), ordered: true, tire_marks: Vec::new(), edr: Vec::new() }
    }
}

/// A vehicle's rest pose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct RestEvidence {
    /// Vehicle id.
    pub vehicle: String,
    /// CG position [x, y], m, world frame. Valid ±1e6 m.
    pub position_m: [f64; 2],
    /// Heading, degrees CCW from +X, unwrapped (470 = one turn plus 110). Optional: without it
    /// the pose has no heading term. Valid ±7200°.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading_deg: Option<f64>,
    /// True when the heading is known only modulo 360° (then differences are wrapped). Default false.
    #[serde(default, skip_serializing_if = "is_false")]
    pub heading_wrap: bool,
    /// Weight of each of the pose's terms, dimensionless. Default 1; valid [0, 1000].
    #[serde(default = "default_weight")]
    pub weight: f64,
    /// Measurement standard deviation of each position coordinate, m (the posterior's Gaussian
    /// likelihood, physics.md §13.1). Default [`DEFAULT_SIGMA_POSITION_M`]; valid (0, 100].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_position_m: Option<f64>,
    /// Measurement standard deviation of the heading, degrees. Default
    /// [`DEFAULT_SIGMA_HEADING_DEG`]; valid (0, 180].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_heading_deg: Option<f64>,
}

/// A pose the vehicle passed through, without a time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct IntermediateEvidence {
    /// Vehicle id.
    pub vehicle: String,
    /// CG position [x, y], m, world frame. Valid ±1e6 m.
    pub position_m: [f64; 2],
    /// Heading, degrees CCW from +X. Optional: without it neither matching nor the error use a
    /// heading. Matching compares it wrapped; the scale Ψ_v uses it unwrapped. Valid ±7200°.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading_deg: Option<f64>,
    /// Weight of each of the pose's terms, dimensionless. Default 1; valid [0, 1000].
    #[serde(default = "default_weight")]
    pub weight: f64,
    /// Measurement standard deviation of each position coordinate, m. Default
    /// [`DEFAULT_SIGMA_POSITION_M`]; valid (0, 100].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_position_m: Option<f64>,
    /// Measurement standard deviation of the heading, degrees. Default
    /// [`DEFAULT_SIGMA_HEADING_DEG`]; valid (0, 180].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_heading_deg: Option<f64>,
}

/// A tyre-mark polyline, with its vehicle and wheel if known.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct TireMarkEvidence {
    /// Vehicle id; absent when unknown (then every vehicle's wheels are candidates).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<String>,
    /// Wheel; absent when unknown (then all four wheels of the candidate vehicles are tried).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wheel: Option<Wheel>,
    /// Polyline points [[x, y], …], m, world frame; at least 2, not all equal, total length
    /// ≤ 1000 m. Valid ±1e6 m.
    pub points_m: Vec<[f64; 2]>,
    /// Weight of the mark's term, dimensionless. Default 1; valid [0, 1000].
    #[serde(default = "default_weight")]
    pub weight: f64,
    /// Measurement standard deviation of the mark's RMS distance to its wheel path, m. Default
    /// [`DEFAULT_SIGMA_MARK_M`]; valid (0, 100].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_m: Option<f64>,
}

/// Which recorded quantity an EDR target constrains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, IntoStaticStr, EnumString, VariantArray)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum EdrQuantity {
    /// Pre-impact CG speed, m/s.
    ImpactSpeedMps,
    /// Magnitude of the CG velocity change ΔV, m/s.
    DeltaVMps,
    /// ΔV along the vehicle's x (forward) axis at impact, m/s.
    DeltaVLongitudinalMps,
    /// ΔV along the vehicle's y (left) axis at impact, m/s.
    DeltaVLateralMps,
}

impl EdrQuantity {
    /// The JSON name (`impact_speed_mps`, …).
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// True for the signed ΔV components (valid [−100, 100] m/s rather than [0, 100]).
    pub fn is_signed(self) -> bool {
        matches!(self, EdrQuantity::DeltaVLongitudinalMps | EdrQuantity::DeltaVLateralMps)
    }
}

/// An event-data-recorder target.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct EdrEvidence {
    /// Vehicle id.
    pub vehicle: String,
    /// The recorded quantity.
    pub quantity: EdrQuantity,
    /// Recorded value, m/s. Valid [0, 100] for speeds and ΔV magnitudes, [−100, 100] for components.
    pub value: f64,
    /// Deviation that costs nothing, m/s. Default 0; valid [0, 100].
    #[serde(default)]
    pub tolerance: f64,
    /// Weight of the target's term, dimensionless. Default 1; valid [0, 1000].
    #[serde(default = "default_weight")]
    pub weight: f64,
    /// Measurement standard deviation of the recorded value, in its unit (m/s). Default
    /// [`DEFAULT_SIGMA_EDR_MPS`]; valid (0, 100].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_mps: Option<f64>,
}
