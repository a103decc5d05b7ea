//! Run-out physics against closed forms, conservation and the published spin check.

use crashfit::case::{CaseSpec, IntegratorName};
use crashfit::geom::Vec2;
use crashfit::motion::{
    simulate_runout, BrakeFactors, Controls, InitialState, Integrator, RunoutBuffers, RunoutSettings,
    SteeringProgramme, VehicleModel,
};
use crashfit::units::{m_to_ft, G, M_PER_FT};
use crashfit::vehicle::VehicleSpec;
use proptest::prelude::*;

use crate::common::{fixture_spec, run};

const MU: f64 = 0.75;
const V20MPH: f64 = 8.9408;

fn single(spec: &CaseSpec) -> crashfit::motion::RunoutResult {
    let mut result = run(spec.clone());
    assert_eq!(result.vehicles.len(), 1);
    result.vehicles.remove(0)
}

/// The case as given (fixed-step RK4) and the same case on the adaptive integrator at its default
/// tolerance: the closed-form and reference checks below hold for both.
fn with_both_integrators(spec: CaseSpec) -> [(&'static str, CaseSpec); 2] {
    let mut adaptive = spec.clone();
    adaptive.simulation.integrator = IntegratorName::Adaptive;
    [("rk4", spec), ("adaptive", adaptive)]
}

#[test]
fn straight_locked_skid_matches_v2_over_2mug() {
    // Closed form v²/(2µg) = 5.434 m; tolerance 0.5 % (issue acceptance).
    for (integrator, spec) in with_both_integrators(fixture_spec("straight_skid.json")) {
        let r = single(&spec);
        let expected = V20MPH * V20MPH / (2.0 * MU * G);
        assert!(r.rest_reached);
        assert!((r.travel_m - expected).abs() < 0.005 * expected, "{integrator}: travel {} vs {expected}", r.travel_m);
        assert!(r.rest.position_m[1].abs() < 1e-9 && r.rotation_deg.abs() < 1e-9);
    }
}

#[test]
fn half_braked_skid_is_twice_as_long() {
    // b = 0.5 on every wheel gives exactly twice v²/(2µg) = 10.868 m, within 1 mm (physics.md §8).
    let mut spec = fixture_spec("straight_skid.json");
    let b = &mut spec.motion[0].after_impact.brake_factors;
    (b.front_left, b.front_right, b.rear_left, b.rear_right) = (0.5, 0.5, 0.5, 0.5);
    for (integrator, spec) in with_both_integrators(spec) {
        let r = single(&spec);
        let expected = V20MPH * V20MPH / (MU * G);
        assert!((r.travel_m - expected).abs() < 1e-3, "{integrator}: travel {} vs {expected}", r.travel_m);
    }
}

fn rolling_variant() -> CaseSpec {
    // A slow yawing vehicle on the 1 % rolling-resistance floor only: it rolls out.
    let mut spec = fixture_spec("braked_steered.json");
    spec.motion[0].after_impact = Default::default();
    spec.motion[0].at_impact.speed_mps = 2.0;
    spec.motion[0].at_impact.yaw_rate_dps = 20.0;
    spec.simulation.max_time_s = 60.0;
    spec
}

#[test]
fn friction_work_equals_initial_kinetic_energy() {
    // Integrated tyre work against the motion = KE₀ within 1 % for every run that ends at rest.
    let cases = [
        ("locked spin", fixture_spec("spin_check.json")),
        ("locked spin, load transfer", fixture_spec("spin_check_cg_height.json")),
        ("braked and steered", fixture_spec("braked_steered.json")),
        ("rolling", rolling_variant()),
    ];
    for (label, spec) in cases.into_iter().flat_map(|(label, spec)| {
        with_both_integrators(spec).map(move |(integrator, spec)| (format!("{label} ({integrator})"), spec))
    }) {
        let r = single(&spec);
        assert!(r.rest_reached, "{label} did not reach rest");
        let ke0 = r.kinetic_energy_j.translational + r.kinetic_energy_j.rotational;
        let rel = (r.friction_work_j - ke0).abs() / ke0;
        println!("{label}: friction work {:.1} J, KE0 {ke0:.1} J, rel {rel:.2e}", r.friction_work_j);
        assert!(rel < 0.01, "{label}: friction work {} vs KE0 {ke0}", r.friction_work_j);
    }
}

#[test]
fn paper_eq3_holds_for_four_locked_wheels() {
    // Eq. (3): µ·Σ F_z,static·s_k = KE₀ within 1 % with CG height 0 (physics.md §8 asks 0.05 %).
    let r = single(&fixture_spec("spin_check.json"));
    let ke0 = r.kinetic_energy_j.translational + r.kinetic_energy_j.rotational;
    let rel = (r.energy_balance.tire_work_static_loads_j - ke0).abs() / ke0;
    assert!(rel < 0.0005, "Eq. (3) work {} vs KE0 {ke0}", r.energy_balance.tire_work_static_loads_j);
}

#[test]
fn spin_check_matches_the_reference() {
    // physics.md §8 Coulomb reference: CG travel ≈ 31.4 ft (9.58 m), tolerance 2 % (issue), and the
    // reference table: rotation 390° ± 1°, rest at 1.85 s ± 0.02 s, wheel paths
    // 43.3 / 45.4 / 40.8 / 43.4 ft ± 0.1 ft, drag factor 0.425 ± 0.005. KE₀ = 131,847 J.
    for (integrator, spec) in with_both_integrators(fixture_spec("spin_check.json")) {
        println!("{integrator}:");
        check_spin_reference(&single(&spec));
    }
}

fn check_spin_reference(r: &crashfit::motion::RunoutResult) {
    println!(
        "spin check: CG travel {:.2} ft (displacement {:.2} ft); paper (PC-Crash) 31.0 ft, reference 31.4 ft; \
         rotation {:.1} deg, rest {:.3} s, drag factor {:.4}",
        m_to_ft(r.travel_m),
        m_to_ft(r.displacement_m),
        r.rotation_deg,
        r.rest.time_s,
        r.drag_factor
    );
    let wheels = [
        r.wheel_travel_m.front_left,
        r.wheel_travel_m.front_right,
        r.wheel_travel_m.rear_left,
        r.wheel_travel_m.rear_right,
    ];
    println!("wheel paths (ft): {:?}", wheels.map(m_to_ft));
    let ke0 = r.kinetic_energy_j.translational + r.kinetic_energy_j.rotational;
    assert!((ke0 - 131_847.0).abs() < 5.0, "KE0 {ke0}");
    assert!((r.travel_m - 31.4 * M_PER_FT).abs() < 0.02 * 31.4 * M_PER_FT, "travel {} m", r.travel_m);
    assert!((r.displacement_m - 9.58).abs() < 0.03, "displacement {} m", r.displacement_m);
    assert!((r.rotation_deg - 390.0).abs() < 1.0, "rotation {}", r.rotation_deg);
    assert!((r.rest.time_s - 1.85).abs() < 0.02, "time {}", r.rest.time_s);
    for (got, want) in wheels.iter().zip([43.3, 45.4, 40.8, 43.4]) {
        assert!((m_to_ft(*got) - want).abs() < 0.1, "wheel path {} ft vs {want} ft", m_to_ft(*got));
    }
    assert!((r.drag_factor - 0.425).abs() < 0.005, "drag factor {}", r.drag_factor);
}

#[test]
fn step_halving_moves_rest_by_less_than_a_centimetre() {
    // Rest position < 1 cm and heading < 0.5° between dt = 1 ms and 0.5 ms.
    for name in ["spin_check.json", "spin_check_cg_height.json", "braked_steered.json"] {
        let spec = fixture_spec(name);
        let mut fine = spec.clone();
        fine.simulation.time_step_s = spec.simulation.time_step_s / 2.0;
        let (a, b) = (single(&spec), single(&fine));
        let dp = Vec2::from(a.rest.position_m) - Vec2::from(b.rest.position_m);
        let dpsi = a.rest.heading_deg - b.rest.heading_deg;
        println!("{name}: step halving moves rest by {:.2e} m and {:.2e} deg", dp.norm(), dpsi);
        assert!(dp.norm() < 0.01, "{name}: {} m", dp.norm());
        assert!(dpsi.abs() < 0.5, "{name}: {dpsi} deg");
    }
}

#[test]
fn same_case_gives_identical_bytes() {
    let spec = fixture_spec("braked_steered.json");
    let a = serde_json::to_string(&run(spec.clone())).unwrap();
    let b = serde_json::to_string(&run(spec)).unwrap();
    assert_eq!(a, b);
}

#[test]
fn rest_freezes_the_vehicle() {
    for (integrator, spec) in with_both_integrators(fixture_spec("braked_steered.json")) {
        let r = single(&spec);
        assert!(r.rest_reached, "{integrator}");
        let last = r.trajectory.last().unwrap();
        assert_eq!(last.speed_mps, 0.0);
        assert_eq!(last.yaw_rate_dps, 0.0);
        assert_eq!(last.t_s, r.rest.time_s);
    }
}

#[test]
fn free_rolling_vehicle_stops_on_time_not_at_rest() {
    let mut spec = rolling_variant();
    spec.simulation.min_brake_factor = 0.0;
    spec.simulation.max_time_s = 3.0;
    for (integrator, spec) in with_both_integrators(spec) {
        let r = single(&spec);
        assert!(!r.rest_reached, "{integrator}");
        assert!(r.warnings.iter().any(|w| w == "not_at_rest"));
        assert!((r.rest.time_s - 3.0).abs() < 1e-12, "{integrator}: {}", r.rest.time_s);
        assert!(r.trajectory.last().unwrap().speed_mps > 0.5);
    }
}

/// Every shipped run-out case, both vehicles: the adaptive integrator's rest poses against RK4 at
/// a quarter of the 1 ms step (an independent, converged reference: RK4 moves them < 0.2 mm
/// between 1 ms and 0.25 ms). Tolerances: 1 mm and 0.01° at the default tolerance, 5 mm and 0.05°
/// at the fit search's, both within physics.md §7's step-halving bound of 1 cm and 0.1°.
#[test]
fn adaptive_rest_poses_agree_with_fine_rk4() {
    let fixtures = [
        "straight_skid.json",
        "spin_check.json",
        "spin_check_cg_height.json",
        "braked_steered.json",
        "flagship.json",
        "flagship_no_steering.json",
        "flagship_scene.json",
        "flagship_tuned.json",
        "fit_paper_steering_free.json",
    ];
    for name in fixtures {
        let mut reference = fixture_spec(name);
        reference.fit = None;
        reference.simulation.time_step_s = 0.00025;
        let want = run(reference.clone());
        for (tolerance_m, max_position_m, max_heading_deg) in [
            (crashfit::case::DEFAULT_ADAPTIVE_TOLERANCE_M, 1e-3, 0.01),
            (crashfit::fit::SEARCH_TOLERANCE_M, 5e-3, 0.05),
        ] {
            let mut spec = reference.clone();
            spec.simulation.time_step_s = 0.001;
            spec.simulation.integrator = IntegratorName::Adaptive;
            spec.simulation.tolerance_m = tolerance_m;
            let got = run(spec);
            for (a, b) in got.vehicles.iter().zip(&want.vehicles) {
                let dp = (Vec2::from(a.rest.position_m) - Vec2::from(b.rest.position_m)).norm();
                let dpsi = (a.rest.heading_deg - b.rest.heading_deg).abs();
                println!(
                    "{name} {} at {tolerance_m:e} m: rest {dp:.2e} m, {dpsi:.2e} deg from RK4 0.25 ms; {} vs {} steps",
                    a.vehicle, a.steps, b.steps
                );
                assert!(dp < max_position_m && dpsi < max_heading_deg, "{name} {}: {dp} m, {dpsi} deg", a.vehicle);
                assert_eq!(a.rest_reached, b.rest_reached);
            }
        }
    }
}

/// The adaptive steps are longer than the sampling intervals, so its trajectory samples and wheel
/// paths are interpolated: samples must still fall on the interval grid, and wheel-path points
/// may lie no further apart than the path spacing plus the quarter spacing between interpolated
/// candidates (the fixed step adds one step's travel instead).
/// A two-vehicle case ready to run out vehicle by vehicle: the validated case and each vehicle's
/// post-impact state.
fn post_impact(spec: CaseSpec) -> (crashfit::case::Case, [InitialState; 2]) {
    let case = crashfit::case::Case::try_from(spec).unwrap();
    let (_, post) = crashfit::pipeline::apply_collision(&case, case.collision.as_ref().unwrap()).unwrap();
    (case, post)
}

#[test]
fn adaptive_trajectory_and_wheel_paths_keep_their_spacing() {
    let (case, post) = post_impact(fixture_spec("flagship.json"));
    for (m, start) in case.motions.iter().zip(&post) {
        let settings = RunoutSettings { integrator: Integrator::Adaptive { tolerance_m: 1e-4 }, ..case.settings };
        let mut buffers = RunoutBuffers::default();
        let summary = simulate_runout(&m.model, case.friction, start, &m.controls, &settings, &mut buffers).unwrap();
        assert!(summary.steps < summary.end_time_s as u64 * 500, "{} steps", summary.steps);
        let samples = &buffers.trajectory;
        for (k, s) in samples[..samples.len() - 1].iter().enumerate() {
            assert!((s.t_s - k as f64 * settings.trajectory_interval_s).abs() < 1e-9, "sample {k} at {}", s.t_s);
        }
        assert_eq!(samples.last().unwrap().t_s, summary.end_time_s);
        for path in &buffers.wheel_paths {
            for w in path.windows(2) {
                let gap = (w[1].position_m - w[0].position_m).norm();
                assert!(gap < 1.26 * crashfit::motion::runout::WHEEL_PATH_SPACING_M, "gap {gap} m at {}", w[1].t_s);
            }
        }
    }
}

/// Turning the wheel-path record off changes nothing else: the same steps, trajectory and rest
/// pose to the bit, under both integrators. Scoring runs turn it on exactly when a tyre mark is
/// evidence (`flagship_scene.json` has marks, the paper's fit (c) only poses).
#[test]
fn wheel_path_record_is_only_output() {
    for (name, spec) in with_both_integrators(fixture_spec("flagship.json")) {
        let (case, post) = post_impact(spec);
        for (m, start) in case.motions.iter().zip(&post) {
            let mut with = RunoutBuffers::default();
            let mut without = RunoutBuffers::default();
            let a = simulate_runout(&m.model, case.friction, start, &m.controls, &case.settings, &mut with).unwrap();
            let off = RunoutSettings { record_wheel_paths: false, ..case.settings };
            let b = simulate_runout(&m.model, case.friction, start, &m.controls, &off, &mut without).unwrap();
            assert_eq!(a, b, "{name}");
            assert_eq!(with.trajectory, without.trajectory, "{name}");
            assert!(with.wheel_paths.iter().all(|p| p.len() > 10), "{name}");
            assert!(without.wheel_paths.iter().all(Vec::is_empty), "{name}");
        }
    }
    let scoring = |f: &str| crashfit::case::Case::try_from(fixture_spec(f)).unwrap().scoring_settings();
    assert!(scoring("flagship_scene.json").record_wheel_paths);
    assert!(!scoring("fit_paper_steering_free.json").record_wheel_paths);
}

/// A run-out longer than the wheel-path cap (a car rolling out from 60 m/s on the rolling
/// resistance alone travels about 3.4 km in 60 s): every path stops at the cap's point count,
/// all four at one time, well before the run-out ends, with points at least a spacing apart;
/// the motion is that of the unrecorded run to the bit, and the result says the marks end early.
#[test]
fn wheel_paths_stop_at_their_cap_and_the_result_says_so() {
    use crashfit::motion::runout::{MAX_WHEEL_PATH_POINTS, WHEEL_PATH_SPACING_M};
    let mut spec = rolling_variant();
    spec.simulation.min_brake_factor = 0.0;
    spec.motion[0].at_impact.speed_mps = 60.0;
    spec.motion[0].at_impact.yaw_rate_dps = 0.0;
    let case = crashfit::case::Case::try_from(spec.clone()).unwrap();
    let (m, start) = (&case.motions[0], &case.motions[0].state);
    let mut with = RunoutBuffers::default();
    let mut without = RunoutBuffers::default();
    let a = simulate_runout(&m.model, case.friction, start, &m.controls, &case.settings, &mut with).unwrap();
    let off = RunoutSettings { record_wheel_paths: false, ..case.settings };
    let b = simulate_runout(&m.model, case.friction, start, &m.controls, &off, &mut without).unwrap();
    assert!(a.wheel_paths_truncated && !b.wheel_paths_truncated);
    assert!(a.end.travel_m > 3000.0, "travel {} m", a.end.travel_m);
    assert_eq!((a.end, a.steps), (b.end, b.steps));
    assert_eq!(with.trajectory, without.trajectory);
    let last_t = with.wheel_paths[0].last().unwrap().t_s;
    for path in &with.wheel_paths {
        assert!(path.len() <= MAX_WHEEL_PATH_POINTS && path.len() > MAX_WHEEL_PATH_POINTS - 4, "{}", path.len());
        assert!(
            (path.last().unwrap().t_s - last_t).abs() < 0.01,
            "paths end at {} and {last_t}",
            path.last().unwrap().t_s
        );
        // Points are at least a spacing apart (a 1 ms step at 60 m/s is 6 cm, so some are more).
        let travel: f64 = path.windows(2).map(|w| (w[1].position_m - w[0].position_m).norm()).sum();
        assert!(travel >= (path.len() - 1) as f64 * WHEEL_PATH_SPACING_M * 0.999, "{travel} m recorded");
        assert!(last_t < a.end_time_s - 5.0, "recording ended at {last_t} s of {} s", a.end_time_s);
    }
    let result = run(spec);
    assert!(result.warnings.iter().any(|w| w.starts_with("wheel_path_cap:")), "{:?}", result.warnings);
}

#[test]
fn locked_skid_leaves_four_straight_marks() {
    let r = single(&fixture_spec("straight_skid.json"));
    assert_eq!(r.tire_marks.len(), 4);
    for m in &r.tire_marks {
        // Straight: Douglas–Peucker keeps only the ends; the mark is as long as the skid.
        assert_eq!(m.points_m.len(), 2, "{:?}", m.wheel);
        let len = (m.points_m[1][0] - m.points_m[0][0]).hypot(m.points_m[1][1] - m.points_m[0][1]);
        assert!((len - r.travel_m).abs() < 0.06, "mark {len} vs travel {}", r.travel_m);
    }
}

fn any_vehicle() -> impl Strategy<Value = VehicleSpec> {
    (800.0..3000.0f64, 1.0..1.8f64, 2.3..3.6f64, 0.3..0.7f64, 1.3..1.8f64, 0.0..0.9f64, prop::bool::ANY).prop_map(
        |(m, k, l, a_share, track, h, linear)| {
            let mut v = VehicleSpec::passenger_car();
            v.mass_kg = m;
            v.yaw_inertia_kgm2 = m * k * k;
            v.wheelbase_m = l;
            v.length_m = l + 1.8;
            v.front_overhang_m = 0.9;
            v.cg_to_front_axle_m = a_share * l;
            v.front_track_m = track;
            v.rear_track_m = track;
            v.cg_height_m = Some(h);
            if linear {
                v.tire = crashfit::vehicle::TireChoice::Linear;
            }
            v
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Over random vehicles, states and controls: no NaN, the run terminates within its step
    /// budget, and the kinetic energy never increases between stored samples
    /// (tolerance 1e-9·KE₀ for rounding).
    #[test]
    fn kinetic_energy_never_increases(
        vehicle in any_vehicle(),
        speed in 0.0..30.0f64,
        course in -3.2..3.2f64,
        yaw in -8.0..8.0f64,
        brakes in prop::array::uniform4(0.0..1.0f64),
        lock in prop::array::uniform4(prop::bool::weighted(0.3)),
        steer in -540.0..540.0f64,
        rise in 0.05..0.5f64,
        mu in 0.2..1.2f64,
        adaptive in prop::bool::ANY,
    ) {
        let model = VehicleModel::new(&vehicle);
        let start = InitialState { position_m: Vec2::new(1.0, -2.0), heading_rad: 0.3,
                                   velocity_mps: Vec2::new(course.cos(), course.sin()) * speed, yaw_rate_rps: yaw };
        let b = std::array::from_fn(|k| if lock[k] { 1.0 } else { brakes[k] });
        let controls = Controls { brake_factors: BrakeFactors(b),
                                  steering: SteeringProgramme::ramp(steer.to_radians(), rise) };
        let integrator = if adaptive { Integrator::Adaptive { tolerance_m: 1e-5 } } else { Integrator::Rk4 };
        let settings = RunoutSettings { max_time_s: 10.0, integrator, ..RunoutSettings::default() };
        let mut buffers = RunoutBuffers::default();
        let summary = simulate_runout(&model, mu, &start, &controls, &settings, &mut buffers).expect("finite");
        prop_assert!(summary.steps <= 10_002, "{} steps", summary.steps);
        prop_assert!([summary.end.position_m.x, summary.end.position_m.y, summary.end.heading_rad, summary.end.travel_m, summary.end.friction_work_j].iter().all(|v| v.is_finite()));
        let ke = |s: &crashfit::motion::TrajectorySample| {
            0.5 * model.mass_kg * s.velocity_mps.norm_squared() + 0.5 * model.yaw_inertia_kgm2 * s.yaw_rate_rps.powi(2)
        };
        let ke0 = ke(&buffers.trajectory[0]);
        for w in buffers.trajectory.windows(2) {
            prop_assert!(ke(&w[1]) <= ke(&w[0]) + 1e-9 * ke0.max(1.0),
                "KE rose from {} to {} at t = {}", ke(&w[0]), ke(&w[1]), w[1].t_s);
        }
    }
}

/// The Newton step of the load fixed point uses ∂F_z/∂a from `load_sensitivities`: they must be
/// the derivatives of `wheel_loads_n` (central differences; the loads are linear, so the match
/// is to rounding, 1e-9 relative).
#[test]
fn load_sensitivities_are_the_derivatives_of_the_loads() {
    let mut spec = VehicleSpec::passenger_car();
    spec.cg_height_m = Some(0.55);
    let model = VehicleModel::new(&spec);
    let (d_ax, d_ay) = model.load_sensitivities();
    let (a, h) = ((-2.0, 1.5), 0.25);
    let fd = |da: (f64, f64)| {
        let (p, m) = (model.wheel_loads_n((a.0 + da.0, a.1 + da.1)), model.wheel_loads_n((a.0 - da.0, a.1 - da.1)));
        std::array::from_fn::<f64, 4, _>(|k| (p[k] - m[k]) / (2.0 * h))
    };
    let (fd_ax, fd_ay) = (fd((h, 0.0)), fd((0.0, h)));
    for k in 0..4 {
        assert!((fd_ax[k] - d_ax[k]).abs() <= 1e-9 * d_ax[k].abs().max(1.0), "wheel {k}: {} vs {}", fd_ax[k], d_ax[k]);
        assert!((fd_ay[k] - d_ay[k]).abs() <= 1e-9 * d_ay[k].abs().max(1.0), "wheel {k}: {} vs {}", fd_ay[k], d_ay[k]);
    }
}

/// The converged loads are a fixed point of plain substitution: one more substitution pass from
/// the accelerations the Newton-stepped iteration returns moves them by less than the convergence
/// tolerance, for a spinning, sliding car with a high CG (strong load transfer) and for a braked,
/// steered rolling one. The exact solve for load-homogeneous tyres (one pass, forces rescaled to
/// the Newton point's loads) must land on the fixed point to rounding, 1e-9 m/s²: the §5.2
/// iteration is invariant under scaling F_z, so it finds the same slip at either load.
#[test]
fn converged_loads_are_a_fixed_point_of_substitution() {
    use crashfit::motion::model::{derivative, idx, StageInputs, Steer, LOAD_CONVERGENCE_MPS2, LOAD_ITERATIONS};
    let mut spec = VehicleSpec::passenger_car();
    spec.cg_height_m = Some(0.7);
    let model = VehicleModel::new(&spec);
    for exact_loads in [false, true] {
        // Sliding and spinning; braked and steered hard; and a light slip, where M_z acts.
        let states =
            [([1.0; 4], 0.0, -6.0, 5.0), ([0.3, 0.3, 0.05, 0.05], 0.2, -6.0, 1.0), ([0.1; 4], 0.03, -4.0, 0.3)];
        for (brakes, steer_rad, v_y, yaw_rate) in states {
            let inputs = StageInputs {
                vehicle: &model,
                friction: MU,
                brake_factors: brakes,
                load_transfer: true,
                rolling_hints: [f64::NAN; 4],
                load_tolerance_mps2: LOAD_CONVERGENCE_MPS2,
                exact_loads,
            };
            let mut y = [0.0; crashfit::motion::model::N_STATES];
            (y[idx::PSI], y[idx::VX], y[idx::VY], y[idx::OMEGA]) = (0.4, 14.0, v_y, yaw_rate);
            let steer = Steer::new(steer_rad);
            // Start far from the fixed point so that the Newton passes do the work.
            let (dy, a) = derivative(&inputs, &y, steer, (0.0, 0.0), LOAD_ITERATIONS, None);
            let (dy_again, again) = derivative(&inputs, &y, steer, a, 1, None);
            let moved = (again.0 - a.0).abs().max((again.1 - a.1).abs());
            let bound = if exact_loads { 1e-9 } else { LOAD_CONVERGENCE_MPS2 };
            assert!(
                moved < bound,
                "{brakes:?}, exact {exact_loads}: substitution moves the accelerations by {moved} m/s²"
            );
            // The yaw acceleration (which carries M_z ∝ F_z^1.5) agrees as closely.
            let yaw_moved = (dy_again[idx::OMEGA] - dy[idx::OMEGA]).abs();
            assert!(yaw_moved < 10.0 * bound, "{brakes:?}, exact {exact_loads}: yaw acceleration moves by {yaw_moved}");
        }
    }
}
