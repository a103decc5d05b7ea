//! Secondary impacts between the two vehicles during the joint run-out (physics.md §13): a seeded
//! set of random collisions that must not interpenetrate after separation nor enter obstacles,
//! the impulse invariants of every vehicle–vehicle impact computed here from the states before
//! and after, a rear-end closed form, the switch, and the validation of `collision.secondary`.

use crashfit::case::{Case, CaseSpec, ImpactKind, IntegratorName};
use crashfit::geom::{perp, rotate, unit, Vec2};
use crashfit::motion::{InitialState, VehicleImpact, VehicleModel};
use crashfit::pipeline::{simulate_trial, Trial, TrialBuffers};
use crashfit::units::G;
use crashfit::vehicle::VehicleSpec;
use serde_json::{json, Value};

use crate::common::SplitMix64;

/// Outline corners of a vehicle at a pose, world frame (independent of the code's outline).
fn corners(v: &VehicleSpec, position: Vec2, heading: f64) -> [Vec2; 4] {
    let (s, c) = heading.sin_cos();
    v.outline_body_m().map(|p| position + rotate(p, s, c))
}

/// Penetration depth of two convex quadrilaterals by the separating-axis theorem, m: the smallest
/// overlap of their projections over the four edge normals (negative: the gap along the best
/// separating axis, a lower bound of the distance).
fn overlap_m(a: &[Vec2; 4], b: &[Vec2; 4]) -> f64 {
    let mut depth = f64::INFINITY;
    for poly in [a, b] {
        for k in 0..4 {
            let edge = poly[(k + 1) % 4] - poly[k];
            let n = perp(edge).normalize();
            let project = |p: &[Vec2; 4]| {
                p.iter()
                    .map(|q| q.dot(&n))
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| (lo.min(x), hi.max(x)))
            };
            let ((a0, a1), (b0, b1)) = (project(a), project(b));
            depth = depth.min(a1.min(b1) - a0.max(b0));
        }
    }
    depth
}

/// Position of body point `p` when that point sits at the origin for a vehicle at `heading`.
fn cg_for(p: Vec2, heading: f64) -> Vec2 {
    let (s, c) = heading.sin_cos();
    -rotate(p, s, c)
}

fn brakes(b: [f64; 4]) -> Value {
    json!({ "front_left": b[0], "front_right": b[1], "rear_left": b[2], "rear_right": b[3] })
}

/// A two-vehicle case document; the impulse point is the origin.
#[allow(clippy::too_many_arguments)]
fn collision_case(
    vehicles: [&VehicleSpec; 2],
    poses: [(Vec2, f64, f64); 2],
    brake: [[f64; 4]; 2],
    normal_deg: f64,
    restitution: f64,
    impulse_ratio: f64,
    secondary: Value,
    obstacles: Value,
) -> Value {
    let motion: Vec<Value> = (0..2)
        .map(|k| {
            let (p, h, v) = poses[k];
            json!({ "vehicle": vehicles[k].id, "at_impact": { "position_m": [p.x, p.y], "heading_deg": h.to_degrees(),
                    "speed_mps": v }, "after_impact": { "brake_factors": brakes(brake[k]) } })
        })
        .collect();
    json!({
        "format": "crashfit.case/1",
        "road": { "friction": 0.75 },
        "vehicles": [vehicles[0], vehicles[1]],
        "collision": { "point_m": [0.0, 0.0], "normal_deg": normal_deg, "restitution": restitution,
                       "impulse_ratio": impulse_ratio, "secondary": secondary },
        "motion": motion,
        "obstacles": obstacles,
        "simulation": { "max_time_s": 10.0, "secondary_impacts": true }
    })
}

fn car(id: &str) -> VehicleSpec {
    let mut v = VehicleSpec::passenger_car();
    v.id = id.into();
    v
}

