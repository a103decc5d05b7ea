//! The case document (`crashfit.case/1`) as submitted: vehicles, motions, the collision and the
//! numerical settings, with the `evidence` and `fit` blocks of [`super::evidence`] and
//! [`super::fit`]. [`crate::case`] validates it and turns it into SI form.

use serde::{Deserialize, Serialize};

use super::evidence::EvidenceSpec;
use super::fit::FitSpec;
use crate::motion::RunoutSettings;
use crate::vehicle::VehicleSpec;

/// The case format identifier.
pub const CASE_FORMAT: &str = "crashfit.case/1";

/// Road surface.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct RoadSpec {
    /// Tyre–road friction coefficient µ, dimensionless. Required; valid (0, 2].
    pub friction: f64,
}

/// A vehicle's state at the instant of impact (for a run-out case: just after it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct AtImpactSpec {
    /// CG position [x, y], m, world frame.
    pub position_m: [f64; 2],
    /// Heading, degrees CCW from +X (east).
    pub heading_deg: f64,
    /// CG speed, m/s. Valid [0, 100].
    pub speed_mps: f64,
    /// Direction of the CG velocity, degrees CCW from +X. Default: the heading.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub course_deg: Option<f64>,
    /// Yaw rate, deg/s, CCW positive. Default 0; valid [−3600, 3600].
    #[serde(default)]
    pub yaw_rate_dps: f64,
}

/// Brake factor per wheel, fraction of µ·F_z requested as braking force; 1 = locked.
/// Each defaults to 0 (the rolling-resistance floor `simulation.min_brake_factor` still applies);
/// valid [0, 1].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct BrakeFactorsSpec {
    /// Front left.
    #[serde(default)]
    pub front_left: f64,
    /// Front right.
    #[serde(default)]
    pub front_right: f64,
    /// Rear left.
    #[serde(default)]
    pub rear_left: f64,
    /// Rear right.
    #[serde(default)]
    pub rear_right: f64,
}

impl BrakeFactorsSpec {
    /// The four factors in [`crate::vehicle::Wheel::ALL`] order.
    pub fn to_array(&self) -> [f64; 4] {
        [self.front_left, self.front_right, self.rear_left, self.rear_right]
    }
}

/// What acts on a vehicle after impact.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct AfterImpactSpec {
    /// Brake factors per wheel.
    #[serde(default)]
    pub brake_factors: BrakeFactorsSpec,
    /// Steering-wheel programme: `[time_after_impact_s, angle_deg]` points with strictly
    /// increasing times ≥ 0, linear between points and held after the last. Angle CCW (left)
    /// positive; divided by `steering_ratio` for the front road wheels. Default: straight ahead.
    #[serde(default)]
    pub steering_wheel_deg: Vec<[f64; 2]>,
}

/// One vehicle's motion inputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct MotionSpec {
    /// Id of the vehicle in `vehicles`.
    pub vehicle: String,
    /// State at impact.
    pub at_impact: AtImpactSpec,
    /// Brakes and steering after impact.
    #[serde(default)]
    pub after_impact: AfterImpactSpec,
}

/// Which collision model (`collision.model`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum CollisionModelName {
    /// Kudlich–Slibar (default): the impulse ratio is a friction bound.
    #[default]
    KudlichSlibar,
    /// Brach planar impact mechanics: the impulse ratio J_t/J_n is prescribed.
    Brach,
}

/// The impulse ratio: a number, or (Brach only) a fraction of the critical ratio µ0.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(untagged)]
pub enum ImpulseRatioSpec {
    /// Kudlich–Slibar: the friction bound µ ≥ 0 on |J_t|/J_n (valid [0, 5]). Brach: µ_B, signed
    /// in the contact frame (t̂ = n̂ rotated 90° CCW), valid [−5, 5].
    Value(f64),
    /// Brach only: µ_B = f·µ0, f ∈ [0, 1]; 1 ("100 % of critical") leaves no tangential slip.
    FractionOfCritical {
        /// The fraction f.
        fraction_of_critical: f64,
    },
}

