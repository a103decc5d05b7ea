//! Parameter-recovery suite (issue 4): ten synthetic two-vehicle collisions of different geometry
//! and brake/steer patterns. Each truth case is simulated here, its rest poses and three
//! intermediate poses per vehicle (times discarded) become the evidence, and the fit must find
//! both impact speeds again from wide ranges, with restitution, impulse ratio, impulse-point
//! offset and normal free as well.

use crashfit::case::{Case, CaseResult, CaseSpec};
use crashfit::collision::Regime;
use crashfit::fit::{FitProblem, FitReport, Stopped};
use crashfit::geom::Vec2;
use crashfit::units::MPS_PER_MPH;
use crashfit::vehicle::VehicleSpec;
use serde_json::json;

use crate::common::run;

/// Speed search ranges, mph: vehicle 1 (the striking one) and vehicle 2. Every truth speed is at
/// least 5 mph from the centre of its range, so a fit that stays in the middle cannot pass.
const SPEED_RANGE_MPH: [(f64, f64); 2] = [(10.0, 90.0), (5.0, 70.0)];
/// A speed counts as recovered within this, mph.
const RECOVERY_TOLERANCE_MPH: f64 = 1.0;
/// Cases of the ten that must recover every speed.
const REQUIRED_RECOVERIES: usize = 9;
/// Evaluation budget per fit; explicit (not the default) so results do not depend on wall time.
/// `CRASHFIT_RECOVERY_MAX_EVALUATIONS` overrides it for quick harness checks and tuning runs.
const MAX_EVALUATIONS: u64 = 3000;
/// Generous wall-clock limit: the evaluation budget, not the clock, must end each fit.
const TIME_LIMIT_S: f64 = 600.0;
const SEED: u64 = 11;
/// Shares of each vehicle's time to rest at which intermediate poses are taken.
const INTERMEDIATE_SHARES: [f64; 3] = [0.25, 0.5, 0.75];
/// Depth of the impulse point inside an outline (crush), m.
const INSET_M: f64 = 0.15;

/// Brake factors [front_left, front_right, rear_left, rear_right].
type Brakes = [f64; 4];
/// Rolling (the 1 % floor) except a right rear jammed by the damage.
const JAMMED_RIGHT_REAR: Brakes = [0.01, 0.01, 0.01, 1.0];
const LOCKED_REARS: Brakes = [0.01, 0.01, 1.0, 1.0];
const HALF_FRONTS: Brakes = [0.5, 0.5, 0.05, 0.05];
const ALL_LOCKED: Brakes = [1.0; 4];
/// The paper's E250: rolling fronts, jammed left rear, dragging right rear.
const JAMMED_LEFT_REAR: Brakes = [0.01, 0.01, 1.0, 0.25];

/// One vehicle of a truth case.
struct Side {
    vehicle: VehicleSpec,
    heading_deg: f64,
    speed_mph: f64,
    /// The impulse point in this vehicle's body frame (x forward, y left), m.
    poi_body_m: [f64; 2],
    brakes: Brakes,
    steering_wheel_deg: Vec<[f64; 2]>,
}

/// A truth case: the impulse point is the world origin; `normal_deg` points from vehicle 1 into 2.
struct Truth {
    name: &'static str,
    sides: [Side; 2],
    normal_deg: f64,
    restitution: f64,
    impulse_ratio: f64,
}

fn named(mut v: VehicleSpec, id: &str) -> VehicleSpec {
    v.id = id.into();
    v
}

/// A compact car lighter than every preset (1150 kg), for the mass-ratio cases.
fn compact(id: &str) -> VehicleSpec {
    let mut v = named(VehicleSpec::passenger_car(), id);
    (v.mass_kg, v.length_m, v.width_m, v.wheelbase_m) = (1150.0, 4.3, 1.75, 2.55);
    v.front_overhang_m = 0.85;
    v.cg_to_front_axle_m = 0.4 * v.wheelbase_m;
    (v.front_track_m, v.rear_track_m) = (1.5, 1.5);
    v.yaw_inertia_kgm2 = VehicleSpec::yaw_inertia_rule_kgm2(v.mass_kg, v.length_m, v.wheelbase_m);
    v
}

fn front_x(v: &VehicleSpec) -> f64 {
    v.cg_to_front_axle_m + v.front_overhang_m
}

