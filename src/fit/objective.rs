//! The fit objective: normalised parameters → simulated case → evidence error % plus the graded
//! penalties of physics.md §9.2 for unphysical evaluations.

use std::cell::RefCell;

use crate::case::{apply_collision, Case};
use crate::collision::{Outcome, Regime};
use crate::evidence::{
    penalty_not_at_rest, penalty_poi_outside, penalty_separating, Evidence, EvidenceScratch, Residual,
    SimulatedVehicle, PENALTY_DEGENERATE, PENALTY_INVALID_NUMERIC,
};
use crate::fit::space::ParameterSpace;
use crate::geom::{world_to_body, Vec2};
use crate::motion::model::idx;
use crate::motion::{simulate_runout, InitialState, RunoutBuffers, RunoutSettings, RunoutSummary};

/// Per-thread working storage, reused across evaluations so that they do not allocate.
#[derive(Default)]
struct Scratch {
    buffers: Vec<RunoutBuffers>,
    evidence: EvidenceScratch,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// The case, the parameter space and the evidence of one fit.
#[derive(Clone, Copy, Debug)]
pub struct Objective<'a> {
    /// The case as submitted (values of every parameter not varied).
    pub base: &'a Case,
    /// What is varied.
    pub space: &'a ParameterSpace,
    /// What the simulation must match.
    pub evidence: &'a Evidence,
    /// How the search simulates ([`crate::fit::search_settings`]); the report's final numbers
    /// use the case's own settings.
    pub search: RunoutSettings,
}

/// What a trial simulated, kept only as long as the buffers it points into.
struct TrialRun {
    outcome: Option<Outcome>,
    summaries: Vec<RunoutSummary>,
    penalty: f64,
}

impl Objective<'_> {
    /// Error % (penalties included) of normalised point `x` (clipped to [0, 1]), simulated at the
    /// search's settings [`Objective::search`].
    pub fn error_percent(&self, x: &[f64]) -> f64 {
        self.error_percent_above(x, f64::INFINITY)
    }

    /// As [`Self::error_percent`], but once the vehicles simulated so far already score more than
    /// `threshold`, the remaining run-outs are skipped and that partial score, a lower bound on
    /// the error, is returned instead. The global stage passes a threshold above which a trial
    /// can neither be selected nor enter the near-optimal set, so only the work is saved.
    pub fn error_percent_above(&self, x: &[f64], threshold: f64) -> f64 {
        let mut case = self.space.apply(self.base, &self.space.values(x));
        case.settings = self.search;
        Self::evaluate(&case, self.evidence, threshold)
    }

    fn evaluate(case: &Case, evidence: &Evidence, threshold: f64) -> f64 {
        SCRATCH.with(|cell| {
            let scratch = &mut *cell.borrow_mut();
            let early_exit = threshold.is_finite().then_some((evidence, threshold));
            match run_trial(case, &mut scratch.buffers, early_exit, &mut scratch.evidence) {
                Err(penalty) => penalty,
                Ok(run) => {
                    let sims = simulated(case, &run, &scratch.buffers);
                    run.penalty + evidence.error_percent(&sims, &mut scratch.evidence)
                }
            }
        })
    }

    /// Error % (penalties included) and per-target residuals of physical `values`, simulated once
    /// with the case's own settings (the report's numbers). Without a simulation (a degenerate
    /// collision, a numeric failure) the residuals are empty and the error is the penalty.
    pub fn score_with_case_settings(&self, values: &[f64]) -> (f64, Vec<Residual>) {
        let case = self.space.apply(self.base, values);
        let mut buffers = Vec::new();
        match run_trial(&case, &mut buffers, None, &mut EvidenceScratch::default()) {
            Err(penalty) => (penalty, Vec::new()),
            Ok(run) => {
                let sims = simulated(&case, &run, &buffers);
                let mut scratch = EvidenceScratch::default();
                let error = run.penalty + self.evidence.error_percent(&sims, &mut scratch);
                let error = if error.is_finite() { error } else { PENALTY_INVALID_NUMERIC };
                (error, self.evidence.residuals(&sims, &mut scratch))
            }
        }
    }
}

