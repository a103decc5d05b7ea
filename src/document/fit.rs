//! The `fit` block of a case document (`crashfit fit`, `POST /v1/fits`): which parameters to vary
//! and the search's limits. [`crate::fit::validate_fit`] checks it against its case.

use serde::{Deserialize, Serialize};
use strum::{EnumString, IntoStaticStr, VariantArray};

use crate::vehicle::Wheel;

/// `fit.time_limit_s` when absent, s.
pub const DEFAULT_TIME_LIMIT_S: f64 = 60.0;
/// `fit.max_evaluations` when absent.
pub const DEFAULT_MAX_EVALUATIONS: u64 = 60_000;

fn default_time_limit() -> f64 {
    DEFAULT_TIME_LIMIT_S
}
fn default_max_evaluations() -> u64 {
    DEFAULT_MAX_EVALUATIONS
}
fn default_within() -> f64 {
    0.5
}

/// The `fit` block of a case.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct FitSpec {
    /// The parameters to vary, with bounds in their own units. At least one.
    pub vary: Vec<VarySpec>,
    /// Seed of the search's random streams. Default 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Wall-clock limit, s. Default 60; valid (0, 3600].
    #[serde(default = "default_time_limit")]
    pub time_limit_s: f64,
    /// Evaluation limit over all stages. Default 60,000; valid [10, 10⁷].
    #[serde(default = "default_max_evaluations")]
    pub max_evaluations: u64,
    /// Margin of the near-optimal set above the best error, percentage points. Default 0.5;
    /// valid (0, 100].
    #[serde(default = "default_within")]
    pub near_optimal_within_percent: f64,
    /// Extra Nelder–Mead-only starting points, each a list of physical values in `vary` order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub starts: Vec<Vec<f64>>,
}

/// Which quantity a `fit.vary` entry varies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, IntoStaticStr, EnumString, VariantArray)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum ParamKind {
    /// Pre-impact CG speed of a vehicle, m/s (run-out case: post-impact speed).
    SpeedMps,
    /// Direction of a vehicle's CG velocity, degrees CCW from +X (absolute bounds).
    CourseDeg,
    /// A vehicle's yaw rate at impact, deg/s (absolute bounds).
    YawRateDps,
    /// Restitution e.
    Restitution,
    /// Impulse ratio: the Kudlich–Slibar bound µ, Brach's signed µ_B, or Brach's fraction of
    /// critical, whichever the case uses.
    ImpulseRatio,
    /// Shift of the impulse point along the nominal contact tangent (n̂ rotated 90° CCW), m.
    CollisionPointOffsetM,
    /// Direction of the contact normal, degrees CCW from +X (absolute bounds).
    NormalDeg,
    /// Final angle of a vehicle's steering-wheel programme, degrees (shape kept; a case without a
    /// programme gets the ramp [(0, 0), (0.25 s, A)]).
    SteeringWheelDeg,
    /// Time of the programme's last point, s (shape scaled in time).
    SteeringRiseS,
    /// Brake factor of one wheel of a vehicle.
    BrakeFactor,
    /// Road friction coefficient µ, dimensionless.
    Friction,
    /// Restitution e of an obstacle (the entry names its `obstacle`).
    ObstacleRestitution,
    /// Kudlich–Slibar impulse ratio µ of an obstacle (the entry names its `obstacle`).
    ObstacleImpulseRatio,
    /// Restitution e of the secondary vehicle–vehicle impacts (`collision.secondary`).
    SecondaryRestitution,
    /// Impulse ratio of the secondary impacts: the Kudlich–Slibar bound µ, or Brach's fraction of
    /// critical (`collision.secondary`).
    SecondaryImpulseRatio,
}

impl ParamKind {
    /// Every kind, in declaration order.
    pub const ALL: [ParamKind; 15] = [
        ParamKind::SpeedMps,
        ParamKind::CourseDeg,
        ParamKind::YawRateDps,
        ParamKind::Restitution,
        ParamKind::ImpulseRatio,
        ParamKind::CollisionPointOffsetM,
        ParamKind::NormalDeg,
        ParamKind::SteeringWheelDeg,
        ParamKind::SteeringRiseS,
        ParamKind::BrakeFactor,
        ParamKind::Friction,
        ParamKind::ObstacleRestitution,
        ParamKind::ObstacleImpulseRatio,
        ParamKind::SecondaryRestitution,
        ParamKind::SecondaryImpulseRatio,
    ];

