//! The simulation pipeline: a validated case plus run-out settings plus reusable buffers become a
//! [`Trial`]: the collision (when the case has one), then every vehicle advanced to rest.
//!
//! Every consumer goes through here: [`crate::case::simulate_case`] (the `crashfit.result/1`
//! report), the fit objective and every study run. This is the one place where vehicles are
//! advanced, so a change to how they move after impact (secondary contacts between the vehicles,
//! say) is made once.

use std::cell::RefCell;
use std::ops::ControlFlow;

use crate::case::{Case, CollisionSetup, VehicleMotion};
use crate::collision::{collide, Body, CollisionError, Outcome};
use crate::evidence::{EvidenceScratch, SimulatedVehicle};
use crate::geom::{world_to_body, Vec2};
use crate::motion::{
    simulate_joint_runout, simulate_runout_with, InitialState, JointReport, JointVehicle, RunoutBuffers, RunoutError,
    RunoutSettings, RunoutSummary, VehicleImpact,
};

/// Reusable output storage of a trial: one run-out buffer per vehicle. Keep one per thread so
/// that repeated trials do not allocate once the buffers have grown.
#[derive(Clone, Debug, Default)]
pub struct TrialBuffers {
    /// Trajectory and wheel paths of each vehicle, in the case's vehicle order.
    pub runouts: Vec<RunoutBuffers>,
    /// The secondary impacts between the two vehicles, in time order (physics.md §14).
    pub vehicle_impacts: Vec<VehicleImpact>,
}

/// Working storage for simulating a trial and scoring its evidence, reused across evaluations so
/// that they do not allocate.
#[derive(Default)]
pub struct TrialScratch {
    /// The trial's run-out buffers.
    pub trial: TrialBuffers,
    /// The evidence scorer's buffers.
    pub evidence: EvidenceScratch,
}

thread_local! {
    static THREAD_SCRATCH: RefCell<TrialScratch> = RefCell::new(TrialScratch::default());
}

/// Run `f` with this thread's [`TrialScratch`], so that the trials a rayon worker runs one after
/// another reuse their buffers. A nested call (a study run that fits, say) gets fresh storage
/// instead of a second borrow of the same buffers.
pub fn with_thread_scratch<R>(f: impl FnOnce(&mut TrialScratch) -> R) -> R {
    THREAD_SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut scratch) => f(&mut scratch),
        Err(_) => f(&mut TrialScratch::default()),
    })
}

/// What one simulation of a case produced (the trajectories and wheel paths are in the
/// [`TrialBuffers`] it was run with).
#[derive(Clone, Debug, PartialEq)]
pub struct Trial {
    /// The primary impact, for a two-vehicle case.
    pub collision: Option<Outcome>,
    /// Each vehicle's state just after impact (the case's state for a run-out case).
    pub starts: Vec<InitialState>,
    /// The run-outs, in vehicle order. Fewer than the vehicles only when the observer of
    /// [`simulate_trial_observed`] stopped the trial early.
    pub runouts: Vec<RunoutSummary>,
    /// The joint run-out's report, when the two vehicles were run out together (secondary
    /// impacts on); the impacts themselves are in [`TrialBuffers::vehicle_impacts`].
    pub joint: Option<JointReport>,
}

/// Why a trial could not be simulated.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum TrialError {
    /// The collision is degenerate.
    #[error("collision: {0}")]
    Collision(CollisionError),
    /// A run-out failed numerically.
    #[error("vehicle {vehicle}: {source}")]
    Runout {
        /// Index of the vehicle in the case.
        vehicle: usize,
        /// What failed.
        source: RunoutError,
    },
}

/// Simulate `case` at `settings`: collide, then run every vehicle out to rest or t_max.
pub fn simulate_trial(case: &Case, settings: &RunoutSettings, buffers: &mut TrialBuffers) -> Result<Trial, TrialError> {
    simulate_trial_observed(case, settings, buffers, |_, _| ControlFlow::Continue(()))
}