/// One random collision: a T-bone, an offset frontal or a rear-end of a car and a car or SUV,
/// random speeds and brakes, sometimes a wall beside the scene.
fn random_case(rng: &mut SplitMix64, k: usize) -> (Value, [VehicleSpec; 2], Option<(Vec2, Vec2)>) {
    let a = car("a");
    let mut b = if rng.next_f64() < 0.5 { car("b") } else { VehicleSpec::full_size_suv() };
    b.id = "b".into();
    let inset = 0.15;
    let front = |v: &VehicleSpec| v.cg_to_front_axle_m + v.front_overhang_m - inset;
    let rear = |v: &VehicleSpec| v.cg_to_front_axle_m + v.front_overhang_m - v.length_m + inset;
    let h1 = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
    let v1 = rng.range(6.0, 25.0);
    let p1 = Vec2::new(front(&a), rng.range(-0.6, 0.6));
    let (p2, h2, v2) = match k % 3 {
        0 => {
            // T-bone: b's left (heading +90°) or right side faces a's front.
            let left = rng.next_f64() < 0.5;
            let turn = if left { 1.0 } else { -1.0 } * (std::f64::consts::FRAC_PI_2 + rng.range(-0.35, 0.35));
            let y = 0.5 * b.width_m - inset;
            (Vec2::new(rng.range(-1.5, 1.5), if left { y } else { -y }), h1 + turn, rng.range(0.0, 15.0))
        }
        1 => (
            Vec2::new(front(&b), rng.range(-0.6, 0.6)),
            h1 + std::f64::consts::PI + rng.range(-0.25, 0.25),
            rng.range(3.0, 20.0),
        ),
        _ => (Vec2::new(rear(&b), rng.range(-0.5, 0.5)), h1 + rng.range(-0.15, 0.15), rng.range(0.0, v1 - 3.0)),
    };
    let random_brakes = |rng: &mut SplitMix64| [rng.next_f64(), rng.next_f64(), rng.next_f64(), rng.next_f64()];
    let brake = [random_brakes(rng), random_brakes(rng)];
    let poses = [(cg_for(p1, h1), h1, v1), (cg_for(p2, h2), h2, v2)];
    let secondary = json!({ "restitution": rng.range(0.0, 0.4), "impulse_ratio": rng.range(0.0, 1.0) });
    // Every fourth case a long wall beside the scene, 3–8 m from the impulse point.
    let wall = (k % 4 == 3).then(|| {
        let n = unit(rng.range(-std::f64::consts::PI, std::f64::consts::PI));
        let point = rng.range(3.0, 8.0) * n;
        (point, n)
    });
    let obstacles = match wall {
        Some((p, n)) => {
            let along = perp(n) * 100.0;
            json!([{ "id": "wall", "from_m": [p.x - along.x, p.y - along.y], "to_m": [p.x + along.x, p.y + along.y],
                     "restitution": 0.2, "impulse_ratio": 0.5 }])
        }
        None => json!([]),
    };
    let doc = collision_case(
        [&a, &b],
        poses,
        brake,
        h1.to_degrees(),
        rng.range(0.0, 0.3),
        rng.range(0.2, 1.0),
        secondary,
        obstacles,
    );
    (doc, [a, b], wall)
}

/// Pose of a vehicle at time `t` from its trajectory: the sample at `t`, or the last one when the
/// vehicle came to rest earlier.
fn pose_at(trajectory: &[crashfit::motion::TrajectorySample], t: f64) -> Option<(Vec2, f64)> {
    let last = trajectory.last()?;
    if t >= last.t_s - 1e-9 {
        return Some((last.position_m, last.heading_rad));
    }
    trajectory.iter().find(|s| (s.t_s - t).abs() < 1e-9).map(|s| (s.position_m, s.heading_rad))
}