/// A point on the front bumper at lateral offset `y` (left positive).
fn front(v: &VehicleSpec, y: f64) -> [f64; 2] {
    [front_x(v) - INSET_M, y]
}

/// A point on the rear bumper at lateral offset `y`.
fn rear(v: &VehicleSpec, y: f64) -> [f64; 2] {
    [front_x(v) - v.length_m + INSET_M, y]
}

/// A point on the left (`left` true) or right side at longitudinal position `x` from the CG.
fn side(v: &VehicleSpec, x: f64, left: bool) -> [f64; 2] {
    let y = 0.5 * v.width_m - INSET_M;
    [x, if left { y } else { -y }]
}

fn vehicle_side(
    vehicle: VehicleSpec,
    heading_deg: f64,
    speed_mph: f64,
    poi: fn(&VehicleSpec) -> [f64; 2],
    brakes: Brakes,
    steering_wheel_deg: &[[f64; 2]],
) -> Side {
    let poi_body_m = poi(&vehicle);
    Side { vehicle, heading_deg, speed_mph, poi_body_m, brakes, steering_wheel_deg: steering_wheel_deg.to_vec() }
}

/// The ten truth cases.
fn truths() -> Vec<Truth> {
    let car = VehicleSpec::passenger_car;
    let suv = VehicleSpec::full_size_suv;
    let van = VehicleSpec::full_size_van;
    vec![
        Truth {
            name: "T-bone 90°",
            sides: [
                vehicle_side(named(car(), "car"), 0.0, 42.0, |v| front(v, 0.0), HALF_FRONTS, &[]),
                vehicle_side(named(suv(), "suv"), 90.0, 22.0, |v| side(v, 0.3, true), LOCKED_REARS, &[]),
            ],
            normal_deg: 0.0,
            restitution: 0.1,
            impulse_ratio: 0.6,
        },
        Truth {
            name: "oblique 45° front-to-side",
            sides: [
                vehicle_side(named(van(), "van"), 45.0, 38.0, |v| front(v, 0.4), [0.3; 4], &[]),
                vehicle_side(named(car(), "car"), 0.0, 28.0, |v| side(v, 0.8, false), HALF_FRONTS, &[]),
            ],
            normal_deg: 90.0,
            restitution: 0.15,
            impulse_ratio: 0.7,
        },
        Truth {
            name: "oblique 60° into rear quarter",
            sides: [
                vehicle_side(named(suv(), "suv"), -60.0, 33.0, |v| front(v, -0.3), [0.7; 4], &[]),
                vehicle_side(named(van(), "van"), 0.0, 18.0, |v| side(v, -1.6, true), JAMMED_LEFT_REAR, &[]),
            ],
            normal_deg: -90.0,
            restitution: 0.05,
            impulse_ratio: 0.5,
        },
        Truth {
            name: "offset frontal",
            sides: [
                vehicle_side(named(suv(), "suv"), 0.0, 44.0, |v| front(v, 0.65), [0.8; 4], &[]),
                vehicle_side(named(car(), "car"), 180.0, 20.0, |v| front(v, 0.55), [0.5; 4], &[]),
            ],
            normal_deg: 0.0,
            restitution: 0.1,
            impulse_ratio: 0.8,
        },
        Truth {
            name: "rear-end offset",
            sides: [
                vehicle_side(named(car(), "car"), 0.0, 58.0, |v| front(v, -0.5), [0.6, 0.6, 0.4, 0.4], &[]),
                vehicle_side(compact("compact"), 0.0, 26.0, |v| rear(v, 0.45), LOCKED_REARS, &[]),
            ],
            normal_deg: 0.0,
            restitution: 0.2,
            impulse_ratio: 0.4,
        },
        Truth {
            name: "side-swipe, same direction",
            sides: [
                vehicle_side(
                    named(van(), "van"),
                    -8.0,
                    60.0,
                    |v| [front_x(v) - 0.3, -(0.5 * v.width_m - INSET_M)],
                    [0.7; 4],
                    &[],
                ),
                vehicle_side(
                    named(car(), "car"),
                    0.0,
                    30.0,
                    |v| side(v, 0.6, true),
                    [0.5, 0.5, 0.3, 0.3],
                    &[[0.0, 0.0], [0.5, -45.0]],
                ),
            ],
            normal_deg: -90.0,
            restitution: 0.1,
            impulse_ratio: 0.35,
        },
        Truth {
            name: "intersection, striker skidding",
            sides: [
                vehicle_side(named(van(), "van"), 200.0, 40.0, |v| front(v, 0.3), ALL_LOCKED, &[]),
                vehicle_side(named(car(), "car"), 90.0, 20.0, |v| side(v, 1.3, false), JAMMED_RIGHT_REAR, &[]),
            ],
            normal_deg: 180.0,
            restitution: 0.08,
            impulse_ratio: 0.9,
        },
        Truth {
            name: "oblique 75°, impact-induced steering",
            sides: [
                vehicle_side(named(suv(), "suv"), 0.0, 27.0, |v| front(v, -0.5), HALF_FRONTS, &[]),
                vehicle_side(
                    named(van(), "van"),
                    105.0,
                    24.0,
                    |v| side(v, -1.2, true),
                    JAMMED_LEFT_REAR,
                    &[[0.0, 0.0], [0.3, -240.0]],
                ),
            ],
            normal_deg: 15.0,
            restitution: 0.12,
            impulse_ratio: 0.6,
        },
        Truth {
            name: "light car, oblique frontal 120°",
            sides: [
                vehicle_side(compact("compact"), 0.0, 40.0, |v| front(v, -0.45), [0.6; 4], &[]),
                vehicle_side(named(suv(), "suv"), 120.0, 30.0, |v| front(v, 0.5), HALF_FRONTS, &[]),
            ],
            normal_deg: -25.0,
            restitution: 0.1,
            impulse_ratio: 0.75,
        },
        Truth {
            name: "rear quarter, striker swerving",
            sides: [
                vehicle_side(named(suv(), "suv"), 0.0, 66.0, |v| front(v, 0.2), [0.8; 4], &[[0.0, 0.0], [0.5, -90.0]]),
                vehicle_side(
                    named(car(), "car"),
                    90.0,
                    25.0,
                    |v| side(v, front_x(v) - v.length_m + 0.6, true),
                    [0.5, 0.5, 0.01, 0.01],
                    &[],
                ),
            ],
            normal_deg: 0.0,
            restitution: 0.15,
            impulse_ratio: 0.7,
        },
    ]
}