/// As [`simulate_trial`], calling `observe` after each vehicle but the last has been run out with
/// the trial so far; `ControlFlow::Break` ends the trial there (a search that already knows the
/// trial loses skips the remaining run-outs). A collision with secondary impacts on runs its two
/// vehicles out together (physics.md §14), so `observe` is not called for it.
pub fn simulate_trial_observed(
    case: &Case,
    settings: &RunoutSettings,
    buffers: &mut TrialBuffers,
    mut observe: impl FnMut(&Trial, &TrialBuffers) -> ControlFlow<()>,
) -> Result<Trial, TrialError> {
    let n = case.motions.len();
    buffers.runouts.resize_with(n, RunoutBuffers::default);
    let mut trial = Trial {
        collision: None,
        starts: case.motions.iter().map(|m| m.state).collect(),
        runouts: Vec::with_capacity(n),
        joint: None,
    };
    buffers.vehicle_impacts.clear();
    if let Some(setup) = &case.collision {
        let (outcome, post) = apply_collision(case, setup).map_err(TrialError::Collision)?;
        trial.starts.copy_from_slice(&post);
        trial.collision = Some(outcome);
        if settings.secondary_impacts && n == 2 {
            let vehicles = std::array::from_fn(|k| JointVehicle {
                model: &case.motions[k].model,
                initial: post[k],
                controls: &case.motions[k].controls,
            });
            let (summaries, report) = simulate_joint_runout(
                vehicles,
                case.friction,
                settings,
                &case.obstacles,
                &setup.secondary,
                &mut buffers.runouts,
                &mut buffers.vehicle_impacts,
            )
            .map_err(|(vehicle, source)| TrialError::Runout { vehicle, source })?;
            trial.runouts.extend(summaries);
            trial.joint = Some(report);
            return Ok(trial);
        }
    }
    for (k, m) in case.motions.iter().enumerate() {
        let summary = simulate_runout_with(
            &m.model,
            case.friction,
            &trial.starts[k],
            &m.controls,
            settings,
            &case.obstacles,
            &mut buffers.runouts[k],
        )
        .map_err(|source| TrialError::Runout { vehicle: k, source })?;
        trial.runouts.push(summary);
        if k + 1 < n && observe(&trial, buffers).is_break() {
            break;
        }
    }
    Ok(trial)
}

/// Vehicles not run out (a trial stopped early) get an empty record; the evidence does not read it.
static NO_WHEEL_PATHS: [Vec<crate::motion::WheelPathPoint>; 4] = [Vec::new(), Vec::new(), Vec::new(), Vec::new()];

impl Trial {
    /// What the evidence scoring reads of each vehicle, in vehicle order. A vehicle the trial did
    /// not run out has an empty path and a NaN rest pose.
    pub fn simulated_vehicles<'b>(&self, case: &Case, buffers: &'b TrialBuffers) -> Vec<SimulatedVehicle<'b>> {
        (0..case.motions.len())
            .map(|i| {
                let (delta_v_mps, delta_v_body_mps) = match &self.collision {
                    Some(o) => (o.vehicles[i].delta_v_mps, o.vehicles[i].delta_velocity_body_mps),
                    None => (0.0, Vec2::zeros()),
                };
                let impact_speed_mps = case.motions[i].state.velocity_mps.norm();
                match self.runouts.get(i) {
                    Some(s) => SimulatedVehicle {
                        trajectory: &buffers.runouts[i].trajectory,
                        wheel_paths: &buffers.runouts[i].wheel_paths,
                        rest_position_m: s.end.position_m,
                        rest_heading_rad: s.end.heading_rad,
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
}

/// The collision's rigid body for a vehicle of a case, at impact.
pub fn collision_body(m: &VehicleMotion) -> Body {
    Body {
        mass_kg: m.model.mass_kg,
        yaw_inertia_kgm2: m.model.yaw_inertia_kgm2,
        position_m: m.state.position_m,
        heading_rad: m.state.heading_rad,
        velocity_mps: m.state.velocity_mps,
        yaw_rate_rps: m.state.yaw_rate_rps,
    }
}

/// Collide the two vehicles of a case; returns the outcome and the two post-impact states.
pub fn apply_collision(case: &Case, setup: &CollisionSetup) -> Result<(Outcome, [InitialState; 2]), CollisionError> {
    let bodies = [collision_body(&case.motions[0]), collision_body(&case.motions[1])];
    let outcome = collide(&bodies[0], &bodies[1], &setup.contact, &setup.model)?;
    let post = std::array::from_fn(|i| InitialState {
        velocity_mps: outcome.vehicles[i].velocity_mps,
        yaw_rate_rps: outcome.vehicles[i].yaw_rate_rps,
        ..case.motions[i].state
    });
    Ok((outcome, post))
}

/// How far the impulse point lies outside each vehicle's outline at impact, m (0 inside), in
/// vehicle order.
pub fn poi_outside_outlines_m<'a>(case: &'a Case, setup: &CollisionSetup) -> impl Iterator<Item = f64> + 'a {
    let point_m = setup.contact.point_m;
    case.spec.vehicles.iter().zip(&case.motions).map(move |(spec, m)| {
        spec.distance_outside_outline_m(world_to_body(point_m - m.state.position_m, m.state.heading_rad))
    })
}
