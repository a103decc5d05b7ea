//! The log-posterior of a point θ (the `fit.vary` values, then the uncertain inputs, each in its
//! unit): the priors plus the evidence's Gaussian log-likelihood (physics.md §13.1–13.2) of the
//! simulated collision and run-outs.
//!
//! A point has zero posterior density when a prior excludes it, when the collision is degenerate
//! or separating, when the impulse point lies more than [`POI_OUTSIDE_TOLERANCE_M`] outside an
//! outline (the fit's hard penalties, §9.2), when a run-out fails numerically, or when a vehicle
//! with a rest pose does not come to rest.

use std::cell::RefCell;
use std::ops::ControlFlow;

use crate::case::Case;
use crate::collision::Regime;
use crate::evidence::{Evidence, EvidenceScratch, SimulatedVehicle, StandardResidual, POI_OUTSIDE_TOLERANCE_M};
use crate::motion::RunoutSettings;
use crate::pipeline::{poi_outside_outlines_m, simulate_trial, simulate_trial_observed, Trial, TrialBuffers};
use crate::study::params::Applier;
use crate::uncertainty::prior::Prior;

/// One vehicle's simulated rest pose at a sampled point.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RestPose {
    /// Vehicle id.
    pub vehicle: String,
    /// CG position at rest (or at `simulation.max_time_s`), m.
    pub position_m: [f64; 2],
    /// Heading at rest, degrees CCW from +x (unwrapped: may lie beyond ±180).
    pub heading_deg: f64,
    /// False when the vehicle was still moving at `simulation.max_time_s`.
    pub rest_reached: bool,
}

#[derive(Default)]
struct Scratch {
    trial: TrialBuffers,
    evidence: EvidenceScratch,
    at_rest: Vec<bool>,
    done: Vec<bool>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// The posterior of one case.
#[derive(Clone, Debug)]
pub struct Posterior<'a> {
    /// The case as submitted.
    pub base: &'a Case,
    /// Sets θ on a copy of the case.
    pub applier: Applier,
    /// One prior per coordinate of θ.
    pub priors: Vec<Prior>,
    /// The evidence and its measurement σ.
    pub evidence: &'a Evidence,
    /// How run-outs are simulated while sampling.
    pub settings: RunoutSettings,
}

impl Posterior<'_> {
    /// Number of coordinates of θ.
    pub fn dim(&self) -> usize {
        self.priors.len()
    }

    /// ln prior density of θ up to a constant (−∞ outside a support).
    pub fn log_prior(&self, theta: &[f64]) -> f64 {
        self.priors.iter().zip(theta).map(|(p, &v)| p.log_density(v)).sum()
    }

    /// ln posterior density of θ up to a constant; −∞ where it is zero (see the module docs).
    pub fn log_density(&self, theta: &[f64]) -> f64 {
        self.log_density_above(theta, f64::NEG_INFINITY)
    }

    /// As [`Self::log_density`], but once the prior and the vehicles simulated so far already put
    /// the density below `threshold`, the remaining run-outs are skipped and that upper bound
    /// (itself below `threshold`) is returned: a sampler that rejects every point below the
    /// threshold decides exactly as with the full density, for less work.
    pub fn log_density_above(&self, theta: &[f64], threshold: f64) -> f64 {
        let prior = self.log_prior(theta);
        if !prior.is_finite() {
            return f64::NEG_INFINITY;
        }
        if prior < threshold {
            return prior;
        }
        let case = self.applier.apply(self.base, theta);
        let likelihood = SCRATCH.with(|cell| {
            let Scratch { trial: buffers, evidence: scratch, at_rest, done } = &mut *cell.borrow_mut();
            let n = case.motions.len();
            let mut partial = None;
            let observed = simulate_trial_observed(&case, &self.settings, buffers, |trial, buffers| {
                if threshold == f64::NEG_INFINITY {
                    return ControlFlow::Continue(());
                }
                done.clear();
                done.extend((0..n).map(|i| i < trial.runouts.len()));
                at_rest.clear();
                at_rest.extend((0..n).map(|i| trial.runouts.get(i).is_some_and(|r| r.rest_reached)));
                let sims = trial.simulated_vehicles(&case, buffers);
                let bound =
                    prior + self.evidence.partial_log_likelihood(&sims, at_rest, Some(done.as_slice()), scratch);
                if bound < threshold {
                    partial = Some(bound - prior);
                    return ControlFlow::Break(());
                }
                ControlFlow::Continue(())
            });
            let Ok(trial) = observed else {
                return f64::NEG_INFINITY;
            };
            if let Some(bound) = partial {
                return bound;
            }
            if let (Some(setup), Some(outcome)) = (&case.collision, &trial.collision) {
                if outcome.regime == Regime::Separating
                    || poi_outside_outlines_m(&case, setup).any(|d| d > POI_OUTSIDE_TOLERANCE_M)
                {
                    return f64::NEG_INFINITY;
                }
            }
            at_rest.clear();
            at_rest.extend(trial.runouts.iter().map(|r| r.rest_reached));
            let sims = trial.simulated_vehicles(&case, buffers);
            self.evidence.log_likelihood(&sims, at_rest, scratch)
        });
        let total = prior + likelihood;
        if total.is_nan() {
            f64::NEG_INFINITY
        } else {
            total
        }
    }

    /// Every vehicle's rest pose at θ, simulated with `settings`, in vehicle order; `None` when the
    /// case cannot be simulated there.
    pub fn rest_poses(&self, theta: &[f64], settings: &RunoutSettings) -> Option<Vec<RestPose>> {
        self.with_trial(theta, settings, rest_poses_of)
    }

    /// The rest poses of [`Self::rest_poses`] and every evidence term's residual in σ units at θ,
    /// from one simulation with `settings`; `None` when the case cannot be simulated there.
    pub fn rest_poses_and_residuals(
        &self,
        theta: &[f64],
        settings: &RunoutSettings,
    ) -> Option<(Vec<RestPose>, Vec<StandardResidual>)> {
        self.with_trial(theta, settings, |case, trial, sims| {
            (rest_poses_of(case, trial, sims), self.evidence.standard_residuals(sims, &mut EvidenceScratch::default()))
        })
    }

    /// `read` applied to the trial at θ simulated with `settings`; `None` when the case cannot be
    /// simulated there.
    fn with_trial<R>(
        &self,
        theta: &[f64],
        settings: &RunoutSettings,
        read: impl FnOnce(&Case, &Trial, &[SimulatedVehicle<'_>]) -> R,
    ) -> Option<R> {
        let case = self.applier.apply(self.base, theta);
        let mut buffers = TrialBuffers::default();
        let trial = simulate_trial(&case, settings, &mut buffers).ok()?;
        let sims = trial.simulated_vehicles(&case, &buffers);
        Some(read(&case, &trial, &sims))
    }
}

/// Every vehicle's rest pose in a simulated trial, in vehicle order.
fn rest_poses_of(case: &Case, trial: &Trial, sims: &[SimulatedVehicle<'_>]) -> Vec<RestPose> {
    sims.iter()
        .zip(&case.spec.vehicles)
        .enumerate()
        .map(|(i, (sim, vehicle))| RestPose {
            vehicle: vehicle.id.clone(),
            position_m: [sim.rest_position_m.x, sim.rest_position_m.y],
            heading_deg: sim.rest_heading_rad.to_degrees(),
            rest_reached: trial.runouts.get(i).is_some_and(|r| r.rest_reached),
        })
        .collect()
}