/// Largest overlap of the two outlines at the common trajectory samples after they were first
/// apart by more than `apart_m`; `None` if they never were.
fn overlap_after_separation(specs: &[VehicleSpec; 2], buffers: &TrialBuffers, apart_m: f64) -> Option<(f64, f64)> {
    let ta = &buffers.runouts[0].trajectory;
    let tb = &buffers.runouts[1].trajectory;
    let mut times: Vec<f64> = ta.iter().chain(tb.iter()).map(|s| s.t_s).collect();
    times.sort_by(f64::total_cmp);
    times.dedup_by(|x, y| (*x - *y).abs() < 1e-9);
    let mut separated = false;
    let mut worst: Option<(f64, f64)> = None;
    for t in times {
        let (Some(pa), Some(pb)) = (pose_at(ta, t), pose_at(tb, t)) else { continue };
        let d = overlap_m(&corners(&specs[0], pa.0, pa.1), &corners(&specs[1], pb.0, pb.1));
        if !separated {
            separated = d < -apart_m;
            continue;
        }
        if worst.is_none_or(|(w, _)| d > w) {
            worst = Some((d, t));
        }
    }
    worst
}

fn kinetic(m: &VehicleModel, s: &InitialState) -> f64 {
    0.5 * (m.mass_kg * s.velocity_mps.norm_squared() + m.yaw_inertia_kgm2 * s.yaw_rate_rps.powi(2))
}

/// Energy, linear momentum and angular momentum about the world origin over one impact, from the
/// states before and after: no energy gained (1e-9 relative), momenta equal to 1e-9 relative.
#[track_caller]
fn assert_impulse_invariants(models: [&VehicleModel; 2], i: &VehicleImpact, label: &str) {
    let ke = |s: &[InitialState; 2]| kinetic(models[0], &s[0]) + kinetic(models[1], &s[1]);
    let (e0, e1) = (ke(&i.before), ke(&i.after));
    assert!(e1 <= e0 * (1.0 + 1e-9), "{label}: kinetic energy {e0} -> {e1} J");
    let p = |s: &[InitialState; 2]| models[0].mass_kg * s[0].velocity_mps + models[1].mass_kg * s[1].velocity_mps;
    let scale_p =
        models[0].mass_kg * i.before[0].velocity_mps.norm() + models[1].mass_kg * i.before[1].velocity_mps.norm();
    let dp = (p(&i.after) - p(&i.before)).norm();
    assert!(dp <= 1e-9 * scale_p.max(1.0), "{label}: linear momentum changed by {dp} N·s of {scale_p}");
    let l = |m: &VehicleModel, s: &InitialState| {
        m.yaw_inertia_kgm2 * s.yaw_rate_rps + m.mass_kg * s.position_m.perp(&s.velocity_mps)
    };
    let l_scale = |m: &VehicleModel, s: &InitialState| {
        (m.yaw_inertia_kgm2 * s.yaw_rate_rps).abs() + m.mass_kg * s.position_m.norm() * s.velocity_mps.norm()
    };
    let (l0, l1) = (
        l(models[0], &i.before[0]) + l(models[1], &i.before[1]),
        l(models[0], &i.after[0]) + l(models[1], &i.after[1]),
    );
    let scale_l = l_scale(models[0], &i.before[0]) + l_scale(models[1], &i.before[1]);
    assert!(
        (l1 - l0).abs() <= 1e-9 * scale_l.max(1.0),
        "{label}: angular momentum {l0} -> {l1} kg·m²/s (scale {scale_l})"
    );
    for k in 0..2 {
        assert_eq!(i.before[k].position_m, i.after[k].position_m, "{label}: an impulse moves nothing");
    }
}

fn simulate(doc: Value) -> (Case, Trial, TrialBuffers) {
    let spec: CaseSpec = serde_json::from_value(doc).expect("a case document");
    let case = Case::try_from(spec).unwrap_or_else(|p| panic!("invalid case: {p}"));
    let mut buffers = TrialBuffers::default();
    let trial = simulate_trial(&case, &case.settings, &mut buffers).expect("simulated");
    (case, trial, buffers)
}

