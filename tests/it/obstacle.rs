//! Fixed obstacles in the run-out (physics.md §9) against closed forms and the impulse
//! invariants: the head-on wall rebound, a glancing frictionless wall, a pole, a seeded set of
//! random run-outs, a resting contact, and the validation of the `obstacles` block.

use crashfit::case::{Case, CaseSpec, ImpactKind, IntegratorName};
use crashfit::geom::{perp, Vec2};
use crashfit::motion::obstacle::{Outline, CONTACT_SLOP_M};
use crashfit::motion::ObstacleImpact;
use crashfit::pipeline::{simulate_trial, TrialBuffers};
use crashfit::units::G;
use serde_json::json;

use crate::common::{fixture_spec, run, SplitMix64};

const MU: f64 = 0.75;

/// The straight-skid car (locked wheels, µ 0.75) at `speed` heading `heading_deg` from the
/// origin, among `obstacles`.
fn skid_among(speed: f64, heading_deg: f64, obstacles: serde_json::Value) -> CaseSpec {
    let mut spec = serde_json::to_value(fixture_spec("straight_skid.json")).unwrap();
    spec["motion"][0]["at_impact"]["speed_mps"] = json!(speed);
    spec["motion"][0]["at_impact"]["heading_deg"] = json!(heading_deg);
    spec["obstacles"] = obstacles;
    serde_json::from_value(spec).unwrap()
}

