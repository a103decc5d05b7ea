//! Study parameters: resolving a `(param, vehicle, wheel)` entry against the case, its valid
//! range, and setting a run's values on a copy of the case.
//!
//! Fit-named parameters go through [`ParameterSpace::apply`], so a study sets them exactly as a
//! fit would (road friction among them); the mass properties are set on the [`Case`] directly, rebuilding the
//! [`VehicleModel`] so that the derived static loads follow.

use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

use crate::case::Case;
use crate::document::{CaseSpec, ParamKind};
use crate::fit::space::{resolve_entry, Param, ParamTarget, ParameterSpace};
use crate::motion::VehicleModel;
use crate::study::spec::StudyParam;
use crate::validate::Problems;
use crate::vehicle::Wheel;

impl StudyParam {
    /// The study's own parameters, beyond the fit's.
    pub const CASE_PARAMS: [StudyParam; 3] = [StudyParam::MassKg, StudyParam::YawInertiaKgm2, StudyParam::CgHeightM];

    /// The JSON name (for a fit parameter, the fit's name).
    pub fn name(self) -> &'static str {
        match self {
            StudyParam::Fit(kind) => kind.name(),
            StudyParam::MassKg => "mass_kg",
            StudyParam::YawInertiaKgm2 => "yaw_inertia_kgm2",
            StudyParam::CgHeightM => "cg_height_m",
        }
    }

    /// The parameter with this JSON name: a fit name first, then the study's own.
    pub fn from_name(name: &str) -> Option<Self> {
        ParamKind::from_name(name)
            .map(StudyParam::Fit)
            .or_else(|| Self::CASE_PARAMS.into_iter().find(|p| p.name() == name))
    }

    /// Every JSON name, fit names first.
    pub fn names() -> &'static [&'static str] {
        static NAMES: OnceLock<Vec<&'static str>> = OnceLock::new();
        NAMES.get_or_init(|| {
            ParamKind::ALL.into_iter().map(StudyParam::Fit).chain(Self::CASE_PARAMS).map(Self::name).collect()
        })
    }

    /// The fit parameter, if it is one.
    pub fn fit_kind(self) -> Option<ParamKind> {
        match self {
            StudyParam::Fit(kind) => Some(kind),
            _ => None,
        }
    }

    /// The valid range in the parameter's unit, for this case: a fit parameter's widest bounds,
    /// with the impulse ratio narrowed to what the case's collision model accepts.
    pub fn limits(self, spec: &CaseSpec) -> (f64, f64) {
        match self {
            StudyParam::Fit(kind) => kind.limits_for(spec),
            StudyParam::MassKg => (1.0, 100_000.0),
            StudyParam::YawInertiaKgm2 => (1.0, 1.0e6),
            StudyParam::CgHeightM => (0.0, 3.0),
        }
    }
}

impl ParamTarget for StudyParam {
    fn name(self) -> &'static str {
        StudyParam::name(self)
    }
    fn per_vehicle(self) -> bool {
        match self {
            StudyParam::Fit(kind) => kind.per_vehicle(),
            StudyParam::MassKg | StudyParam::YawInertiaKgm2 | StudyParam::CgHeightM => true,
        }
    }
    fn takes_wheel(self) -> bool {
        self.fit_kind().is_some_and(ParamTarget::takes_wheel)
    }
    fn needs_collision(self) -> bool {
        self.fit_kind().is_some_and(ParamKind::needs_collision)
    }
}

impl Serialize for StudyParam {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for StudyParam {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Name;
        impl serde::de::Visitor<'_> for Name {
            type Value = StudyParam;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a study parameter name")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<StudyParam, E> {
                StudyParam::from_name(v).ok_or_else(|| E::unknown_variant(v, StudyParam::names()))
            }
        }
        deserializer.deserialize_str(Name)
    }
}

#[cfg(feature = "openapi")]
impl utoipa::PartialSchema for StudyParam {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        utoipa::openapi::ObjectBuilder::new()
            .schema_type(utoipa::openapi::schema::Type::String)
            .enum_values(Some(Self::names().iter().copied()))
            .description(Some(
                "A fit parameter name (`speed_mps` m/s, `course_deg` deg, `yaw_rate_dps` deg/s, `restitution`, \
                 `impulse_ratio`, `collision_point_offset_m` m, `normal_deg` deg, `steering_wheel_deg` deg, \
                 `steering_rise_s` s, `brake_factor` with a `wheel`, `friction` (road µ)), or `mass_kg` kg, \
                 `yaw_inertia_kgm2` kg·m², `cg_height_m` m. Per-vehicle parameters need a `vehicle`.",
            ))
            .into()
    }
}