/// Collide (when the case has a collision) and run every vehicle out. `Err` carries the penalty of
/// an evaluation that could not be simulated or, with `early_exit` = (evidence, threshold), the
/// partial error (penalties plus the terms of the vehicles run out so far) once it exceeds the
/// threshold.
fn run_trial(
    case: &Case,
    buffers: &mut Vec<RunoutBuffers>,
    early_exit: Option<(&Evidence, f64)>,
    scratch: &mut EvidenceScratch,
) -> Result<TrialRun, f64> {
    let n = case.motions.len();
    buffers.resize_with(n, RunoutBuffers::default);
    let mut penalty = 0.0;
    let mut starts: Vec<InitialState> = case.motions.iter().map(|m| m.state).collect();
    let mut outcome = None;
    if let Some(setup) = &case.collision {
        let (o, post) = apply_collision(case, setup).map_err(|_| PENALTY_DEGENERATE)?;
        if o.regime == Regime::Separating {
            penalty += penalty_separating(o.normal_velocity_mps);
        }
        let excess = case
            .spec
            .vehicles
            .iter()
            .zip(&case.motions)
            .map(|(spec, m)| {
                spec.distance_outside_outline_m(world_to_body(
                    setup.contact.point_m - m.state.position_m,
                    m.state.heading_rad,
                ))
            })
            .fold(0.0, f64::max);
        penalty += penalty_poi_outside(excess);
        starts.copy_from_slice(&post);
        outcome = Some(o);
    }
    let mut run = TrialRun { outcome, summaries: Vec::with_capacity(n), penalty };
    for (k, (m, start)) in case.motions.iter().zip(&starts).enumerate() {
        let summary = simulate_runout(&m.model, case.friction, start, &m.controls, &case.settings, &mut buffers[k])
            .map_err(|_| PENALTY_INVALID_NUMERIC)?;
        if !summary.rest_reached {
            let y = &summary.final_state;
            run.penalty += penalty_not_at_rest(y[idx::VX].hypot(y[idx::VY]), start.velocity_mps.norm());
        }
        run.summaries.push(summary);
        if let Some((evidence, threshold)) = early_exit.filter(|_| k + 1 < n) {
            let done: Vec<bool> = (0..n).map(|i| i <= k).collect();
            let partial = run.penalty + evidence.partial_error_percent(&simulated(case, &run, buffers), &done, scratch);
            if partial > threshold {
                return Err(partial);
            }
        }
    }
    Ok(run)
}

/// Vehicles not yet run out (a partial trial) get an empty record; the evidence does not read it.
static NO_WHEEL_PATHS: [Vec<crate::motion::WheelPathPoint>; 4] = [Vec::new(), Vec::new(), Vec::new(), Vec::new()];

fn simulated<'b>(case: &Case, run: &TrialRun, buffers: &'b [RunoutBuffers]) -> Vec<SimulatedVehicle<'b>> {
    (0..case.motions.len())
        .map(|i| {
            let (delta_v_mps, delta_v_body_mps) = match &run.outcome {
                Some(o) => (o.vehicles[i].delta_v_mps, o.vehicles[i].delta_velocity_body_mps),
                None => (0.0, Vec2::zeros()),
            };
            let impact_speed_mps = case.motions[i].state.velocity_mps.norm();
            match run.summaries.get(i) {
                Some(s) => SimulatedVehicle {
                    trajectory: &buffers[i].trajectory,
                    wheel_paths: &buffers[i].wheel_paths,
                    rest_position_m: Vec2::new(s.final_state[idx::X], s.final_state[idx::Y]),
                    rest_heading_rad: s.final_state[idx::PSI],
                    impact_speed_mps,
                    delta_v_mps,
                    delta_v_body_mps,
                },
                None => SimulatedVehicle {
                    trajectory: &[],
                    wheel_paths: &NO_WHEEL_PATHS,
                    rest_position_m: Vec2::new(f64::NAN, f64::NAN),
                    rest_heading_rad: f64::NAN,
                    impact_speed_mps,
                    delta_v_mps,
                    delta_v_body_mps,
                },
            }
        })
        .collect()
}