/// 240 seeded random collisions (T-bones, offset frontals, rear-ends; car–car and car–SUV; random
/// brakes; both integrators; a wall beside every fourth): once the outlines have been 2 cm apart
/// at a trajectory sample, they never overlap by more than 5 cm at any later sample (the SAT
/// depth computed here); no vehicle enters the wall by more than 5 cm; every vehicle–vehicle
/// impulse keeps energy from growing and both momenta to 1e-9 relative. Several of the set must
/// have secondary impacts, so that the check is not vacuous.
#[test]
fn random_collisions_never_interpenetrate_after_separation() {
    let mut rng = SplitMix64(16);
    let (mut with_impacts, mut simulated, mut separated) = (0, 0, 0);
    let mut worst = f64::NEG_INFINITY;
    for k in 0..240 {
        let (mut doc, specs, wall) = random_case(&mut rng, k);
        doc["simulation"]["trajectory_interval_s"] = json!(0.002);
        doc["simulation"]["time_step_s"] = json!(0.002);
        if k % 2 == 1 {
            doc["simulation"]["integrator"] = json!("adaptive");
        }
        let spec: CaseSpec = serde_json::from_value(doc).unwrap();
        let Ok(case) = Case::try_from(spec) else { continue }; // a vehicle starting inside the wall
        let mut buffers = TrialBuffers::default();
        let Ok(trial) = simulate_trial(&case, &case.settings, &mut buffers) else { continue }; // a failed primary
        simulated += 1;
        if let Some((d, t)) = overlap_after_separation(&specs, &buffers, 0.02) {
            separated += 1;
            worst = worst.max(d);
            assert!(d <= 0.05, "case {k}: outlines overlap by {d:.3} m at t = {t:.3} s after separating");
        }
        let models = [&case.motions[0].model, &case.motions[1].model];
        for i in &buffers.vehicle_impacts {
            assert_impulse_invariants(models, i, &format!("case {k} t {:.3}", i.t_s));
        }
        with_impacts += usize::from(!buffers.vehicle_impacts.is_empty());
        if let Some((p, n)) = wall {
            for (spec, r) in specs.iter().zip(&buffers.runouts) {
                for s in &r.trajectory {
                    let depth = corners(spec, s.position_m, s.heading_rad)
                        .iter()
                        .map(|c| (c - p).dot(&n))
                        .fold(f64::NEG_INFINITY, f64::max);
                    assert!(depth <= 0.05, "case {k}: {} is {depth:.3} m inside the wall at t = {}", spec.id, s.t_s);
                }
            }
        }
        assert!(trial.joint.is_some(), "case {k}: the vehicles were not run out together");
    }
    println!("{simulated} simulated, {separated} separated, {with_impacts} with secondary impacts, worst overlap {worst:.4} m");
    assert!(simulated >= 200, "only {simulated} of the set simulated");
    assert!(with_impacts >= 15, "only {with_impacts} cases with a secondary impact");
}

