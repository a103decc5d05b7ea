//! The fit objective: normalised parameters → simulated case → evidence error % plus the graded
//! penalties of physics.md §9.2 for unphysical evaluations.

use std::ops::ControlFlow;

use crate::case::Case;
use crate::collision::Regime;
use crate::evidence::{
    penalty_not_at_rest, penalty_poi_outside, penalty_separating, Evidence, EvidenceScratch, Residual,
    PENALTY_DEGENERATE, PENALTY_INVALID_NUMERIC,
};
use crate::fit::space::ParameterSpace;
use crate::motion::RunoutSettings;
use crate::pipeline::{
    poi_outside_outlines_m, simulate_trial, simulate_trial_observed, with_thread_scratch, Trial, TrialBuffers,
    TrialError, TrialScratch,
};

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
        let case = self.space.apply(self.base, &self.space.values(x));
        with_thread_scratch(|TrialScratch { trial: buffers, evidence: scratch }| {
            let n = case.motions.len();
            let mut partial = None;
            let observed = simulate_trial_observed(&case, &self.search, buffers, |trial, buffers| {
                if !threshold.is_finite() {
                    return ControlFlow::Continue(());
                }
                let done: Vec<bool> = (0..n).map(|i| i < trial.runouts.len()).collect();
                let sims = trial.simulated_vehicles(&case, buffers);
                let error = penalties(&case, trial) + self.evidence.partial_error_percent(&sims, &done, scratch);
                if error > threshold {
                    partial = Some(error);
                    return ControlFlow::Break(());
                }
                ControlFlow::Continue(())
            });
            match (observed, partial) {
                (Err(e), _) => penalty_of(e),
                (Ok(_), Some(partial)) => partial,
                (Ok(trial), None) => {
                    let sims = trial.simulated_vehicles(&case, buffers);
                    penalties(&case, &trial) + self.evidence.error_percent(&sims, scratch)
                }
            }
        })
    }

    /// Error % (penalties included) and per-target residuals of physical `values`, simulated once
    /// with the case's own settings (the report's numbers). Without a simulation (a degenerate
    /// collision, a numeric failure) the residuals are empty and the error is the penalty.
    pub fn score_with_case_settings(&self, values: &[f64]) -> (f64, Vec<Residual>) {
        let case = self.space.apply(self.base, values);
        let mut buffers = TrialBuffers::default();
        match simulate_trial(&case, &case.settings, &mut buffers) {
            Err(e) => (penalty_of(e), Vec::new()),
            Ok(trial) => {
                let sims = trial.simulated_vehicles(&case, &buffers);
                let mut scratch = EvidenceScratch::default();
                let error = penalties(&case, &trial) + self.evidence.error_percent(&sims, &mut scratch);
                let error = if error.is_finite() { error } else { PENALTY_INVALID_NUMERIC };
                (error, self.evidence.residuals(&sims, &mut scratch))
            }
        }
    }
}

/// The penalty of an evaluation that could not be simulated (physics.md §9.2).
fn penalty_of(error: TrialError) -> f64 {
    match error {
        TrialError::Collision(_) => PENALTY_DEGENERATE,
        TrialError::Runout { .. } => PENALTY_INVALID_NUMERIC,
    }
}

/// The graded penalties of a simulated trial (physics.md §9.2): a separating collision, an
/// impulse point outside the outlines, and each vehicle run out that did not reach rest.
fn penalties(case: &Case, trial: &Trial) -> f64 {
    let mut penalty = 0.0;
    if let (Some(setup), Some(outcome)) = (&case.collision, &trial.collision) {
        if outcome.regime == Regime::Separating {
            penalty += penalty_separating(outcome.normal_velocity_mps);
        }
        penalty += penalty_poi_outside(poi_outside_outlines_m(case, setup).fold(0.0, f64::max));
    }
    for (summary, start) in trial.runouts.iter().zip(&trial.starts) {
        if !summary.rest_reached {
            let v = summary.end.velocity_mps;
            penalty += penalty_not_at_rest(v.x.hypot(v.y), start.velocity_mps.norm());
        }
    }
    penalty
}