/// The collision configuration (`collision`). Positions and headings come from
/// `motion[].at_impact`; vehicle 1 is `vehicles[0]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct CollisionSpec {
    /// The model. Default `kudlich_slibar`.
    #[serde(default)]
    pub model: CollisionModelName,
    /// Impulse point C [x, y], m, world frame.
    pub point_m: [f64; 2],
    /// Direction of the contact normal, degrees CCW from +X, pointing from vehicle 1 into
    /// vehicle 2. Give exactly one of `normal_deg`, `normal` and `tangent_deg`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal_deg: Option<f64>,
    /// The contact normal as a vector [x, y] (any non-zero length), from vehicle 1 into vehicle 2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal: Option<[f64; 2]>,
    /// Direction of the contact plane, degrees; the normal is the perpendicular pointing towards
    /// vehicle 2's CG.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tangent_deg: Option<f64>,
    /// Restitution e, dimensionless. Valid [0, 1]; above 0.5 is accepted with a warning.
    pub restitution: f64,
    /// Impulse ratio (see [`ImpulseRatioSpec`]).
    pub impulse_ratio: ImpulseRatioSpec,
    /// The impulse parameters of later contacts between the two vehicles during the run-out
    /// (secondary impacts, physics.md §14). Default restitution 0.1, impulse ratio 0.5.
    #[serde(default)]
    pub secondary: SecondarySpec,
}

/// The impulse parameters of secondary vehicle–vehicle impacts (`collision.secondary`); the
/// model is the collision's.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct SecondarySpec {
    /// Restitution e of a secondary impact. Default 0.1; valid [0, 1].
    pub restitution: f64,
    /// Impulse ratio of a secondary impact: the Kudlich–Slibar friction bound µ on |J_t|/J_n
    /// (valid [0, 5]), or for `brach` the fraction of the critical ratio µ0 (valid [0, 1]; the
    /// contact frame of a later contact has no prescribed sign). Default 0.5.
    pub impulse_ratio: f64,
}

impl Default for SecondarySpec {
    fn default() -> Self {
        Self {
            restitution: crate::motion::joint::DEFAULT_SECONDARY_RESTITUTION,
            impulse_ratio: crate::motion::joint::DEFAULT_SECONDARY_IMPULSE_RATIO,
        }
    }
}

/// A fixed obstacle (`obstacles[]`): a segment (wall, barrier, kerb line) given by `from_m` and
/// `to_m`, or a circle (pole, tree) given by `center_m` and `radius_m`. Infinitely massive; a
/// vehicle's outline that reaches it receives a Kudlich–Slibar impulse (physics.md §12).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// Unique id, named by `impacts[].obstacle` and by `fit.vary[].obstacle`.
    pub id: String,
    /// Segment: one end [x, y], m, world frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from_m: Option<[f64; 2]>,
    /// Segment: the other end [x, y], m (the segment has positive length).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub to_m: Option<[f64; 2]>,
    /// Circle: centre [x, y], m, world frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center_m: Option<[f64; 2]>,
    /// Circle: radius, m. Valid (0, 50].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius_m: Option<f64>,
    /// Restitution e of an impact against the obstacle. Valid [0, 1].
    pub restitution: f64,
    /// Kudlich–Slibar impulse ratio (friction bound µ on |J_t|/J_n) of an impact against the
    /// obstacle. Valid [0, 5].
    pub impulse_ratio: f64,
}

/// How run-outs are integrated (`simulation.integrator`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum IntegratorName {
    /// Classical RK4 at the fixed step `time_step_s` (default; physics.md §7, the reference).
    #[default]
    Rk4,
    /// Error-controlled Bogacki–Shampine 3(2) steps (10⁻⁴ to 0.05 s) keeping each step's local
    /// position error below `tolerance_m`; first step `time_step_s`. Several times faster; see
    /// docs/physics-notes.md for its agreement with RK4.
    Adaptive,
}