/// Rear-end: the striker rolls (brakes off), the struck car ahead locks its wheels, so after the
/// primary impact pushes it ahead it stops sooner and the striker runs into it again. That second
/// contact must be a secondary impact whose relative normal contact speed after is e times the
/// one before (1e-6 relative: the cars are aligned, so the contact is central and full), while
/// with secondary impacts off the two outlines overlap by more than 0.5 m (the check can fail).
#[test]
fn rear_end_with_the_struck_car_braked_meets_again_with_restitution() {
    let (a, b) = (car("a"), car("b"));
    let front = a.cg_to_front_axle_m + a.front_overhang_m - 0.1;
    let rear = b.cg_to_front_axle_m + b.front_overhang_m - b.length_m + 0.1;
    let e = 0.3;
    let doc = |secondary_on: bool| {
        let mut d = collision_case(
            [&a, &b],
            [(Vec2::new(-front, 0.0), 0.0, 15.0), (Vec2::new(-rear, 0.0), 0.0, 5.0)],
            [[0.0; 4], [1.0; 4]],
            0.0,
            0.2,
            0.5,
            json!({ "restitution": e, "impulse_ratio": 0.5 }),
            json!([]),
        );
        d["simulation"]["secondary_impacts"] = json!(secondary_on);
        d
    };
    let (case, _, buffers) = simulate(doc(true));
    let impacts = &buffers.vehicle_impacts;
    assert!(!impacts.is_empty(), "no secondary impact");
    let first = &impacts[0];
    let vc = |s: &InitialState| s.velocity_mps + s.yaw_rate_rps * perp(first.point_m - s.position_m);
    let vn = |s: &[InitialState; 2]| (vc(&s[0]) - vc(&s[1])).dot(&first.normal);
    let (before, after) = (vn(&first.before), vn(&first.after));
    println!("second contact at t = {:.3} s: V_n {before:.4} -> {after:.4} m/s", first.t_s);
    assert!(before > 0.5, "the cars approach at the second contact ({before} m/s)");
    assert!((after + e * before).abs() <= 1e-6 * before, "V_n after {after}, expected {}", -e * before);
    assert!(first.normal.x > 0.999, "normal {:?} along the cars' axis", first.normal);
    let models = [&case.motions[0].model, &case.motions[1].model];
    assert_impulse_invariants(models, first, "rear-end");
    // Energy: the struck car's locked-wheel deceleration µg, the striker's floor only.
    assert!(case.friction * G > 5.0);
    let specs = [a.clone(), b.clone()];
    let on = overlap_after_separation(&specs, &buffers, 0.02).expect("separated");
    assert!(on.0 <= 0.05, "with secondary impacts: overlap {:.3} m at t = {:.3}", on.0, on.1);
    let (_, trial_off, off) = simulate(doc(false));
    assert!(trial_off.joint.is_none() && off.vehicle_impacts.is_empty());
    let worst = overlap_after_separation(&specs, &off, 0.02).expect("separated").0;
    println!("overlap with secondary impacts {:.4} m, without {worst:.3} m", on.0);
    assert!(worst > 0.5, "without secondary impacts the cars should pass into each other ({worst} m)");
}

/// `simulation.secondary_impacts: false` gives exactly the independent run-outs: each vehicle's
/// record is bit-identical to a single-vehicle run-out from its post-impact state.
#[test]
fn secondary_impacts_off_is_the_independent_runouts() {
    let mut rng = SplitMix64(7);
    for k in 0..6 {
        let (mut doc, _, _) = random_case(&mut rng, k);
        doc["simulation"]["secondary_impacts"] = json!(false);
        doc["obstacles"] = json!([]);
        let (case, trial, buffers) = simulate(doc);
        for v in 0..2 {
            let m = &case.motions[v];
            let mut single = crashfit::motion::RunoutBuffers::default();
            let summary = crashfit::motion::simulate_runout(
                &m.model,
                case.friction,
                &trial.starts[v],
                &m.controls,
                &case.settings,
                &mut single,
            )
            .unwrap();
            assert_eq!(summary, trial.runouts[v], "case {k} vehicle {v}");
            assert_eq!(single.trajectory, buffers.runouts[v].trajectory, "case {k} vehicle {v}");
        }
    }
}