/// CG position that puts body point `p_body` of a vehicle at heading `heading_deg` on the origin.
fn cg_position(p_body: [f64; 2], heading_deg: f64) -> [f64; 2] {
    let (s, c) = heading_deg.to_radians().sin_cos();
    [-(c * p_body[0] - s * p_body[1]), -(s * p_body[0] + c * p_body[1])]
}

fn brakes_json(b: Brakes) -> serde_json::Value {
    json!({ "front_left": b[0], "front_right": b[1], "rear_left": b[2], "rear_right": b[3] })
}

/// The truth case as a `crashfit.case/1` spec, without evidence or fit.
fn truth_spec(t: &Truth) -> CaseSpec {
    let motion: Vec<_> = t
        .sides
        .iter()
        .map(|s| {
            json!({
                "vehicle": s.vehicle.id,
                "at_impact": {
                    "position_m": cg_position(s.poi_body_m, s.heading_deg),
                    "heading_deg": s.heading_deg,
                    "speed_mps": s.speed_mph * MPS_PER_MPH,
                    "yaw_rate_dps": 0.0
                },
                "after_impact": { "brake_factors": brakes_json(s.brakes), "steering_wheel_deg": s.steering_wheel_deg }
            })
        })
        .collect();
    serde_json::from_value(json!({
        "format": "crashfit.case/1",
        "name": t.name,
        "road": { "friction": 0.75 },
        "vehicles": [t.sides[0].vehicle, t.sides[1].vehicle],
        "collision": {
            "model": "kudlich_slibar",
            "point_m": [0.0, 0.0],
            "normal_deg": t.normal_deg,
            "restitution": t.restitution,
            "impulse_ratio": t.impulse_ratio
        },
        "motion": motion
    }))
    .unwrap_or_else(|e| panic!("{}: {e}", t.name))
}

fn round_to(x: f64, step: f64) -> f64 {
    (x / step).round() * step
}