    /// The kind with this JSON name.
    pub fn from_name(name: &str) -> Option<Self> {
        name.parse().ok()
    }

    /// The JSON name.
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// True when an entry names a `vehicle`.
    pub fn per_vehicle(self) -> bool {
        matches!(
            self,
            ParamKind::SpeedMps
                | ParamKind::CourseDeg
                | ParamKind::YawRateDps
                | ParamKind::SteeringWheelDeg
                | ParamKind::SteeringRiseS
                | ParamKind::BrakeFactor
        )
    }

    /// True when an entry names an `obstacle`.
    pub fn per_obstacle(self) -> bool {
        matches!(self, ParamKind::ObstacleRestitution | ParamKind::ObstacleImpulseRatio)
    }

    /// True when the parameter belongs to the collision, so the case needs a `collision` block.
    pub fn needs_collision(self) -> bool {
        matches!(
            self,
            ParamKind::Restitution
                | ParamKind::ImpulseRatio
                | ParamKind::CollisionPointOffsetM
                | ParamKind::NormalDeg
                | ParamKind::SecondaryRestitution
                | ParamKind::SecondaryImpulseRatio
        )
    }

    /// The bounds a `fit.vary` entry (or a study's range) of this parameter may take in case
    /// `spec`: [`Self::limits`], with the impulse ratios narrowed to what the case's collision
    /// model accepts. The primary ratio: Kudlich–Slibar's friction bound in [0, 5], Brach's signed
    /// ratio in [−5, 5], a fraction of the critical ratio in [0, 1]; the secondary ratio: [0, 5]
    /// for Kudlich–Slibar, a fraction of the critical ratio in [0, 1] for Brach. Obstacle impulses
    /// are Kudlich–Slibar's whatever the collision model, [0, 5].
    pub fn limits_for(self, spec: &crate::document::CaseSpec) -> (f64, f64) {
        use crate::case::CollisionModelName;
        use crate::document::ImpulseRatioSpec;
        match self {
            ParamKind::ImpulseRatio => match spec.collision.as_ref().map(|c| (c.model, c.impulse_ratio)) {
                Some((CollisionModelName::Brach, ImpulseRatioSpec::Value(_))) => (-5.0, 5.0),
                Some((_, ImpulseRatioSpec::FractionOfCritical { .. })) => (0.0, 1.0),
                _ => (0.0, 5.0),
            },
            ParamKind::SecondaryImpulseRatio => match spec.collision.as_ref().map(|c| c.model) {
                Some(CollisionModelName::Brach) => (0.0, 1.0),
                _ => (0.0, 5.0),
            },
            kind => kind.limits(),
        }
    }

    /// The widest bounds accepted, in the parameter's unit.
    pub fn limits(self) -> (f64, f64) {
        match self {
            ParamKind::SpeedMps => (0.0, 100.0),
            ParamKind::CourseDeg | ParamKind::NormalDeg => (-3600.0, 3600.0),
            ParamKind::YawRateDps => (-3600.0, 3600.0),
            ParamKind::Restitution => (0.0, 1.0),
            ParamKind::ImpulseRatio => (-5.0, 5.0),
            ParamKind::CollisionPointOffsetM => (-5.0, 5.0),
            ParamKind::SteeringWheelDeg => (-1080.0, 1080.0),
            ParamKind::SteeringRiseS => (0.01, 5.0),
            ParamKind::BrakeFactor => (0.0, 1.0),
            ParamKind::Friction => (0.01, 2.0),
            ParamKind::ObstacleRestitution => (0.0, 1.0),
            ParamKind::ObstacleImpulseRatio => (0.0, 5.0),
            ParamKind::SecondaryRestitution => (0.0, 1.0),
            ParamKind::SecondaryImpulseRatio => (0.0, 5.0),
        }
    }
}

/// One `fit.vary` entry.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct VarySpec {
    /// The parameter.
    pub param: ParamKind,
    /// Vehicle id, for per-vehicle parameters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<String>,
    /// Wheel, for `brake_factor`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wheel: Option<Wheel>,
    /// Obstacle id (`obstacles[].id`), for `obstacle_restitution` and `obstacle_impulse_ratio`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obstacle: Option<String>,
    /// Lower bound, in the parameter's unit.
    pub min: f64,
    /// Upper bound, in the parameter's unit; must exceed `min`.
    pub max: f64,
}