/// Without a second contact the joint run-out is the independent run-outs but for where steps
/// end: at every RK4 step from 1 ms down to 0.2 ms both vehicles of the flagship cases come to
/// rest within 1 mm and 0.01° of where they do with secondary impacts off. (At 0.25 ms a rounding
/// sliver of a catch-up step once sent the E250 of `flagship_scene.json` 19.6 m and 459° astray:
/// its acceleration rate was measured over nearly no time.)
#[test]
fn without_a_second_contact_the_joint_runout_is_the_independent_one_at_any_step() {
    for name in ["flagship.json", "flagship_scene.json", "flagship_no_steering.json"] {
        for dt in [1e-3, 5e-4, 2.5e-4, 2e-4] {
            let run = |on: bool| {
                let mut spec = crate::common::fixture_spec(name);
                spec.fit = None;
                spec.simulation.time_step_s = dt;
                spec.simulation.secondary_impacts = on;
                crate::common::run(spec)
            };
            let (on, off) = (run(true), run(false));
            assert_eq!(on.impacts.len(), 1, "{name} at {dt} s: a second contact");
            for (a, b) in on.vehicles.iter().zip(&off.vehicles) {
                let dp = (Vec2::from(a.rest.position_m) - Vec2::from(b.rest.position_m)).norm();
                let dpsi = (a.rest.heading_deg - b.rest.heading_deg).abs();
                assert!(dp < 1e-3 && dpsi < 0.01, "{name} {} at {dt} s: {dp} m, {dpsi}°", a.vehicle);
            }
        }
    }
}

/// A secondary impact appears in `impacts` as kind `vehicle`, after the primary, with both ids.
#[test]
fn secondary_impacts_are_listed_in_time_order() {
    let (a, b) = (car("a"), car("b"));
    let front = a.cg_to_front_axle_m + a.front_overhang_m - 0.1;
    let rear = b.cg_to_front_axle_m + b.front_overhang_m - b.length_m + 0.1;
    let doc = collision_case(
        [&a, &b],
        [(Vec2::new(-front, 0.0), 0.0, 15.0), (Vec2::new(-rear, 0.0), 0.0, 5.0)],
        [[0.0; 4], [1.0; 4]],
        0.0,
        0.2,
        0.5,
        json!({}),
        json!([]),
    );
    let result = crate::common::run(serde_json::from_value(doc).unwrap());
    assert_eq!(result.impacts[0].kind, ImpactKind::Primary);
    let vehicle: Vec<_> = result.impacts.iter().filter(|i| i.kind == ImpactKind::Vehicle).collect();
    assert!(!vehicle.is_empty());
    assert!(result.impacts.windows(2).all(|w| w[0].t_s <= w[1].t_s));
    for i in vehicle {
        assert_eq!(i.vehicles, ["a", "b"]);
        assert_eq!(i.delta_v_mps.len(), 2);
        assert!(i.energy_loss_j >= 0.0 && i.t_s > 0.0);
    }
}

/// `collision.secondary` out of range is refused, naming the field's JSON pointer.
#[test]
fn secondary_parameters_out_of_range_name_their_pointer() {
    let (a, b) = (car("a"), car("b"));
    let front = a.cg_to_front_axle_m + a.front_overhang_m - 0.1;
    let rear = b.cg_to_front_axle_m + b.front_overhang_m - b.length_m + 0.1;
    for (secondary, model, pointer) in [
        (json!({ "restitution": 1.5 }), "kudlich_slibar", "/collision/secondary/restitution"),
        (json!({ "restitution": -0.1 }), "kudlich_slibar", "/collision/secondary/restitution"),
        (json!({ "impulse_ratio": 6.0 }), "kudlich_slibar", "/collision/secondary/impulse_ratio"),
        (json!({ "impulse_ratio": 1.5 }), "brach", "/collision/secondary/impulse_ratio"),
    ] {
        let mut doc = collision_case(
            [&a, &b],
            [(Vec2::new(-front, 0.0), 0.0, 15.0), (Vec2::new(-rear, 0.0), 0.0, 5.0)],
            [[0.0; 4], [1.0; 4]],
            0.0,
            0.2,
            0.5,
            secondary.clone(),
            json!([]),
        );
        doc["collision"]["model"] = json!(model);
        let problems = crashfit::case::case_from_json(&doc.to_string()).expect_err("refused");
        assert!(problems.0.iter().any(|p| p.pointer == pointer), "{secondary} ({model}): {problems}");
    }
    let mut doc = collision_case(
        [&a, &b],
        [(Vec2::new(-front, 0.0), 0.0, 15.0), (Vec2::new(-rear, 0.0), 0.0, 5.0)],
        [[0.0; 4], [1.0; 4]],
        0.0,
        0.2,
        0.5,
        json!({ "bounce": 1 }),
        json!([]),
    );
    doc["collision"]["model"] = json!("kudlich_slibar");
    assert!(crashfit::case::case_from_json(&doc.to_string()).is_err(), "unknown key refused");
}