/// Evidence as a reconstructionist would survey it from the truth: both rest poses and each
/// vehicle's poses at 25/50/75 % of its time to rest, times dropped (as scripts/make_fit_fixtures.py).
fn evidence_json(result: &CaseResult) -> serde_json::Value {
    let pose = |vehicle: &str, p: [f64; 2], heading_deg: f64| {
        json!({
            "vehicle": vehicle,
            "position_m": [round_to(p[0], 1e-3), round_to(p[1], 1e-3)],
            "heading_deg": round_to(heading_deg, 1e-2)
        })
    };
    let rest: Vec<_> =
        result.vehicles.iter().map(|v| pose(&v.vehicle, v.rest.position_m, v.rest.heading_deg)).collect();
    let intermediate: Vec<_> = result
        .vehicles
        .iter()
        .flat_map(|v| {
            INTERMEDIATE_SHARES.iter().map(move |share| {
                let t = share * v.rest.time_s;
                let s = v.trajectory.iter().min_by(|a, b| (a.t_s - t).abs().total_cmp(&(b.t_s - t).abs())).unwrap();
                pose(&v.vehicle, s.position_m, s.heading_deg)
            })
        })
        .collect();
    json!({ "rest": rest, "intermediate": intermediate })
}

/// A starting speed far from the truth: near the end of the range away from it.
fn far_start_mph(truth_mph: f64, (lo, hi): (f64, f64)) -> f64 {
    if truth_mph < 0.5 * (lo + hi) {
        hi - 0.1 * (hi - lo)
    } else {
        lo + 0.1 * (hi - lo)
    }
}

fn max_evaluations() -> u64 {
    std::env::var("CRASHFIT_RECOVERY_MAX_EVALUATIONS").ok().and_then(|v| v.parse().ok()).unwrap_or(MAX_EVALUATIONS)
}

/// The fit case: the truth with far-off speeds, the truth's evidence and a fit block varying both
/// speeds, restitution, impulse ratio, impulse-point offset and normal (truth ± 15°).
fn fit_spec(t: &Truth, truth: &CaseResult) -> CaseSpec {
    let mut spec = truth_spec(t);
    for (i, (m, s)) in spec.motion.iter_mut().zip(&t.sides).enumerate() {
        m.at_impact.speed_mps = far_start_mph(s.speed_mph, SPEED_RANGE_MPH[i]) * MPS_PER_MPH;
    }
    let speed = |i: usize| {
        let (lo, hi) = SPEED_RANGE_MPH[i];
        json!({ "param": "speed_mps", "vehicle": t.sides[i].vehicle.id, "min": lo * MPS_PER_MPH, "max": hi * MPS_PER_MPH })
    };
    spec.evidence = Some(serde_json::from_value(evidence_json(truth)).unwrap());
    spec.fit = Some(
        serde_json::from_value(json!({
            "vary": [
                speed(0),
                speed(1),
                { "param": "restitution", "min": 0.0, "max": 0.5 },
                { "param": "impulse_ratio", "min": 0.1, "max": 1.2 },
                { "param": "collision_point_offset_m", "min": -0.5, "max": 0.5 },
                { "param": "normal_deg", "min": t.normal_deg - 15.0, "max": t.normal_deg + 15.0 }
            ],
            "seed": SEED,
            "max_evaluations": max_evaluations(),
            "time_limit_s": TIME_LIMIT_S
        }))
        .unwrap(),
    );
    spec
}