fn both_integrators(spec: CaseSpec) -> [(&'static str, CaseSpec); 2] {
    let mut adaptive = spec.clone();
    adaptive.simulation.integrator = IntegratorName::Adaptive;
    [("rk4", spec), ("adaptive", adaptive)]
}

/// Simulate through the pipeline; the trial's per-vehicle obstacle impacts and buffers.
fn trial(spec: CaseSpec) -> (Case, crashfit::pipeline::Trial, TrialBuffers) {
    let case = Case::try_from(spec).unwrap_or_else(|p| panic!("invalid case: {p}"));
    let mut buffers = TrialBuffers::default();
    let t = simulate_trial(&case, &case.settings, &mut buffers).expect("simulated");
    (case, t, buffers)
}

fn kinetic_energy(m: f64, i: f64, v: Vec2, w: f64) -> f64 {
    0.5 * (m * v.norm_squared() + i * w * w)
}

/// Velocity of the contact point after an impact (from the record's pre state and changes).
fn contact_velocity_after(i: &ObstacleImpact) -> Vec2 {
    let r = i.point_m - i.position_m;
    (i.velocity_before_mps + i.delta_velocity_mps) + (i.yaw_rate_before_rps + i.delta_yaw_rate_rps) * perp(r)
}

/// A locked-wheel car sliding head-on, without rotation, into a wall of restitution e: it reaches
/// the wall at √(v₀² − 2µg·d), rebounds at e times that normal contact speed, and slides back
/// (e·v)²/(2µg). Tolerance 1 % on each leg and on the rebound speed; no rotation (1e-9 rad/s).
#[test]
fn head_on_wall_rebounds_with_restitution_and_skids_each_leg() {
    let (v0, gap, e) = (12.0, 5.0, 0.4);
    let front = 1.3613 + 0.95;
    let wall_x = front + gap;
    let obstacles = json!([{ "id": "wall", "from_m": [wall_x, -10.0], "to_m": [wall_x, 10.0],
                             "restitution": e, "impulse_ratio": 0.6 }]);
    for (integrator, spec) in both_integrators(skid_among(v0, 0.0, obstacles.clone())) {
        let (case, t, buffers) = trial(spec.clone());
        let impacts = &buffers.runouts[0].impacts;
        assert_eq!(impacts.len(), 1, "{integrator}: {impacts:?}");
        let i = impacts[0];
        // Leg 1: the contact speed after sliding the distance to the contact.
        let d1 = i.point_m.x - front;
        assert!((d1 - gap).abs() <= 2.0 * CONTACT_SLOP_M, "{integrator}: contact at {d1}");
        let v1 = (v0 * v0 - 2.0 * MU * G * d1).sqrt();
        assert!((i.approach_speed_mps - v1).abs() < 0.01 * v1, "{integrator}: {} vs {v1}", i.approach_speed_mps);
        assert!((i.normal.x - 1.0).abs() < 1e-9 && i.point_m.y.abs() < 1e-9, "{integrator}: {i:?}");
        // Rebound: V_n' = −e·V_n.
        let rebound = -(i.velocity_before_mps + i.delta_velocity_mps).x;
        assert!((rebound - e * i.approach_speed_mps).abs() < 0.01 * e * i.approach_speed_mps, "{integrator}");
        // Leg 2: the rebound skid from the contact.
        let end = &t.runouts[0].end;
        assert!(t.runouts[0].rest_reached);
        let d2 = (i.position_m.x - end.position_m.x).abs();
        let expected = rebound * rebound / (2.0 * MU * G);
        assert!((d2 - expected).abs() < 0.01 * expected, "{integrator}: leg 2 {d2} vs {expected}");
        assert!(end.heading_rad.abs() < 1e-9 && t.runouts[0].peak_yaw_rate_rps < 1e-9, "{integrator}");
        // The result lists the impact.
        let result = crashfit::case::simulate_case(&case).unwrap();
        assert_eq!(result.impacts.len(), 1);
        assert_eq!(result.impacts[0].kind, ImpactKind::Obstacle);
        assert_eq!(result.impacts[0].obstacle.as_deref(), Some("wall"));
        assert_eq!(result.impacts[0].vehicles, ["car"]);
        assert!((result.impacts[0].normal_deg).abs() < 1e-6);
    }
}

/// A glancing impact of the car's corner on a frictionless wall (impulse_ratio 0): the impulse is
/// along the wall's normal, so the CG velocity along the wall is unchanged (1e-9 of the speed)
/// while the normal component reverses; the contact point's normal velocity after is −e times
/// before (1e-6 m/s).
#[test]
fn glancing_frictionless_wall_changes_only_the_normal_velocity() {
    let e = 0.3;
    let obstacles = json!([{ "id": "barrier", "from_m": [-20.0, 2.5], "to_m": [60.0, 2.5],
                             "restitution": e, "impulse_ratio": 0.0 }]);
    for (integrator, mut spec) in both_integrators(skid_among(20.0, 15.0, obstacles.clone())) {
        spec.motion[0].after_impact.brake_factors = Default::default();
        let (_, _, buffers) = trial(spec);
        let impacts = &buffers.runouts[0].impacts;
        assert!(!impacts.is_empty(), "{integrator}");
        let i = impacts[0];
        assert!((i.normal - Vec2::new(0.0, 1.0)).norm() < 1e-9, "{integrator}: normal {:?}", i.normal);
        let speed = i.velocity_before_mps.norm();
        assert!(
            i.delta_velocity_mps.x.abs() < 1e-9 * speed,
            "{integrator}: tangential change {:?}",
            i.delta_velocity_mps
        );
        assert!(i.delta_velocity_mps.y < 0.0, "{integrator}");
        let after = contact_velocity_after(&i);
        assert!((after.y + e * i.approach_speed_mps).abs() < 1e-6, "{integrator}: {after:?}");
    }
}

/// A pole hit off the car's axis: the impulse at the contact point keeps the vehicle's angular
/// momentum about that point (1e-9 relative), the contact's normal velocity after is −e times
/// before (1e-6 m/s), the normal points from the car to the pole's centre (1e-9), energy is lost
/// and the car ends clear of the pole.
#[test]
fn pole_hit_off_axis() {
    let (e, radius) = (0.2, 0.15);
    let centre = Vec2::new(1.3613 + 0.95 + 3.0 + radius, 0.5);
    let obstacles = json!([{ "id": "pole", "center_m": [centre.x, centre.y], "radius_m": radius,
                             "restitution": e, "impulse_ratio": 0.5 }]);
    let spec = skid_among(10.0, 0.0, obstacles);
    let m = spec.vehicles[0].mass_kg;
    let iz = spec.vehicles[0].yaw_inertia_kgm2;
    for (integrator, spec) in both_integrators(spec) {
        let (case, t, buffers) = trial(spec);
        let impacts = &buffers.runouts[0].impacts;
        assert!(!impacts.is_empty(), "{integrator}");
        let i = impacts[0];
        let towards = (centre - i.point_m).normalize();
        assert!((towards - i.normal).norm() < 1e-6, "{integrator}: {:?} vs {towards:?}", i.normal);
        let r = i.point_m - i.position_m;
        let l = |v: Vec2, w: f64| iz * w + m * (-r).perp(&v);
        let (v_after, w_after) =
            (i.velocity_before_mps + i.delta_velocity_mps, i.yaw_rate_before_rps + i.delta_yaw_rate_rps);
        let l0 = l(i.velocity_before_mps, i.yaw_rate_before_rps);
        assert!((l(v_after, w_after) - l0).abs() < 1e-9 * (l0.abs() + m * r.norm() * i.velocity_before_mps.norm()));
        assert!(w_after.abs() > 0.1, "{integrator}: an off-axis hit turns the car");
        let after = contact_velocity_after(&i);
        assert!((after.dot(&i.normal) + e * i.approach_speed_mps).abs() < 1e-6, "{integrator}");
        let ke0 = kinetic_energy(m, iz, i.velocity_before_mps, i.yaw_rate_before_rps);
        assert!(kinetic_energy(m, iz, v_after, w_after) < ke0);
        let end = &t.runouts[0].end;
        let outline = &case.motions[0].model.outline;
        let obstacle = &case.obstacles[0];
        let p = crashfit::motion::obstacle::probe(outline, obstacle, 0, end.position_m, end.heading_rad, 1.0);
        assert!(p.is_none_or(|p| p.distance_m > -CONTACT_SLOP_M), "{integrator}: ends inside the pole");
    }
}

/// Penetration of an outline into an obstacle, m (0 when clear), from the geometry alone: for a
/// long wall, the deepest corner beyond its line on the far side from the start; for a pole, how
/// far the circle reaches into the rectangle.
fn penetration_m(outline: &Outline, pos: Vec2, heading: f64, obstacle: &Obstacle) -> f64 {
    match obstacle {
        Obstacle::Wall { point, normal } => {
            outline.corners_m(pos, heading).iter().map(|c| (c - point).dot(normal)).fold(0.0f64, f64::max)
        }
        Obstacle::Pole { centre, radius } => {
            // Distance from the centre to the rectangle (0 inside) in the body frame.
            let local = crashfit::geom::world_to_body(centre - pos, heading) - outline.center_body_m;
            let h = outline.half_extents_m;
            let (dx, dy) = (local.x.abs() - h.x, local.y.abs() - h.y);
            let outside = dx.max(0.0).hypot(dy.max(0.0));
            let inside = dx.max(dy).min(0.0);
            (radius - (outside + inside)).max(0.0)
        }
    }
}

enum Obstacle {
    /// A wall through `point` with unit `normal` pointing away from the vehicle's side.
    Wall {
        point: Vec2,
        normal: Vec2,
    },
    Pole {
        centre: Vec2,
        radius: f64,
    },
}

/// 240 seeded random run-outs (speed 3–30 m/s, any heading, yaw rate ±120 °/s, random brakes,
/// both integrators) towards a random long wall or pole ahead: at no accepted step (every step is
/// a trajectory sample here) does a vehicle enter an obstacle by more than 5 cm, and no impulse
/// gains energy (1e-9 relative).
#[test]
fn random_runouts_never_enter_obstacles_nor_gain_energy() {
    let mut rng = SplitMix64(2024);
    let base = fixture_spec("straight_skid.json");
    let (m, iz) = (base.vehicles[0].mass_kg, base.vehicles[0].yaw_inertia_kgm2);
    let mut impacts_seen = 0;
    for k in 0..240 {
        let heading = rng.range(-180.0, 180.0);
        let speed = rng.range(3.0, 30.0);
        let ahead = crashfit::geom::unit(heading.to_radians() + rng.range(-0.6, 0.6));
        let distance = rng.range(3.5, 15.0);
        let e = rng.range(0.0, 0.6);
        let mu = rng.range(0.0, 1.0);
        let (json_obstacle, obstacle) = if rng.next_f64() < 0.5 {
            let point = distance * ahead;
            let tilt = rng.range(-1.0, 1.0);
            let normal = crashfit::geom::unit(ahead.y.atan2(ahead.x) + tilt);
            let along = perp(normal) * 200.0;
            let (a, b) = (point - along, point + along);
            (
                json!({ "id": "o", "from_m": [a.x, a.y], "to_m": [b.x, b.y], "restitution": e, "impulse_ratio": mu }),
                Obstacle::Wall { point, normal },
            )
        } else {
            let radius = rng.range(0.1, 0.6);
            let centre = distance * ahead;
            (
                json!({ "id": "o", "center_m": [centre.x, centre.y], "radius_m": radius, "restitution": e,
                        "impulse_ratio": mu }),
                Obstacle::Pole { centre, radius },
            )
        };
        let mut spec = skid_among(speed, heading, json!([json_obstacle]));
        spec.motion[0].at_impact.course_deg = Some(heading + rng.range(-30.0, 30.0));
        spec.motion[0].at_impact.yaw_rate_dps = rng.range(-120.0, 120.0);
        let b = &mut spec.motion[0].after_impact.brake_factors;
        (b.front_left, b.front_right, b.rear_left, b.rear_right) =
            (rng.next_f64(), rng.next_f64(), rng.next_f64(), rng.next_f64());
        spec.simulation.trajectory_interval_s = spec.simulation.time_step_s;
        spec.simulation.max_time_s = 8.0;
        if k % 2 == 1 {
            spec.simulation.integrator = IntegratorName::Adaptive;
        }
        let Ok(case) = Case::try_from(spec.clone()) else { continue }; // a start inside the obstacle
        let mut buffers = TrialBuffers::default();
        simulate_trial(&case, &case.settings, &mut buffers).unwrap_or_else(|e| panic!("run {k}: {e}"));
        let outline = case.motions[0].model.outline;
        for s in &buffers.runouts[0].trajectory {
            let depth = penetration_m(&outline, s.position_m, s.heading_rad, &obstacle);
            assert!(depth <= 0.05, "run {k}: {depth} m inside at t = {}", s.t_s);
        }
        for i in &buffers.runouts[0].impacts {
            let before = kinetic_energy(m, iz, i.velocity_before_mps, i.yaw_rate_before_rps);
            let after = kinetic_energy(
                m,
                iz,
                i.velocity_before_mps + i.delta_velocity_mps,
                i.yaw_rate_before_rps + i.delta_yaw_rate_rps,
            );
            assert!(after <= before * (1.0 + 1e-9), "run {k}: energy {before} -> {after} J");
            assert!(i.energy_loss_j >= -1e-6 * before, "run {k}");
            impacts_seen += 1;
        }
    }
    assert!(impacts_seen > 100, "only {impacts_seen} impacts in the set");
}

/// Lasting contact: a car sliding into a wall at 10°, and a car steered into the wall that scrapes
/// along it, come to rest at the wall with few impulses (impacts, and resting contacts that only
/// remove the approach), no energy gain over any step, and not sunk in.
#[test]
fn sliding_into_a_wall_comes_to_rest_against_it_without_chatter() {
    let half_w = 0.89;
    let wall_y = half_w + 0.3;
    let obstacles = json!([{ "id": "wall", "from_m": [-50.0, wall_y], "to_m": [150.0, wall_y],
                             "restitution": 0.0, "impulse_ratio": 0.5 }]);
    let mut sliding = skid_among(15.0, 0.0, obstacles.clone());
    sliding.motion[0].at_impact.course_deg = Some(10.0);
    let mut steered = skid_among(8.0, 3.0, obstacles.clone());
    let b = &mut steered.motion[0].after_impact;
    b.brake_factors = serde_json::from_value(json!({ "front_left": 0.2, "front_right": 0.2, "rear_left": 0.2,
                                                     "rear_right": 0.2 }))
    .unwrap();
    b.steering_wheel_deg = vec![[0.0, 0.0], [0.3, 90.0]];
    for (label, spec) in [("sliding", sliding), ("steered", steered)] {
        for (integrator, spec) in both_integrators(spec) {
            let (case, t, buffers) = trial(spec);
            let summary = &t.runouts[0];
            assert!(summary.rest_reached, "{label} {integrator}");
            let impulses = summary.obstacle_impacts as u64 + summary.resting_contacts;
            let outline = case.motions[0].model.outline;
            let end = &summary.end;
            let gap = outline
                .corners_m(end.position_m, end.heading_rad)
                .iter()
                .map(|c| wall_y - c.y)
                .fold(f64::INFINITY, f64::min);
            println!(
                "{label} {integrator}: {} impacts, {} resting contacts over {} steps (of {}), rest {gap:.4} m from the wall, \
                 heading {:.2}°, at t = {:.2} s",
                summary.obstacle_impacts,
                summary.resting_contacts,
                summary.resting_contact_steps,
                summary.steps,
                end.heading_rad.to_degrees(),
                summary.end_time_s
            );
            assert!(summary.obstacle_impacts >= 1 && impulses <= 10, "{label} {integrator}: {impulses} impulses");
            // At the wall (the wall's friction may turn it a little away): within 10 cm, not sunk in.
            assert!((-CONTACT_SLOP_M..0.10).contains(&gap), "{label} {integrator}: {gap} m from the wall");
            let ke =
                |s: &crashfit::motion::TrajectorySample| kinetic_energy(1361.0, 2034.0, s.velocity_mps, s.yaw_rate_rps);
            for s in buffers.runouts[0].trajectory.windows(2) {
                assert!(
                    ke(&s[1]) <= ke(&s[0]) * (1.0 + 1e-9) + 1e-9,
                    "{label} {integrator}: energy rose at {}",
                    s[1].t_s
                );
            }
        }
    }
}

/// A vehicle starting inside an obstacle, and each malformed obstacle, is refused with the
/// field's pointer.
#[test]
fn obstacle_validation_names_the_field() {
    let cases: Vec<(serde_json::Value, &str)> = vec![
        (
            json!([{ "id": "a", "from_m": [10.0, 0.0], "to_m": [10.0, 0.0], "restitution": 0.1, "impulse_ratio": 0.5 }]),
            "/obstacles/0/to_m",
        ),
        (
            json!([{ "id": "a", "center_m": [10.0, 0.0], "radius_m": 0.0, "restitution": 0.1, "impulse_ratio": 0.5 }]),
            "/obstacles/0/radius_m",
        ),
        (
            json!([{ "id": "a", "center_m": [10.0, 0.0], "radius_m": 0.2, "restitution": 1.5, "impulse_ratio": 0.5 }]),
            "/obstacles/0/restitution",
        ),
        (
            json!([{ "id": "a", "center_m": [10.0, 0.0], "radius_m": 0.2, "restitution": 0.1, "impulse_ratio": -1.0 }]),
            "/obstacles/0/impulse_ratio",
        ),
        (
            json!([{ "id": "a", "center_m": [10.0, 0.0], "radius_m": 0.2, "restitution": 0.1, "impulse_ratio": 0.5 },
                { "id": "a", "center_m": [20.0, 0.0], "radius_m": 0.2, "restitution": 0.1, "impulse_ratio": 0.5 }]),
            "/obstacles/1/id",
        ),
        (
            json!([{ "id": "a", "center_m": [10.0, 0.0], "restitution": 0.1, "impulse_ratio": 0.5 }]),
            "/obstacles/0/radius_m",
        ),
        (json!([{ "id": "a", "from_m": [10.0, 0.0], "restitution": 0.1, "impulse_ratio": 0.5 }]), "/obstacles/0/to_m"),
        (json!([{ "id": "a", "restitution": 0.1, "impulse_ratio": 0.5 }]), "/obstacles/0"),
        (
            json!([{ "id": "a", "center_m": [0.5, 0.0], "radius_m": 0.2, "restitution": 0.1, "impulse_ratio": 0.5 }]),
            "/motion/0/at_impact/position_m",
        ),
    ];
    for (obstacles, pointer) in cases {
        let spec = skid_among(10.0, 0.0, obstacles.clone());
        let problems = Case::try_from(spec).err().unwrap_or_else(|| panic!("accepted {obstacles}"));
        assert!(problems.0.iter().any(|p| p.pointer == pointer), "{pointer}: {problems}");
    }
    // A non-finite coordinate and an unknown key, through the JSON reader.
    let mut doc = serde_json::to_value(skid_among(10.0, 0.0, json!([]))).unwrap();
    doc["obstacles"] = json!([{ "id": "a", "center_m": [10.0, 12345.678], "radius_m": 0.2, "restitution": 0.1,
                                "impulse_ratio": 0.5, "height_m": 1.0 }]);
    let text = doc.to_string().replace("12345.678", "1e999");
    let problems = crashfit::case::case_from_json(&text).unwrap_err();
    assert!(problems.0.iter().any(|p| p.pointer.starts_with("/obstacles/0/")), "{problems}");
}

/// A two-vehicle case lists the primary impact first, then the obstacle impacts in time order.
#[test]
fn impacts_list_the_primary_impact_first() {
    let mut spec = fixture_spec("flagship.json");
    let result = run(spec.clone());
    assert_eq!(result.impacts.len(), 1);
    assert_eq!(result.impacts[0].kind, ImpactKind::Primary);
    assert_eq!(result.impacts[0].delta_v_mps.len(), 2);
    // A wall across the first vehicle's run-out path, 3 m past where it comes to rest.
    let rest = result.vehicles[0].rest.position_m;
    let start = spec.motion_of(0).at_impact.position_m;
    let dir = Vec2::new(rest[0] - start[0], rest[1] - start[1]).normalize();
    let at = Vec2::new(rest[0], rest[1]) - 1.0 * dir;
    let along = perp(dir) * 30.0;
    spec.obstacles = serde_json::from_value(json!([{ "id": "wall", "from_m": [at.x - along.x, at.y - along.y],
        "to_m": [at.x + along.x, at.y + along.y], "restitution": 0.1, "impulse_ratio": 0.5 }]))
    .unwrap();
    let result = run(spec);
    assert_eq!(result.impacts[0].kind, ImpactKind::Primary);
    assert!(result.impacts.len() >= 2, "{:?}", result.impacts);
    assert!(result.impacts[1..].iter().all(|i| i.kind == ImpactKind::Obstacle && i.t_s > 0.0));
    assert!(result.impacts.windows(2).all(|w| w[0].t_s <= w[1].t_s));
}
