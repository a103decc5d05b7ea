//! `GET /v1/limits`: the valid ranges and defaults of the values the web page edits, built from
//! the constants the validation itself uses ([`crate::case`], [`crate::fit`]) and this server's
//! caps ([`Limits`]), so that the page never restates them.

use axum::extract::State;
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

use crate::case::{
    ANGLE_DEG, BRAKE_FACTOR, FRACTION_OF_CRITICAL, IMPULSE_RATIO_BRACH, IMPULSE_RATIO_KUDLICH_SLIBAR,
    MAX_SIMULATED_STEPS, MAX_TRAJECTORY_SAMPLES, RESTITUTION, SPEED_MPS, STEERING_TIME_S, YAW_RATE_DPS,
};
use crate::fit::{
    DEFAULT_MAX_EVALUATIONS, DEFAULT_TIME_LIMIT_S, MAX_MAX_EVALUATIONS, MIN_MAX_EVALUATIONS, TIME_LIMIT_S,
};
use crate::validate::Bounds;

use super::error::Problem;
use super::{AppState, Limits};

/// A valid range: `[min, max]`, or `(min, max]` when `min_exclusive`; values outside it are
/// answered with a 422 naming the field.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct Range {
    /// Smallest valid value (itself invalid when `min_exclusive` is true).
    pub min: f64,
    /// Largest valid value.
    pub max: f64,
    /// True when `min` itself is invalid. Absent when false.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub min_exclusive: bool,
    /// The value used when the field is absent; absent for required fields.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub default: Option<f64>,
}

impl Range {
    fn of(b: Bounds) -> Self {
        Self { min: b.min, max: b.max, min_exclusive: b.min_exclusive, default: None }
    }

    fn with_default(self, default: f64) -> Self {
        Self { default: Some(default), ..self }
    }
}

/// `collision.impulse_ratio` as a number, per model.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct ImpulseRatioRanges {
    /// Kudlich–Slibar: the friction bound µ ≥ 0.
    pub kudlich_slibar: Range,
    /// Brach: µ_B, signed in the contact frame.
    pub brach: Range,
}

/// Ranges of a case's values (`crashfit.case/1`), as the validation checks them.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct CaseLimits {
    /// `motion[].at_impact.speed_mps`, m/s.
    pub speed_mps: Range,
    /// `motion[].at_impact.yaw_rate_dps`, deg/s.
    pub yaw_rate_dps: Range,
    /// Every angle, deg: headings and courses at impact, `collision.normal_deg`, `tangent_deg`,
    /// steering-wheel angles.
    pub angle_deg: Range,
    /// `collision.restitution`.
    pub restitution: Range,
    /// `collision.impulse_ratio` as a number.
    pub impulse_ratio: ImpulseRatioRanges,
    /// `collision.impulse_ratio.fraction_of_critical` (Brach).
    pub fraction_of_critical: Range,
    /// `motion[].after_impact.brake_factors.*`.
    pub brake_factor: Range,
    /// Times of `motion[].after_impact.steering_wheel_deg` points, s after impact.
    pub steering_time_s: Range,
}

/// Ranges and defaults of a `fit` block on this server: the library's range, capped by the
/// server's `--max-fit-evaluations` and `--max-fit-time-s`.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct FitLimits {
    /// `fit.max_evaluations`.
    pub max_evaluations: Range,
    /// `fit.time_limit_s`, s.
    pub time_limit_s: Range,
}

/// The cost budget of one simulation (of a case, and of every run of a fit or a study): beyond
/// it a request is a 422 naming the setting that drives the cost.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct SimulationLimits {
    /// Integration steps a simulation may plan, summed over its vehicles (`max_time_s /
    /// time_step_s` each; `adaptive`: at its smallest step, 1e-4 s).
    pub max_simulated_steps: u64,
    /// Trajectory samples a simulation may produce, summed over its vehicles (`max_time_s /
    /// trajectory_interval_s` each).
    pub max_trajectory_samples: u64,
    /// This server's cap on `simulation.max_time_s`, s.
    pub max_time_s: f64,
    /// This server's largest `POST /v1/simulate` answer, bytes.
    pub max_response_bytes: usize,
}

/// `GET /v1/limits`.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct LimitsDoc {
    /// A case's values.
    pub case: CaseLimits,
    /// A simulation's cost budget.
    pub simulation: SimulationLimits,
    /// A fit block's budget.
    pub fit: FitLimits,
}

/// The limits document for a server with `limits`.
pub fn limits_doc(limits: &Limits) -> LimitsDoc {
    let evaluations_max = MAX_MAX_EVALUATIONS.min(limits.max_fit_evaluations);
    let time_max = TIME_LIMIT_S.max.min(limits.max_fit_time_s);
    LimitsDoc {
        case: CaseLimits {
            speed_mps: Range::of(SPEED_MPS),
            yaw_rate_dps: Range::of(YAW_RATE_DPS).with_default(0.0),
            angle_deg: Range::of(ANGLE_DEG),
            restitution: Range::of(RESTITUTION),
            impulse_ratio: ImpulseRatioRanges {
                kudlich_slibar: Range::of(IMPULSE_RATIO_KUDLICH_SLIBAR),
                brach: Range::of(IMPULSE_RATIO_BRACH),
            },
            fraction_of_critical: Range::of(FRACTION_OF_CRITICAL),
            brake_factor: Range::of(BRAKE_FACTOR).with_default(0.0),
            steering_time_s: Range::of(STEERING_TIME_S),
        },
        simulation: SimulationLimits {
            max_simulated_steps: MAX_SIMULATED_STEPS,
            max_trajectory_samples: MAX_TRAJECTORY_SAMPLES,
            max_time_s: limits.max_simulation_time_s,
            max_response_bytes: limits.max_response_bytes,
        },
        fit: FitLimits {
            max_evaluations: Range::of(Bounds::closed(MIN_MAX_EVALUATIONS as f64, evaluations_max as f64))
                .with_default(DEFAULT_MAX_EVALUATIONS as f64),
            time_limit_s: Range::of(Bounds { max: time_max, ..TIME_LIMIT_S }).with_default(DEFAULT_TIME_LIMIT_S),
        },
    }
}

/// Valid ranges and defaults of the values the web page edits.
///
/// The same constants the validation checks a case against, with the fit budget capped by this
/// server's options; a value outside a range is answered with a 422 naming its field.
#[utoipa::path(
    get,
    path = "/v1/limits",
    tag = "limits",
    responses(
        (status = 200, description = "The ranges and defaults", body = LimitsDoc),
        (status = 401, description = "Missing or wrong bearer token", body = Problem, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn get_limits(State(state): State<AppState>) -> Json<LimitsDoc> {
    Json(limits_doc(state.limits()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_server_caps_narrow_the_fit_budget() {
        let mut limits = Limits { max_fit_evaluations: 5_000, max_fit_time_s: 30.0, ..Limits::default() };
        let doc = limits_doc(&limits);
        assert_eq!((doc.fit.max_evaluations.min, doc.fit.max_evaluations.max), (10.0, 5_000.0));
        assert_eq!(doc.fit.max_evaluations.default, Some(60_000.0));
        assert_eq!((doc.fit.time_limit_s.max, doc.fit.time_limit_s.min_exclusive), (30.0, true));
        limits.max_fit_evaluations = u64::MAX;
        assert_eq!(limits_doc(&limits).fit.max_evaluations.max, MAX_MAX_EVALUATIONS as f64);
    }
}