/// Everything wrong with a truth case as a basis for recovery; empty when it is well-formed.
fn truth_problems(t: &Truth, result: &CaseResult) -> Vec<String> {
    let mut problems = Vec::new();
    let collision = result.collision.as_ref().expect("a two-vehicle case has a collision");
    let vn = collision.approach_velocity_mps[0];
    if collision.regime == Regime::Separating || vn < 1.0 {
        problems.push(format!("not approaching at the POI: regime {:?}, V_n {vn:.2} m/s", collision.regime));
    }
    problems.extend(result.warnings.iter().map(|w| format!("case warning: {w}")));
    problems.extend(collision.warnings.iter().map(|w| format!("collision warning: {w}")));
    for (i, (s, v)) in t.sides.iter().zip(&result.vehicles).enumerate() {
        let id = &s.vehicle.id;
        let outside = s.vehicle.distance_outside_outline_m(Vec2::new(s.poi_body_m[0], s.poi_body_m[1]));
        if outside > 0.0 {
            problems.push(format!("{id}: POI {outside:.2} m outside its outline"));
        }
        if !v.rest_reached {
            problems.push(format!("{id}: not at rest by the time limit"));
        }
        // Plausible run-outs: long enough to carry information, not absurd.
        if !(3.0..=100.0).contains(&v.travel_m) {
            problems.push(format!("{id}: travel {:.1} m outside 3–100 m", v.travel_m));
        }
        // Three turns: with secondary impacts (the default) the swerving striker's second hit
        // spins the struck car of "rear quarter, striker swerving" 844°, a plausible spin after
        // a rear-quarter hit at 66 mph; beyond three is a sign of a broken truth.
        if v.rotation_deg.abs() > 1080.0 {
            problems.push(format!("{id}: rotation {:.0}° beyond three turns", v.rotation_deg));
        }
        let (lo, hi) = SPEED_RANGE_MPH[i];
        if s.speed_mph - lo < 5.0 || hi - s.speed_mph < 5.0 || (s.speed_mph - 0.5 * (lo + hi)).abs() < 5.0 {
            problems.push(format!("{id}: truth {} mph near an end or the centre of {lo}–{hi} mph", s.speed_mph));
        }
    }
    if !(0.0..=0.5).contains(&t.restitution) || !(0.1..=1.2).contains(&t.impulse_ratio) {
        problems.push("restitution or impulse ratio outside the fit's bounds".into());
    }
    problems
}

/// Run time is about 50 ms for all ten, so geometry mistakes show before the slow recovery runs.
#[test]
fn recovery_truth_cases_are_well_formed() {
    let mut report = String::new();
    for t in truths() {
        let result = run(truth_spec(&t));
        let problems = truth_problems(&t, &result);
        let c = result.collision.as_ref().unwrap();
        let moves: Vec<String> = result
            .vehicles
            .iter()
            .map(|v| format!("{} {:.1} m {:.0}° {:.1} s", v.vehicle, v.travel_m, v.rotation_deg, v.rest.time_s))
            .collect();
        let secondary = result.impacts.iter().filter(|i| i.kind == crashfit::case::ImpactKind::Vehicle).count();
        println!(
            "{:<38} {:?} V_n {:.1} m/s; {}; {secondary} secondary impact(s)",
            t.name,
            c.regime,
            c.approach_velocity_mps[0],
            moves.join("; ")
        );
        for p in problems {
            report.push_str(&format!("{}: {p}\n", t.name));
        }
    }
    assert!(report.is_empty(), "malformed truth cases:\n{report}");
}

fn speed_of(report: &FitReport, vehicle: &str) -> f64 {
    report.params.iter().find(|p| p.param == "speed_mps" && p.vehicle.as_deref() == Some(vehicle)).unwrap().value
}

/// The issue-4 acceptance: fitted from far-off starts and wide ranges, at least 9 of the 10
/// cases recover both impact speeds within 1 mph. Fits run one after another: each is parallel.
#[test]
fn recovery_suite_finds_impact_speeds_within_one_mph() {
    let mut table = format!(
        "{:<38} {:>13} {:>13} {:>11} {:>8} {:>6} {:>7} {}\n",
        "case", "truth mph", "fitted mph", "|Δ| mph", "error %", "evals", "wall s", "stopped"
    );
    let (mut recovered, mut timed_out) = (0, 0);
    for t in truths() {
        let truth = run(truth_spec(&t));
        let case = Case::try_from(fit_spec(&t, &truth)).unwrap_or_else(|p| panic!("{}: {p}", t.name));
        let report = FitProblem::new(case).unwrap_or_else(|p| panic!("{}: {p}", t.name)).run(&mut ()).unwrap();
        let truth_mph = t.sides.each_ref().map(|s| s.speed_mph);
        let fitted_mph = t.sides.each_ref().map(|s| speed_of(&report, &s.vehicle.id) / MPS_PER_MPH);
        let miss = [0, 1].map(|i| (fitted_mph[i] - truth_mph[i]).abs());
        let ok = miss.iter().all(|m| *m <= RECOVERY_TOLERANCE_MPH);
        recovered += usize::from(ok);
        timed_out += usize::from(report.stopped == Stopped::TimeLimit);
        let row = format!(
            "{:<38} {:>6.1}/{:<6.1} {:>6.2}/{:<6.2} {:>5.2}/{:<5.2} {:>8.3} {:>6} {:>7.1} {:?}{}\n",
            t.name,
            truth_mph[0],
            truth_mph[1],
            fitted_mph[0],
            fitted_mph[1],
            miss[0],
            miss[1],
            report.error_percent,
            report.evaluations,
            report.elapsed_s,
            report.stopped,
            if ok { "" } else { "  MISSED" }
        );
        print!("{row}");
        table.push_str(&row);
    }
    table.push_str(&format!("recovered {recovered} of 10 within {RECOVERY_TOLERANCE_MPH} mph\n"));
    println!("\n{table}");
    assert_eq!(timed_out, 0, "{timed_out} fits hit the time limit, so the result depends on the machine:\n{table}");
    assert!(recovered >= REQUIRED_RECOVERIES, "only {recovered} of 10 cases recovered both speeds:\n{table}");
}