#[cfg(feature = "openapi")]
impl utoipa::ToSchema for StudyParam {}

/// A resolved study parameter.
#[derive(Clone, Debug, PartialEq)]
pub struct ResolvedParam {
    /// What it sets.
    pub param: StudyParam,
    /// Vehicle index (per-vehicle parameters).
    pub vehicle: Option<usize>,
    /// Wheel (brake factors).
    pub wheel: Option<Wheel>,
    /// Valid range in the parameter's unit.
    pub min: f64,
    /// Upper end of the valid range.
    pub max: f64,
    /// CSV column: `param`, `param:vehicle` or `brake_factor:vehicle:wheel`.
    pub column: String,
}

impl ResolvedParam {
    /// Clamp `v` into the valid range.
    pub fn clamp(&self, v: f64) -> f64 {
        v.clamp(self.min, self.max)
    }
}

/// Resolve one entry at JSON pointer `base` (its `param`, `vehicle` and `wheel` fields).
pub fn resolve(
    param: StudyParam,
    vehicle: Option<&str>,
    wheel: Option<Wheel>,
    spec: &CaseSpec,
    base: &str,
    problems: &mut Problems,
) -> Option<ResolvedParam> {
    if param.fit_kind().is_some_and(ParamKind::per_obstacle) {
        problems.push(format!("{base}/param"), format!("{} is varied by fits only", param.name()));
        return None;
    }
    let index = resolve_entry(param, vehicle, wheel, spec, base, "/case/vehicles", problems)?;
    let mut column = param.name().to_string();
    if let Some(i) = index {
        column.push(':');
        column.push_str(&spec.vehicles[i].id);
    }
    if let Some(w) = wheel {
        column.push(':');
        column.push_str(w.name());
    }
    let (min, max) = param.limits(spec);
    Some(ResolvedParam { param, vehicle: index, wheel, min, max, column })
}

/// The parameters of a study, ready to set a run's values on the base case.
#[derive(Clone, Debug)]
pub struct Applier {
    /// The parameters, in study order.
    pub params: Vec<ResolvedParam>,
    /// The fit-named parameters as a fit parameter space.
    fit_space: ParameterSpace,
    /// Position in `params` of each of `fit_space`'s parameters.
    fit_index: Vec<usize>,
}

impl Applier {
    /// Prepare `params`; problems name `pointers[i]/param` for a parameter set twice.
    pub fn new(params: Vec<ResolvedParam>, pointers: &[String], problems: &mut Problems) -> Self {
        for (i, p) in params.iter().enumerate() {
            if params[..i].iter().any(|q| q.column == p.column) {
                problems.push(format!("{}/param", pointers[i]), format!("{} is set twice", p.column));
            }
        }
        let mut fit = Vec::new();
        let mut fit_index = Vec::new();
        for (i, p) in params.iter().enumerate() {
            if let Some(kind) = p.param.fit_kind() {
                fit.push(Param { kind, vehicle: p.vehicle, wheel: p.wheel, obstacle: None, min: p.min, max: p.max });
                fit_index.push(i);
            }
        }
        Self { params, fit_space: ParameterSpace { params: fit }, fit_index }
    }

    /// The base case with `values` (one per parameter, in the parameter's unit) set.
    pub fn apply(&self, base: &Case, values: &[f64]) -> Case {
        let fit_values: Vec<f64> = self.fit_index.iter().map(|&i| values[i]).collect();
        let mut case = self.fit_space.apply(base, &fit_values);
        let mut vehicles = None;
        for (p, &v) in self.params.iter().zip(values) {
            match p.param {
                StudyParam::MassKg | StudyParam::YawInertiaKgm2 | StudyParam::CgHeightM => {
                    let specs =
                        vehicles.get_or_insert_with(|| (case.spec.vehicles.clone(), vec![false; base.motions.len()]));
                    let i = p.vehicle.expect("resolved: per vehicle");
                    let s = &mut specs.0[i];
                    match p.param {
                        StudyParam::MassKg => s.mass_kg = v,
                        StudyParam::YawInertiaKgm2 => s.yaw_inertia_kgm2 = v,
                        _ => s.cg_height_m = Some(v),
                    }
                    specs.1[i] = true;
                }
                _ => {}
            }
        }
        // The model's static loads derive from mass and geometry: rebuild it rather than patch it.
        if let Some((specs, touched)) = vehicles {
            for (i, spec) in specs.iter().enumerate().filter(|(i, _)| touched[*i]) {
                case.motions[i].model = VehicleModel::new(spec);
            }
        }
        case
    }
}