/// The integrators agree on the rear-end's second contact (time within 5 ms).
#[test]
fn both_integrators_find_the_second_contact() {
    let (a, b) = (car("a"), car("b"));
    let front = a.cg_to_front_axle_m + a.front_overhang_m - 0.1;
    let rear = b.cg_to_front_axle_m + b.front_overhang_m - b.length_m + 0.1;
    let times: Vec<f64> = [IntegratorName::Rk4, IntegratorName::Adaptive]
        .into_iter()
        .map(|integrator| {
            let mut doc = collision_case(
                [&a, &b],
                [(Vec2::new(-front, 0.0), 0.0, 15.0), (Vec2::new(-rear, 0.0), 0.0, 5.0)],
                [[0.0; 4], [1.0; 4]],
                0.0,
                0.2,
                0.5,
                json!({}),
                json!([]),
            );
            doc["simulation"]["integrator"] = serde_json::to_value(integrator).unwrap();
            let (_, _, buffers) = simulate(doc);
            buffers.vehicle_impacts[0].t_s
        })
        .collect();
    assert!((times[0] - times[1]).abs() < 5e-3, "{times:?}");
}

/// A re-contact while the outlines still slide through the primary impact's crush zone
/// (`crush_zone_recontact.json`: the SUV's front slides along the car's flank at about 21 m/s
/// and strikes it again some 37 ms after the primary impact) is found at the same moment whatever
/// the integrator's step: adaptive at 10⁻³ to 10⁻⁶ m and RK4 at 1 and 0.5 ms land it within 1 ms
/// of RK4 at 0.25 ms, and bring both vehicles to rest within 5 cm of it (RK4 itself moves them by
/// 4 cm between 1 and 0.25 ms). Adaptive steps had crossed the sliding contact whole: at 10⁻⁴ m the
/// re-contact came 9 ms late and a vehicle came to rest 0.85 m away.
#[test]
fn a_recontact_in_the_crush_zone_does_not_depend_on_the_step() {
    let run = |integrator: IntegratorName, dt: f64, tolerance_m: f64| {
        let mut spec = crate::common::fixture_spec("crush_zone_recontact.json");
        spec.simulation.integrator = integrator;
        spec.simulation.time_step_s = dt;
        spec.simulation.tolerance_m = tolerance_m;
        let result = crate::common::run(spec);
        let first = result.impacts.iter().find(|i| i.kind == ImpactKind::Vehicle).map(|i| i.t_s);
        (first.expect("a re-contact"), result)
    };
    let (t_ref, reference) = run(IntegratorName::Rk4, 2.5e-4, 1e-5);
    assert!(t_ref < 0.1, "the re-contact comes during the sliding, at {t_ref} s");
    let mut variants = vec![(IntegratorName::Rk4, 1e-3, 1e-5), (IntegratorName::Rk4, 5e-4, 1e-5)];
    variants.extend([1e-3, 1e-4, 1e-5, 1e-6].map(|tol| (IntegratorName::Adaptive, 1e-3, tol)));
    for (integrator, dt, tol) in variants {
        let (t, result) = run(integrator, dt, tol);
        let label = format!("{integrator:?} at {dt} s / {tol} m");
        assert!((t - t_ref).abs() < 1e-3, "{label}: re-contact at {t} s, reference {t_ref} s");
        for (a, b) in result.vehicles.iter().zip(&reference.vehicles) {
            let d = (Vec2::from(a.rest.position_m) - Vec2::from(b.rest.position_m)).norm();
            assert!(d < 0.05, "{label}: {} rests {d} m from the reference", a.vehicle);
        }
    }
}