/// A wall across vehicle 1's run-out: the first truth case with a 6 m barrier (restitution 0.3) at
/// 60 % of the way from vehicle 1's impact position to where it would have come to rest. The
/// evidence is the two rest poses only; the fit varies both speeds over the suite's ranges and the
/// wall's restitution over [0, 0.6], from far-off starts, and must find both impact speeds within
/// 1 mph.
#[test]
fn recovery_with_a_wall_finds_impact_speeds_within_one_mph() {
    let t = truths().into_iter().next().unwrap();
    let free = run(truth_spec(&t));
    // The barrier stands across vehicle 1's path at the first of these shares of its time to rest
    // where it clears both vehicles at impact and vehicle 1 reaches it.
    let (truth_case, truth) = [0.5, 0.6, 0.7, 0.8]
        .into_iter()
        .find_map(|share| {
            let v = &free.vehicles[0];
            let t_at = share * v.rest.time_s;
            let k = v.trajectory.iter().position(|s| s.t_s >= t_at).unwrap().min(v.trajectory.len() - 2);
            let (p0, p1) = (Vec2::from(v.trajectory[k].position_m), Vec2::from(v.trajectory[k + 1].position_m));
            let dir = (p1 - p0).normalize();
            let at = p0 + 2.5 * dir;
            let along = crashfit::geom::perp(dir) * 3.0;
            let wall = json!([{ "id": "barrier", "from_m": [at.x - along.x, at.y - along.y],
                                "to_m": [at.x + along.x, at.y + along.y], "restitution": 0.3, "impulse_ratio": 0.4 }]);
            let mut spec = truth_spec(&t);
            spec.obstacles = serde_json::from_value(wall).unwrap();
            let case = Case::try_from(spec.clone()).ok()?;
            let result = crashfit::case::simulate_case(&case).ok()?;
            result.impacts.iter().any(|i| i.obstacle.as_deref() == Some("barrier")).then_some((spec, result))
        })
        .expect("a barrier position that vehicle 1 reaches");
    let mut spec = truth_case;
    for (i, (m, s)) in spec.motion.iter_mut().zip(&t.sides).enumerate() {
        m.at_impact.speed_mps = far_start_mph(s.speed_mph, SPEED_RANGE_MPH[i]) * MPS_PER_MPH;
    }
    spec.obstacles[0].restitution = 0.05;
    let mut evidence = evidence_json(&truth);
    evidence.as_object_mut().unwrap().remove("intermediate");
    spec.evidence = Some(serde_json::from_value(evidence).unwrap());
    let speed = |i: usize| {
        let (lo, hi) = SPEED_RANGE_MPH[i];
        json!({ "param": "speed_mps", "vehicle": t.sides[i].vehicle.id, "min": lo * MPS_PER_MPH, "max": hi * MPS_PER_MPH })
    };
    spec.fit = Some(
        serde_json::from_value(json!({
            "vary": [speed(0), speed(1),
                     { "param": "obstacle_restitution", "obstacle": "barrier", "min": 0.0, "max": 0.6 }],
            "seed": SEED,
            "max_evaluations": max_evaluations(),
            "time_limit_s": TIME_LIMIT_S
        }))
        .unwrap(),
    );
    let case = Case::try_from(spec).unwrap_or_else(|p| panic!("{p}"));
    let report = FitProblem::new(case).unwrap_or_else(|p| panic!("{p}")).run(&mut ()).unwrap();
    for s in &t.sides {
        let fitted = speed_of(&report, &s.vehicle.id) / MPS_PER_MPH;
        println!("{}: truth {} mph, fitted {fitted:.2} mph", s.vehicle.id, s.speed_mph);
        assert!(
            (fitted - s.speed_mph).abs() <= RECOVERY_TOLERANCE_MPH,
            "{}: {fitted} vs {}",
            s.vehicle.id,
            s.speed_mph
        );
    }
    let e = report.params.iter().find(|p| p.param == "obstacle_restitution").unwrap().value;
    println!("restitution: truth 0.3, fitted {e:.3}; {} evaluations, stopped {:?}", report.evaluations, report.stopped);
    assert_ne!(report.stopped, Stopped::TimeLimit);
}