/// Numerical settings (`simulation`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct SimulationSpec {
    /// Simulated-time limit per run-out, s. Default 30; valid (0, 120].
    pub max_time_s: f64,
    /// RK4 step, s. Default 0.001; valid [1e-5, 0.002].
    pub time_step_s: f64,
    /// Quasi-static load transfer from CG height. Default true (false: static loads).
    pub load_transfer: bool,
    /// Rolling-resistance floor applied to every brake factor. Default 0.01; valid [0, 1].
    pub min_brake_factor: f64,
    /// Interval between trajectory samples, s. Default 0.01; valid [time_step_s, 1].
    pub trajectory_interval_s: f64,
    /// Time integration, `rk4` (default) or `adaptive`.
    pub integrator: IntegratorName,
    /// Local error bound per adaptive step on the CG position, m (`adaptive` only). Default 1e-5;
    /// valid [1e-7, 1e-2].
    pub tolerance_m: f64,
    /// Secondary impacts: the two vehicles of a collision are run out together and cannot pass
    /// through each other (physics.md §14). Default true; false runs them out independently.
    pub secondary_impacts: bool,
}

/// Default [`SimulationSpec::tolerance_m`], m: agrees with RK4 at a quarter of its 1 ms step to
/// under a millimetre on the shipped cases.
pub const DEFAULT_ADAPTIVE_TOLERANCE_M: f64 = 1e-5;

impl Default for SimulationSpec {
    fn default() -> Self {
        let d = RunoutSettings::default();
        Self {
            max_time_s: d.max_time_s,
            time_step_s: d.time_step_s,
            load_transfer: d.load_transfer,
            min_brake_factor: d.min_brake_factor,
            trajectory_interval_s: d.trajectory_interval_s,
            integrator: IntegratorName::Rk4,
            tolerance_m: DEFAULT_ADAPTIVE_TOLERANCE_M,
            secondary_impacts: d.secondary_impacts,
        }
    }
}

impl SimulationSpec {
    /// The run-out settings these stand for.
    pub fn settings(&self) -> RunoutSettings {
        RunoutSettings {
            time_step_s: self.time_step_s,
            max_time_s: self.max_time_s,
            load_transfer: self.load_transfer,
            min_brake_factor: self.min_brake_factor,
            trajectory_interval_s: self.trajectory_interval_s,
            integrator: match self.integrator {
                IntegratorName::Rk4 => crate::motion::Integrator::Rk4,
                IntegratorName::Adaptive => crate::motion::Integrator::Adaptive { tolerance_m: self.tolerance_m },
            },
            record_wheel_paths: true,
            secondary_impacts: self.secondary_impacts,
        }
    }
}

/// A whole case as submitted (`crashfit.case/1`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct CaseSpec {
    /// Must be `crashfit.case/1`.
    pub format: String,
    /// Free-text name.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Road surface.
    pub road: RoadSpec,
    /// The vehicles; `vehicles[0]` is vehicle 1 of the collision.
    pub vehicles: Vec<VehicleSpec>,
    /// The collision; absent for a run-out case (then `at_impact` is the post-impact state).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub collision: Option<CollisionSpec>,
    /// Motion inputs, one per vehicle.
    pub motion: Vec<MotionSpec>,
    /// Fixed obstacles the vehicles may run into after impact (walls, barriers, poles, trees).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub obstacles: Vec<ObstacleSpec>,
    /// Numerical settings.
    #[serde(default)]
    pub simulation: SimulationSpec,
    /// Scene evidence the fit matches.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evidence: Option<EvidenceSpec>,
    /// What to fit (`crashfit fit`, `POST /v1/fits`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitSpec>,
    /// Uncertain inputs and sampler limits of the posterior (`crashfit uncertainty`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<crate::document::UncertaintySpec>,
}

impl CaseSpec {
    /// The motion entry of vehicle `index` (a validated case has one per vehicle).
    pub fn motion_of(&self, index: usize) -> &MotionSpec {
        let id = &self.vehicles[index].id;
        self.motion.iter().find(|m| &m.vehicle == id).expect("validated: every vehicle has motion")
    }
}
