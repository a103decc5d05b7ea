//! The simulation pipeline (src/pipeline.rs): collision → run-outs, the typed run-out summary and
//! the early stop the fit's global stage uses.

use std::ops::ControlFlow;

use approx::assert_relative_eq;
use crashfit::case::Case;
use crashfit::pipeline::{simulate_trial, simulate_trial_observed, TrialBuffers};
use crashfit::units::G;

use crate::common::fixture_spec;

fn case(name: &str) -> Case {
    Case::try_from(fixture_spec(name)).expect("fixture validates")
}

/// A straight locked-wheel skid: the Eq. (4) drag factor over the path equals µ, the kinetic
/// energy lost equals the friction work integrated along the run-out (physics.md §8), and the
/// distance is v₀²/(2µg). Tolerances 1 % (the regularised tyre near standstill and TM-Easy's
/// sliding friction, which is a little under µ at 20 mph) and 0.5 % for the energy balance.
#[test]
fn straight_skid_summary_matches_closed_forms() {
    let case = case("straight_skid.json");
    let mut buffers = TrialBuffers::default();
    let trial = simulate_trial(&case, &case.settings, &mut buffers).expect("simulates");
    assert!(trial.collision.is_none());
    let summary = &trial.runouts[0];
    assert!(summary.rest_reached);
    let v0 = case.motions[0].state.velocity_mps.norm();
    assert_relative_eq!(summary.end.travel_m, v0 * v0 / (2.0 * case.friction * G), max_relative = 0.01);
    assert_relative_eq!(summary.drag_factor(), case.friction, max_relative = 0.01);
    let balance = summary.energy_balance(&case.motions[0].model);
    assert_relative_eq!(
        balance.initial_translational_j,
        0.5 * case.motions[0].model.mass_kg * v0 * v0,
        max_relative = 1e-12
    );
    assert_eq!(balance.initial_rotational_j, 0.0);
    assert_relative_eq!(balance.kinetic_energy_lost_j, summary.end.friction_work_j, max_relative = 0.005);
    // No rotation: the path length is the displacement.
    assert_relative_eq!(summary.displacement_m(), summary.end.travel_m, max_relative = 1e-6);
}

/// The pipeline's post-impact states conserve linear momentum across the primary impact (1e-9
/// relative, physics.md §2.5), so the vehicles are collided with their own masses and states.
#[test]
fn trial_starts_conserve_momentum_across_the_impact() {
    let case = case("flagship.json");
    let mut buffers = TrialBuffers::default();
    let trial = simulate_trial(&case, &case.settings, &mut buffers).expect("simulates");
    let momentum = |velocities: Vec<crashfit::geom::Vec2>| {
        case.motions
            .iter()
            .zip(velocities)
            .map(|(m, v)| v * m.model.mass_kg)
            .fold(crashfit::geom::Vec2::zeros(), |a, b| a + b)
    };
    let before = momentum(case.motions.iter().map(|m| m.state.velocity_mps).collect());
    let after = momentum(trial.starts.iter().map(|s| s.velocity_mps).collect());
    assert_relative_eq!((after - before).norm() / before.norm(), 0.0, epsilon = 1e-9);
    // The run-outs start where the impact left them.
    for (summary, start) in trial.runouts.iter().zip(&trial.starts) {
        assert_eq!(summary.start.velocity_mps, start.velocity_mps);
        assert_eq!(summary.start.yaw_rate_rps, start.yaw_rate_rps);
    }
}

/// An observer that stops after the first vehicle leaves that vehicle's run-out exactly as a full
/// trial computes it and skips the second; the scoring record marks the skipped vehicle as not
/// simulated (NaN rest pose, empty paths).
#[test]
fn observed_trial_stops_after_the_first_vehicle() {
    // The early stop needs independent run-outs: secondary impacts off.
    let mut case = case("flagship.json");
    case.settings.secondary_impacts = false;
    let mut full_buffers = TrialBuffers::default();
    let full = simulate_trial(&case, &case.settings, &mut full_buffers).expect("simulates");
    let mut calls = 0;
    let mut buffers = TrialBuffers::default();
    let partial = simulate_trial_observed(&case, &case.settings, &mut buffers, |trial, _| {
        calls += 1;
        assert_eq!(trial.runouts.len(), 1);
        ControlFlow::Break(())
    })
    .expect("simulates");
    assert_eq!(calls, 1);
    assert_eq!(partial.runouts.len(), 1);
    assert_eq!(partial.runouts[0], full.runouts[0]);
    let sims = partial.simulated_vehicles(&case, &buffers);
    assert_eq!(sims.len(), 2);
    assert!(sims[1].rest_position_m.x.is_nan() && sims[1].trajectory.is_empty());
    assert_eq!(sims[0].rest_position_m, full.runouts[0].end.position_m);
}