/// Rear-end truths whose struck car brakes harder than the striker, so that the striker runs
/// into it again: extra candidates for the secondary-impact recovery below.
fn rear_end_truths() -> Vec<Truth> {
    let car = VehicleSpec::passenger_car;
    [(42.0, 18.0, 0.15), (55.0, 22.0, 0.2), (35.0, 12.0, 0.1)]
        .into_iter()
        .map(|(v1, v2, e)| Truth {
            name: "rear-end, struck car locked",
            sides: [
                vehicle_side(named(car(), "striker"), 0.0, v1, |v| front(v, 0.2), [0.01; 4], &[]),
                vehicle_side(named(car(), "struck"), 0.0, v2, |v| rear(v, 0.0), ALL_LOCKED, &[]),
            ],
            normal_deg: 0.0,
            restitution: e,
            impulse_ratio: 0.5,
        })
        .collect()
}

/// Secondary impacts (physics.md §14): the first three of the suite's truth cases whose joint
/// run-out has a secondary vehicle–vehicle impact, and the first rear-end above (a rolling striker
/// that meets a locked car again and pushes it to rest, a lasting contact), are fitted with
/// secondary impacts on from far-off speeds with the secondary restitution free as well, on a
/// small budget (800 evaluations), and must recover both impact speeds within 1 mph.
#[test]
fn recovery_with_secondary_impacts_finds_impact_speeds_within_one_mph() {
    let mut chosen = Vec::new();
    let mut rear_end = None;
    let suite = truths().into_iter().map(|t| (t, false));
    for (t, pushed) in suite.chain(rear_end_truths().into_iter().map(|t| (t, true))) {
        let mut spec = truth_spec(&t);
        spec.simulation.secondary_impacts = true;
        let truth = run(spec);
        let secondary = truth.impacts.iter().filter(|i| i.kind == crashfit::case::ImpactKind::Vehicle).count();
        println!("{:<38} {secondary} secondary impacts", t.name);
        if secondary > 0 && !pushed && chosen.len() < 3 {
            chosen.push((t, truth));
        } else if secondary > 0 && pushed && rear_end.is_none() {
            rear_end = Some((t, truth));
        }
    }
    chosen.extend(rear_end);
    assert_eq!(chosen.len(), 4, "fewer than three suite truths and one rear-end with a secondary impact");
    for (t, truth) in &chosen {
        let mut spec = fit_spec(t, truth);
        spec.simulation.secondary_impacts = true;
        let fit = spec.fit.as_mut().unwrap();
        fit.vary.truncate(2);
        fit.vary
            .push(serde_json::from_value(json!({ "param": "secondary_restitution", "min": 0.0, "max": 0.4 })).unwrap());
        fit.max_evaluations = 800.min(max_evaluations());
        let case = Case::try_from(spec).unwrap_or_else(|p| panic!("{}: {p}", t.name));
        let report = FitProblem::new(case).unwrap_or_else(|p| panic!("{}: {p}", t.name)).run(&mut ()).unwrap();
        for s in &t.sides {
            let fitted = speed_of(&report, &s.vehicle.id) / MPS_PER_MPH;
            println!(
                "{}: {}: truth {} mph, fitted {fitted:.2} mph ({} evaluations)",
                t.name, s.vehicle.id, s.speed_mph, report.evaluations
            );
            assert!(
                (fitted - s.speed_mph).abs() <= RECOVERY_TOLERANCE_MPH,
                "{}: {}: {fitted} vs {}",
                t.name,
                s.vehicle.id,
                s.speed_mph
            );
        }
        assert_ne!(report.stopped, Stopped::TimeLimit);
    }
}
