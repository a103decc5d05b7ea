//! Study parameters: resolving a `(param, vehicle, wheel)` entry against the case, its valid
//! range, and setting a run's values on a copy of the case.
//!
//! Fit-named parameters go through [`ParameterSpace::apply`], so a study sets them exactly as a
//! fit would; friction and the mass properties are set on the [`Case`] directly, rebuilding the
//! [`VehicleModel`] so that the derived static loads follow.

use crate::case::{Case, CaseSpec, ImpulseRatioSpec};
use crate::fit::space::{Param, ParamKind, ParameterSpace};
use crate::motion::VehicleModel;
use crate::study::spec::StudyParam;
use crate::validate::Problems;
use crate::vehicle::Wheel;

impl StudyParam {
    /// The JSON name.
    pub fn name(self) -> &'static str {
        match self.fit_kind() {
            Some(kind) => kind.name(),
            None => match self {
                StudyParam::Friction => "friction",
                StudyParam::MassKg => "mass_kg",
                StudyParam::YawInertiaKgm2 => "yaw_inertia_kgm2",
                _ => "cg_height_m",
            },
        }
    }

    /// The fit parameter of the same name, if there is one.
    pub fn fit_kind(self) -> Option<ParamKind> {
        Some(match self {
            StudyParam::SpeedMps => ParamKind::SpeedMps,
            StudyParam::CourseDeg => ParamKind::CourseDeg,
            StudyParam::YawRateDps => ParamKind::YawRateDps,
            StudyParam::Restitution => ParamKind::Restitution,
            StudyParam::ImpulseRatio => ParamKind::ImpulseRatio,
            StudyParam::CollisionPointOffsetM => ParamKind::CollisionPointOffsetM,
            StudyParam::NormalDeg => ParamKind::NormalDeg,
            StudyParam::SteeringWheelDeg => ParamKind::SteeringWheelDeg,
            StudyParam::SteeringRiseS => ParamKind::SteeringRiseS,
            StudyParam::BrakeFactor => ParamKind::BrakeFactor,
            StudyParam::Friction | StudyParam::MassKg | StudyParam::YawInertiaKgm2 | StudyParam::CgHeightM => {
                return None
            }
        })
    }

    fn per_vehicle(self) -> bool {
        !matches!(
            self,
            StudyParam::Restitution
                | StudyParam::ImpulseRatio
                | StudyParam::CollisionPointOffsetM
                | StudyParam::NormalDeg
                | StudyParam::Friction
        )
    }

    fn needs_collision(self) -> bool {
        matches!(
            self,
            StudyParam::Restitution
                | StudyParam::ImpulseRatio
                | StudyParam::CollisionPointOffsetM
                | StudyParam::NormalDeg
        )
    }

    /// The valid range in the parameter's unit, for this case (the impulse ratio's depends on the
    /// collision model).
    pub fn limits(self, spec: &CaseSpec) -> (f64, f64) {
        match self {
            StudyParam::SpeedMps => (0.0, 100.0),
            StudyParam::CourseDeg | StudyParam::NormalDeg | StudyParam::YawRateDps => (-3600.0, 3600.0),
            StudyParam::Restitution => (0.0, 1.0),
            StudyParam::ImpulseRatio => match spec.collision.as_ref().map(|c| (c.model, c.impulse_ratio)) {
                Some((crate::case::CollisionModelName::Brach, ImpulseRatioSpec::Value(_))) => (-5.0, 5.0),
                Some((_, ImpulseRatioSpec::FractionOfCritical { .. })) => (0.0, 1.0),
                _ => (0.0, 5.0),
            },
            StudyParam::CollisionPointOffsetM => (-5.0, 5.0),
            StudyParam::SteeringWheelDeg => (-1080.0, 1080.0),
            StudyParam::SteeringRiseS => (0.01, 5.0),
            StudyParam::BrakeFactor => (0.0, 1.0),
            StudyParam::Friction => (0.01, 2.0),
            StudyParam::MassKg => (1.0, 100_000.0),
            StudyParam::YawInertiaKgm2 => (1.0, 1.0e6),
            StudyParam::CgHeightM => (0.0, 3.0),
        }
    }
}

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
    let before = problems.0.len();
    let index = match (vehicle, param.per_vehicle()) {
        (Some(id), true) => match spec.vehicles.iter().position(|v| v.id == id) {
            Some(i) => Some(i),
            None => {
                problems.push(format!("{base}/vehicle"), format!("no vehicle with id \"{id}\" in /case/vehicles"));
                None
            }
        },
        (None, true) => {
            problems.push(format!("{base}/vehicle"), format!("{} needs a vehicle", param.name()));
            None
        }
        (Some(_), false) => {
            problems.push(format!("{base}/vehicle"), format!("{} is not per vehicle", param.name()));
            None
        }
        (None, false) => None,
    };
    match (param, wheel) {
        (StudyParam::BrakeFactor, None) => problems.push(format!("{base}/wheel"), "brake_factor needs a wheel"),
        (StudyParam::BrakeFactor, Some(_)) | (_, None) => {}
        (_, Some(_)) => problems.push(format!("{base}/wheel"), "only brake_factor takes a wheel"),
    }
    if param.needs_collision() && spec.collision.is_none() {
        problems.push(format!("{base}/param"), format!("{} needs a collision block in the case", param.name()));
    }
    if problems.0.len() > before {
        return None;
    }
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
                fit.push(Param { kind, vehicle: p.vehicle, wheel: p.wheel, min: p.min, max: p.max });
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
                StudyParam::Friction => case.friction = v,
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
