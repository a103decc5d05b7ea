//! Evidence, normalisation and the fit error (physics.md §9.1) on hand-computed toy cases.
//!
//! Every expected number is worked out in the comment next to it; tolerances are 1e-9 (error %,
//! errors, distances) unless stated.

use std::f64::consts::PI;

use approx::assert_abs_diff_eq;
use crashfit::evidence::{
    EdrQuantity, Evidence, EvidenceScratch, EvidenceSpec, Residual, ResidualComponent, ResidualKind, RestEvidence,
    SimulatedVehicle, TireMarkEvidence,
};
use crashfit::geom::Vec2;
use crashfit::motion::{TrajectorySample, WheelPathPoint};
use crashfit::validate::Problems;
use crashfit::vehicle::Wheel;

const TOL: f64 = 1e-9;

/// A hand-built simulated vehicle; `view()` borrows it as the scorer's input.
struct Sim {
    traj: Vec<TrajectorySample>,
    paths: [Vec<WheelPathPoint>; 4],
    rest: Vec2,
    rest_heading_rad: f64,
    impact_speed_mps: f64,
    delta_v_mps: f64,
    delta_v_body_mps: Vec2,
}

impl Sim {
    /// Trajectory of `n + 1` samples every 0.01 s from `pose(t) = (x, y, ψ)`; rest = last sample.
    fn path(n: usize, pose: impl Fn(f64) -> (f64, f64, f64)) -> Sim {
        let traj: Vec<TrajectorySample> = (0..=n)
            .map(|i| {
                let t = i as f64 * 0.01;
                let (x, y, h) = pose(t);
                TrajectorySample {
                    t_s: t,
                    position_m: Vec2::new(x, y),
                    heading_rad: h,
                    velocity_mps: Vec2::zeros(),
                    yaw_rate_rps: 0.0,
                    road_wheel_rad: 0.0,
                    friction_work_j: 0.0,
                }
            })
            .collect();
        let last = traj[traj.len() - 1];
        Sim {
            traj,
            paths: Default::default(),
            rest: last.position_m,
            rest_heading_rad: last.heading_rad,
            impact_speed_mps: 0.0,
            delta_v_mps: 0.0,
            delta_v_body_mps: Vec2::zeros(),
        }
    }

    /// A vehicle at rest at `p` with heading `h` (one sample), no wheel paths.
    fn at(p: [f64; 2], h_deg: f64) -> Sim {
        Sim::path(0, |_| (p[0], p[1], h_deg.to_radians()))
    }

    /// Straight wheel paths along +X from x = 0 to 10 m every 0.05 m, at the given y per wheel.
    fn with_wheels(mut self, y: [f64; 4]) -> Sim {
        self.paths = y.map(|y| {
            (0..=200)
                .map(|i| WheelPathPoint {
                    position_m: Vec2::new(i as f64 * 0.05, y),
                    t_s: i as f64 * 0.05,
                    marking: true,
                    intensity: 1.0,
                })
                .collect()
        });
        self
    }

    fn view(&self) -> SimulatedVehicle<'_> {
        SimulatedVehicle {
            trajectory: &self.traj,
            wheel_paths: &self.paths,
            rest_position_m: self.rest,
            rest_heading_rad: self.rest_heading_rad,
            impact_speed_mps: self.impact_speed_mps,
            delta_v_mps: self.delta_v_mps,
            delta_v_body_mps: self.delta_v_body_mps,
        }
    }
}

fn ids(names: &[&str]) -> Vec<String> {
    names.iter().map(|s| s.to_string()).collect()
}

fn parse(json: &str) -> EvidenceSpec {
    serde_json::from_str(json).unwrap_or_else(|e| panic!("{e}"))
}

/// Evidence for vehicles `names`, all with impact pose (0, 0), heading 0.
fn build(json: &str, names: &[&str]) -> Evidence {
    let mut problems = Problems::default();
    let poses = vec![(Vec2::zeros(), 0.0); names.len()];
    let ev = Evidence::new(&parse(json), &ids(names), &poses, "/evidence", &mut problems);
    assert!(problems.is_empty(), "{problems}");
    ev.expect("valid evidence")
}

fn score(ev: &Evidence, sims: &[&Sim]) -> (f64, Vec<Residual>) {
    let views: Vec<SimulatedVehicle<'_>> = sims.iter().map(|s| s.view()).collect();
    let mut scratch = EvidenceScratch::default();
    let error = ev.error_percent(&views, &mut scratch);
    let residuals = ev.residuals(&views, &mut scratch);
    let total: f64 = residuals.iter().map(|r| r.contribution_percent).sum();
    assert_abs_diff_eq!(total, error, epsilon = TOL);
    (error, residuals)
}

/// Problems (pointer, detail) for a spec against vehicles "a" and "b".
fn problems_of(spec: &EvidenceSpec) -> Vec<(String, String)> {
    let mut problems = Problems::default();
    let poses = vec![(Vec2::zeros(), 0.0); 2];
    let ev = Evidence::new(spec, &ids(&["a", "b"]), &poses, "/evidence", &mut problems);
    assert!(ev.is_none(), "invalid evidence must not build");
    problems.0.into_iter().map(|p| (p.pointer, p.detail)).collect()
}

fn straight_run() -> Sim {
    // +X at 1 m/s for 9.7 s: rest at (9.7, 0).
    Sim::path(970, |t| (t, 0.0, 0.0))
}

#[test]
fn rest_miss_of_0_3_m_on_a_10_m_run_scores_3_percent() {
    // S_v = |(10, 0) − (0, 0)| = 10 m; |Δp| = 0.3 m → e = 0.03 → 100·0.03/1 = 3 %.
    let ev = build(r#"{ "rest": [ { "vehicle": "a", "position_m": [10, 0] } ] }"#, &["a"]);
    assert_eq!(ev.term_count(), 1);
    assert_abs_diff_eq!(ev.position_scale_m(0), 10.0, epsilon = TOL);
    let (error, res) = score(&ev, &[&straight_run()]);
    assert_abs_diff_eq!(error, 3.0, epsilon = TOL);
    let r = &res[0];
    assert_eq!((r.kind, r.component, r.index), (ResidualKind::Rest, ResidualComponent::Position, 0));
    assert_eq!(r.vehicle.as_deref(), Some("a"));
    assert_abs_diff_eq!(r.dx_m.unwrap(), -0.3, epsilon = TOL);
    assert_abs_diff_eq!(r.dy_m.unwrap(), 0.0, epsilon = TOL);
    assert_abs_diff_eq!(r.distance_m.unwrap(), 0.3, epsilon = TOL);
    assert_abs_diff_eq!(r.error, 0.03, epsilon = TOL);
    assert_abs_diff_eq!(r.contribution_percent, 3.0, epsilon = TOL);
}

#[test]
fn a_pose_with_heading_is_two_terms_and_weights_count_per_term() {
    // Rest (10, 0) @ 20°, weight 2; sim rest (9.7, 0) @ 5°. S = 10 m, Ψ = max(20°, 30°) = 30°.
    // e_pos = 0.03, e_ψ = 15/30 = 0.5. EDR ΔV 4 vs 5 m/s: e = 1/5 = 0.2, weight 1.
    // Σw = 2 + 2 + 1 = 5; error = 100·(2·0.03 + 2·0.5 + 0.2)/5 = 25.2 %.
    let ev = build(
        r#"{ "rest": [ { "vehicle": "a", "position_m": [10, 0], "heading_deg": 20, "weight": 2 } ],
             "edr": [ { "vehicle": "a", "quantity": "delta_v_mps", "value": 5 } ] }"#,
        &["a"],
    );
    assert_eq!(ev.term_count(), 3);
    assert_abs_diff_eq!(ev.weight_sum(), 5.0, epsilon = TOL);
    let mut sim = straight_run();
    sim.rest_heading_rad = 5f64.to_radians();
    sim.delta_v_mps = 4.0;
    let (error, res) = score(&ev, &[&sim]);
    assert_abs_diff_eq!(error, 25.2, epsilon = TOL);
    assert_eq!(res.len(), 3);
    assert_eq!(res[1].component, ResidualComponent::Heading);
    assert_abs_diff_eq!(res[1].heading_deg.unwrap(), -15.0, epsilon = TOL);
    assert_abs_diff_eq!(res[1].error, 0.5, epsilon = TOL);
    assert_abs_diff_eq!(res[1].weight, 2.0, epsilon = TOL);
    assert_abs_diff_eq!(res[1].contribution_percent, 100.0 * 2.0 * 0.5 / 5.0, epsilon = TOL);
    assert_eq!(res[2].component, ResidualComponent::DeltaVMps);
}

#[test]
fn heading_wrap_compares_modulo_a_turn_only_when_asked() {
    let unwrapped = build(r#"{ "rest": [ { "vehicle": "a", "position_m": [3, 4], "heading_deg": 470 } ] }"#, &["a"]);
    let wrapped = build(
        r#"{ "rest": [ { "vehicle": "a", "position_m": [3, 4], "heading_deg": 470, "heading_wrap": true } ] }"#,
        &["a"],
    );
    // Ψ from the impact heading 0: unwrapped 470°, wrapped wrap(470°) = 110°.
    assert_abs_diff_eq!(unwrapped.heading_scale_rad(0), 470f64.to_radians(), epsilon = TOL);
    assert_abs_diff_eq!(wrapped.heading_scale_rad(0), 110f64.to_radians(), epsilon = TOL);
    let no_turn = Sim::at([3.0, 4.0], 110.0);
    // Unwrapped: Δψ = 110 − 470 = −360°, e_ψ = 360/470; position exact → error = 100·(360/470)/2.
    let (error, res) = score(&unwrapped, &[&no_turn]);
    assert_abs_diff_eq!(error, 100.0 * (360.0 / 470.0) / 2.0, epsilon = TOL);
    assert_abs_diff_eq!(res[1].heading_deg.unwrap(), -360.0, epsilon = TOL);
    // Wrapped: Δψ = 0.
    let (error, res) = score(&wrapped, &[&no_turn]);
    assert_abs_diff_eq!(error, 0.0, epsilon = TOL);
    assert_abs_diff_eq!(res[1].heading_deg.unwrap(), 0.0, epsilon = TOL);
    // Wrapped, sim at 115°: e_ψ = 5/110 → 100·(5/110)/2.
    assert_abs_diff_eq!(score(&wrapped, &[&Sim::at([3.0, 4.0], 115.0)]).0, 100.0 * (5.0 / 110.0) / 2.0, epsilon = TOL);
    // The full turn simulated (470°) matches the unwrapped target exactly.
    assert_abs_diff_eq!(score(&unwrapped, &[&Sim::at([3.0, 4.0], 470.0)]).0, 0.0, epsilon = TOL);
    // Wrapped, sim at 470° + 360° = 830°: still 0.
    assert_abs_diff_eq!(score(&wrapped, &[&Sim::at([3.0, 4.0], 830.0)]).0, 0.0, epsilon = TOL);
}

#[test]
fn normalisation_floors_are_1_m_and_30_degrees() {
    // Target (0.5, 0) @ 10° from impact (0, 0) @ 0°: S = max(0.5, 1) = 1 m, Ψ = max(10°, 30°) = 30°.
    // Sim (0.5, 0.2) @ 13°: e_pos = 0.2/1, e_ψ = 3/30 = 0.1 → 100·(0.2 + 0.1)/2 = 15 %.
    let ev = build(r#"{ "rest": [ { "vehicle": "a", "position_m": [0.5, 0], "heading_deg": 10 } ] }"#, &["a"]);
    assert_abs_diff_eq!(ev.position_scale_m(0), 1.0, epsilon = TOL);
    assert_abs_diff_eq!(ev.heading_scale_rad(0), PI / 6.0, epsilon = TOL);
    assert_abs_diff_eq!(score(&ev, &[&Sim::at([0.5, 0.2], 13.0)]).0, 15.0, epsilon = TOL);
}

#[test]
fn scales_come_from_evidence_and_the_nominal_impact_pose() {
    // Vehicle a impacts at (1, 1) @ 90°: rest (4, 5) is 5 m away, mark point (1, −19) is 20 m away,
    // intermediate heading −60° is 150° from 90°. Vehicle b at (0, 0) @ 0°: intermediate (0, 4) → 4 m.
    let spec = parse(
        r#"{ "rest": [ { "vehicle": "a", "position_m": [4, 5], "heading_deg": 100 } ],
             "intermediate": [ { "vehicle": "a", "position_m": [2, 2], "heading_deg": -60 },
                               { "vehicle": "b", "position_m": [0, 4] } ],
             "tire_marks": [ { "vehicle": "a", "points_m": [[1, 0], [1, -19]] },
                             { "points_m": [[0, 0], [0, 1]] } ] }"#,
    );
    let mut problems = Problems::default();
    let poses = [(Vec2::new(1.0, 1.0), PI / 2.0), (Vec2::zeros(), 0.0)];
    let ev = Evidence::new(&spec, &ids(&["a", "b"]), &poses, "/evidence", &mut problems).unwrap();
    assert_abs_diff_eq!(ev.position_scale_m(0), 20.0, epsilon = TOL);
    assert_abs_diff_eq!(ev.heading_scale_rad(0), 150f64.to_radians(), epsilon = TOL);
    assert_abs_diff_eq!(ev.position_scale_m(1), 4.0, epsilon = TOL);
    assert_abs_diff_eq!(ev.heading_scale_rad(1), PI / 6.0, epsilon = TOL);
    // The unknown-vehicle mark (0, 0)→(0, 1) uses the larger S (20 m). a's wheels run along
    // x = 0.1 (y from −20 to 20), b's along x = 5: every resampled point is 0.1 m from a's path
    // → RMS 0.1 m → e = 0.1/20 = 0.005.
    let vertical = |x: f64| -> Vec<WheelPathPoint> {
        (0..=80)
            .map(|i| WheelPathPoint {
                position_m: Vec2::new(x, -20.0 + i as f64 * 0.5),
                t_s: 0.0,
                marking: false,
                intensity: 0.0,
            })
            .collect()
    };
    let mut a = Sim::at([4.0, 5.0], 100.0);
    a.paths = [vertical(0.1), vertical(0.1), vertical(0.1), vertical(0.1)];
    let mut b = Sim::at([0.0, 4.0], 0.0);
    b.paths = [vertical(5.0), vertical(5.0), vertical(5.0), vertical(5.0)];
    let (_, res) = score(&ev, &[&a, &b]);
    let unknown = res.iter().find(|r| r.kind == ResidualKind::TireMark && r.index == 1).unwrap();
    assert_eq!(unknown.vehicle, None);
    assert_eq!(unknown.matched_vehicle.as_deref(), Some("a"));
    assert_abs_diff_eq!(unknown.rms_m.unwrap(), 0.1, epsilon = TOL);
    assert_abs_diff_eq!(unknown.error, 0.1 / 20.0, epsilon = TOL);
}

/// Out along y = 0 (x = t, ψ = 0) for 10 s, back along y = 0.2 (x = 20 − t, ψ = π) until t = 20 s.
fn out_and_back() -> Sim {
    Sim::path(2000, |t| if t <= 10.0 { (t, 0.0, 0.0) } else { (20.0 - t, 0.2, PI) })
}

#[test]
fn ordered_matching_takes_the_earlier_visit_that_keeps_the_order() {
    // A = (3, 0.15) then B = (8, 0). S = max(|A|, |B|) = 8 m, no headings.
    // Alone, A's nearest sample is the return pass at t = 17 s (0.05 m off, vs 0.15 m at t = 3 s),
    // but B's only exact match is at t = 8 s, and A listed before B must come first:
    // ordered → t_A = 3 s (0.15 m), t_B = 8 s (0) → error 100·(0.15/8 + 0)/2 = 0.9375 %.
    let json = |ordered: bool| {
        format!(
            r#"{{ "ordered": {ordered}, "intermediate": [ {{ "vehicle": "a", "position_m": [3, 0.15] }},
                                                        {{ "vehicle": "a", "position_m": [8, 0] }} ] }}"#
        )
    };
    let sim = out_and_back();
    let ordered = build(&json(true), &["a"]);
    assert_abs_diff_eq!(ordered.position_scale_m(0), 8.0, epsilon = TOL);
    let (error, res) = score(&ordered, &[&sim]);
    assert_abs_diff_eq!(error, 0.9375, epsilon = TOL);
    assert_abs_diff_eq!(res[0].matched_time_s.unwrap(), 3.0, epsilon = TOL);
    assert_abs_diff_eq!(res[0].distance_m.unwrap(), 0.15, epsilon = TOL);
    assert_abs_diff_eq!(res[1].matched_time_s.unwrap(), 8.0, epsilon = TOL);
    assert_eq!(res[1].kind, ResidualKind::Intermediate);
    // Unordered: independent argmins, t_A = 17 s (0.05 m) → 100·(0.05/8)/2 = 0.3125 %.
    let (error, res) = score(&build(&json(false), &["a"]), &[&sim]);
    assert_abs_diff_eq!(error, 0.3125, epsilon = TOL);
    assert_abs_diff_eq!(res[0].matched_time_s.unwrap(), 17.0, epsilon = TOL);
    assert_abs_diff_eq!(res[1].matched_time_s.unwrap(), 8.0, epsilon = TOL);
}

#[test]
fn ordered_matching_in_the_other_listed_order_takes_the_later_visit() {
    // B = (8, 0) listed first, then A = (3, 0.15): B at 8 s, A after it at 17 s (0.05 m) —
    // here the ordered and unordered answers agree: 100·(0 + 0.05/8)/2 = 0.3125 %.
    let ev = build(
        r#"{ "intermediate": [ { "vehicle": "a", "position_m": [8, 0] },
                               { "vehicle": "a", "position_m": [3, 0.15] } ] }"#,
        &["a"],
    );
    let (error, res) = score(&ev, &[&out_and_back()]);
    assert_abs_diff_eq!(error, 0.3125, epsilon = TOL);
    assert_abs_diff_eq!(res[0].matched_time_s.unwrap(), 8.0, epsilon = TOL);
    assert_abs_diff_eq!(res[1].matched_time_s.unwrap(), 17.0, epsilon = TOL);
}

#[test]
fn ordering_is_per_vehicle() {
    // b's target listed between a's two must not constrain a: a's targets as in the ordered test
    // but reversed (B then A) with b's in between → a matches 8 s then 17 s; b at rest matches its
    // only sample. b's target (0, 0) coincides with b (S_b = 1 m floor) → 0.
    let ev = build(
        r#"{ "intermediate": [ { "vehicle": "a", "position_m": [8, 0] },
                               { "vehicle": "b", "position_m": [0, 0] },
                               { "vehicle": "a", "position_m": [3, 0.15] } ] }"#,
        &["a", "b"],
    );
    let (error, res) = score(&ev, &[&out_and_back(), &Sim::at([0.0, 0.0], 0.0)]);
    assert_abs_diff_eq!(res[0].matched_time_s.unwrap(), 8.0, epsilon = TOL);
    assert_abs_diff_eq!(res[1].matched_time_s.unwrap(), 0.0, epsilon = TOL);
    assert_abs_diff_eq!(res[2].matched_time_s.unwrap(), 17.0, epsilon = TOL);
    // 100·(0 + 0 + 0.05/8)/3.
    assert_abs_diff_eq!(error, 100.0 * (0.05 / 8.0) / 3.0, epsilon = TOL);
}

#[test]
fn intermediate_heading_picks_the_pass_facing_the_right_way() {
    // (5, 0.1) @ 180° is 0.1 m from both passes; the return pass faces 180° → t = 15 s.
    // S = |(5, 0.1)| = √25.01, Ψ = 180°; e_pos = 0.1/√25.01, e_ψ = 0 → error 100·e_pos/2.
    let ev = build(r#"{ "intermediate": [ { "vehicle": "a", "position_m": [5, 0.1], "heading_deg": 180 } ] }"#, &["a"]);
    let (error, res) = score(&ev, &[&out_and_back()]);
    assert_abs_diff_eq!(res[0].matched_time_s.unwrap(), 15.0, epsilon = TOL);
    assert_abs_diff_eq!(res[1].matched_time_s.unwrap(), 15.0, epsilon = TOL);
    assert_abs_diff_eq!(res[1].heading_deg.unwrap(), 0.0, epsilon = TOL);
    assert_abs_diff_eq!(error, 100.0 * (0.1 / 25.01f64.sqrt()) / 2.0, epsilon = TOL);
    // Facing 0° it takes the outgoing pass at t = 5 s.
    let ev = build(r#"{ "intermediate": [ { "vehicle": "a", "position_m": [5, 0.1], "heading_deg": 0 } ] }"#, &["a"]);
    assert_abs_diff_eq!(score(&ev, &[&out_and_back()]).1[0].matched_time_s.unwrap(), 5.0, epsilon = TOL);
}

#[test]
fn mark_with_0_2_m_parallel_offset_has_rms_0_2_m() {
    // Physics §11: rear_left runs along y = 0; the mark (1, 0.2)→(6, 0.2) is 0.2 m off everywhere:
    // RMS 0.2 m, share within 0.3 m = 1. S = |(6, 0.2)| = √36.04 → e = 0.2/√36.04.
    // front_left at y = 0.2 would fit exactly, but the wheel is given.
    let ev = build(
        r#"{ "tire_marks": [ { "vehicle": "a", "wheel": "rear_left", "points_m": [[1, 0.2], [6, 0.2]] } ] }"#,
        &["a"],
    );
    // 5 m every 0.25 m, both ends: 21 points.
    assert_eq!(ev.mark_points(0).len(), 21);
    let sim = Sim::at([9.0, 0.0], 0.0).with_wheels([0.2, -1.0, 0.0, -1.5]);
    let (error, res) = score(&ev, &[&sim]);
    let r = &res[0];
    assert_eq!((r.kind, r.component), (ResidualKind::TireMark, ResidualComponent::Rms));
    assert_eq!(r.wheel, Some(Wheel::RearLeft));
    assert_abs_diff_eq!(r.rms_m.unwrap(), 0.2, epsilon = TOL);
    assert_abs_diff_eq!(r.share_within_0_3_m.unwrap(), 1.0, epsilon = TOL);
    assert_abs_diff_eq!(r.error, 0.2 / 36.04f64.sqrt(), epsilon = TOL);
    assert_abs_diff_eq!(error, 100.0 * 0.2 / 36.04f64.sqrt(), epsilon = TOL);
}

#[test]
fn unknown_wheel_and_unknown_vehicle_marks_pick_the_nearest_wheel() {
    // Vehicle a: FL y = 0.8, FR −0.8, RL 0.7, RR −0.7. Vehicle b: the same shifted by +5 m in y.
    let a = Sim::at([9.0, 0.0], 0.0).with_wheels([0.8, -0.8, 0.7, -0.7]);
    let b = Sim::at([9.0, 5.0], 0.0).with_wheels([5.8, 4.2, 5.7, 4.3]);
    let ev = build(
        r#"{ "tire_marks": [ { "vehicle": "a", "points_m": [[2, 0.72], [5, 0.72]] },
                             { "vehicle": "a", "points_m": [[2, -0.85], [5, -0.85]] },
                             { "points_m": [[2, 5.69], [5, 5.69]] },
                             { "wheel": "front_right", "points_m": [[2, 4.1], [5, 4.1]] } ] }"#,
        &["a", "b"],
    );
    let (_, res) = score(&ev, &[&a, &b]);
    // y = 0.72: RL 0.02 m vs FL 0.08 m.
    assert_eq!(res[0].wheel, Some(Wheel::RearLeft));
    assert_abs_diff_eq!(res[0].rms_m.unwrap(), 0.02, epsilon = TOL);
    // y = −0.85: FR 0.05 m vs RR 0.15 m.
    assert_eq!(res[1].wheel, Some(Wheel::FrontRight));
    assert_abs_diff_eq!(res[1].rms_m.unwrap(), 0.05, epsilon = TOL);
    // No vehicle, y = 5.69: b's RL 0.01 m.
    assert_eq!(res[2].vehicle, None);
    assert_eq!(res[2].matched_vehicle.as_deref(), Some("b"));
    assert_eq!(res[2].wheel, Some(Wheel::RearLeft));
    assert_abs_diff_eq!(res[2].rms_m.unwrap(), 0.01, epsilon = TOL);
    // Wheel known, vehicle unknown: front_right of a (−0.8, 4.9 m off) or b (4.2, 0.1 m off) → b.
    assert_eq!(res[3].matched_vehicle.as_deref(), Some("b"));
    assert_eq!(res[3].wheel, Some(Wheel::FrontRight));
    assert_abs_diff_eq!(res[3].rms_m.unwrap(), 0.1, epsilon = TOL);
    // The report says the vehicle is unknown as null.
    let json = serde_json::to_value(&res[2]).unwrap();
    assert!(json["vehicle"].is_null());
    assert_eq!(json["wheel"], "rear_left");
    assert_eq!(json["kind"], "tire_mark");
    assert_eq!(json["component"], "rms");
}

#[test]
fn mark_share_counts_points_within_0_3_m() {
    // Wheel along y = 0; mark (5, 0)→(5, 1) crosses it at right angles. Points y = 0, .25, .5, .75, 1
    // → distances equal y; within 0.3 m: 2 of 5 → 0.4; RMS = √((0 + .0625 + .25 + .5625 + 1)/5) = √0.375.
    let ev = build(r#"{ "tire_marks": [ { "vehicle": "a", "points_m": [[5, 0], [5, 1]] } ] }"#, &["a"]);
    let sim = Sim::at([9.0, 0.0], 0.0).with_wheels([0.0, 0.0, 0.0, 0.0]);
    let (_, res) = score(&ev, &[&sim]);
    assert_abs_diff_eq!(res[0].share_within_0_3_m.unwrap(), 0.4, epsilon = TOL);
    assert_abs_diff_eq!(res[0].rms_m.unwrap(), 0.375f64.sqrt(), epsilon = TOL);
    // Ties go to the first wheel in [FL, FR, RL, RR] order.
    assert_eq!(res[0].wheel, Some(Wheel::FrontLeft));
}

#[test]
fn edr_errors_respect_tolerance_and_the_1_mps_floor() {
    let ev = build(
        r#"{ "edr": [ { "vehicle": "a", "quantity": "delta_v_mps", "value": 6.4, "tolerance": 0.5 },
                      { "vehicle": "a", "quantity": "impact_speed_mps", "value": 15 },
                      { "vehicle": "a", "quantity": "delta_v_lateral_mps", "value": -0.5 },
                      { "vehicle": "a", "quantity": "delta_v_longitudinal_mps", "value": -6, "weight": 0 } ] }"#,
        &["a"],
    );
    let mut sim = Sim::at([0.0, 0.0], 0.0);
    sim.impact_speed_mps = 14.7; // 0.3/15 = 0.02
    sim.delta_v_body_mps = Vec2::new(-9.0, 0.3); // lateral: 0.8/max(0.5, 1) = 0.8; longitudinal weight 0
    sim.delta_v_mps = 6.7; // |0.3| within 0.5 → 0
    let (error, res) = score(&ev, &[&sim]);
    assert_abs_diff_eq!(res[0].error, 0.0, epsilon = TOL);
    assert_abs_diff_eq!(res[1].error, 0.02, epsilon = TOL);
    assert_abs_diff_eq!(res[2].error, 0.8, epsilon = TOL);
    assert_abs_diff_eq!(res[3].error, 0.5, epsilon = TOL); // 3/6, but weight 0
    assert_abs_diff_eq!(res[3].contribution_percent, 0.0, epsilon = TOL);
    assert_eq!(res[2].component, ResidualComponent::DeltaVLateralMps);
    assert_abs_diff_eq!(res[2].simulated.unwrap(), 0.3, epsilon = TOL);
    assert_abs_diff_eq!(res[2].target.unwrap(), -0.5, epsilon = TOL);
    // Σw = 3 → 100·(0 + 0.02 + 0.8)/3.
    assert_abs_diff_eq!(error, 100.0 * 0.82 / 3.0, epsilon = TOL);
    // Outside the tolerance: 7.4 vs 6.4 ± 0.5 → (1.0 − 0.5)/6.4 = 0.078125.
    sim.delta_v_mps = 7.4;
    assert_abs_diff_eq!(score(&ev, &[&sim]).1[0].error, 0.078125, epsilon = TOL);
    let json = serde_json::to_value(&res[2]).unwrap();
    assert_eq!(json["component"], "delta_v_lateral_mps");
    assert_eq!(json["kind"], "edr");
    assert!(json.get("rms_m").is_none() && json.get("dx_m").is_none());
}

#[test]
fn the_documented_block_parses_with_its_defaults() {
    let spec = parse(
        r#"{ "rest": [ { "vehicle": "e250", "position_m": [12.0, 9.5], "heading_deg": 470.0 } ],
             "intermediate": [ { "vehicle": "e250", "position_m": [4.0, 3.0], "heading_deg": 150.0 } ],
             "tire_marks": [ { "vehicle": "e250", "wheel": "rear_left", "points_m": [[0, 0], [1, 0.4]] } ],
             "edr": [ { "vehicle": "e250", "quantity": "delta_v_mps", "value": 6.4 } ] }"#,
    );
    assert!(spec.ordered);
    assert!(!spec.rest[0].heading_wrap);
    assert_eq!(spec.rest[0].weight, 1.0);
    assert_eq!(spec.intermediate[0].weight, 1.0);
    assert_eq!(spec.tire_marks[0].wheel, Some(Wheel::RearLeft));
    assert_eq!(spec.tire_marks[0].weight, 1.0);
    assert_eq!(spec.edr[0].quantity, EdrQuantity::DeltaVMps);
    assert_eq!(spec.edr[0].tolerance, 0.0);
    assert_eq!(spec.edr[0].weight, 1.0);
    // Round trip.
    let back: EvidenceSpec = serde_json::from_value(serde_json::to_value(&spec).unwrap()).unwrap();
    assert_eq!(back, spec);
    // 2 + 2 + 1 + 1 terms.
    let mut problems = Problems::default();
    let ev = Evidence::new(&spec, &ids(&["x", "e250"]), &[(Vec2::zeros(), 0.0); 2], "/evidence", &mut problems);
    assert_eq!(ev.unwrap().term_count(), 6);
    // Unknown keys are rejected by name.
    let err = serde_json::from_str::<EvidenceSpec>(
        r#"{ "rest": [ { "vehicle": "a", "position_m": [0, 0], "headng_deg": 1 } ] }"#,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("headng_deg"), "{err}");
    assert!(serde_json::from_str::<EvidenceSpec>(
        r#"{ "edr": [ { "vehicle": "a", "quantity": "speed", "value": 1 } ] }"#
    )
    .is_err());
}

#[test]
fn invalid_evidence_names_its_json_pointers() {
    let mut spec = parse(
        r#"{ "rest": [ { "vehicle": "ghost", "position_m": [0, 0] },
                       { "vehicle": "a", "position_m": [0, 0] },
                       { "vehicle": "a", "position_m": [1, 0] } ],
             "intermediate": [ { "vehicle": "a", "position_m": [0, 0], "weight": -1 } ],
             "tire_marks": [ { "vehicle": "a", "points_m": [[0, 0]] },
                             { "points_m": [[1, 1], [1, 1]] },
                             { "vehicle": "nobody", "points_m": [[0, 0], [1, 0]], "weight": 1001 } ],
             "edr": [ { "vehicle": "b", "quantity": "delta_v_mps", "value": -3, "tolerance": -0.1 } ] }"#,
    );
    spec.rest.push(RestEvidence {
        vehicle: "b".into(),
        position_m: [f64::NAN, 0.0],
        heading_deg: Some(f64::INFINITY),
        heading_wrap: false,
        weight: 1.0,
        sigma_position_m: None,
        sigma_heading_deg: None,
    });
    spec.tire_marks.push(TireMarkEvidence {
        vehicle: None,
        wheel: None,
        points_m: vec![[0.0, 0.0], [f64::NAN, 1.0]],
        weight: 1.0,
        sigma_m: None,
    });
    let problems = problems_of(&spec);
    let named = |pointer: &str, word: &str| {
        assert!(
            problems.iter().any(|(p, d)| p == pointer && d.contains(word)),
            "{pointer} ({word}) not named in {problems:#?}"
        )
    };
    named("/evidence/rest/0/vehicle", "ghost");
    named("/evidence/rest/2/vehicle", "already has a rest pose");
    named("/evidence/rest/3/position_m/0", "finite");
    named("/evidence/rest/3/heading_deg", "finite");
    named("/evidence/intermediate/0/weight", "outside");
    named("/evidence/tire_marks/0/points_m", "at least 2");
    named("/evidence/tire_marks/1/points_m", "coincide");
    named("/evidence/tire_marks/2/vehicle", "nobody");
    named("/evidence/tire_marks/2/weight", "outside");
    named("/evidence/tire_marks/3/points_m/1/0", "finite");
    named("/evidence/edr/0/value", "outside");
    named("/evidence/edr/0/tolerance", "outside");
    assert_eq!(problems.len(), 12, "{problems:#?}");
}

#[test]
fn all_weights_zero_is_a_problem_but_no_evidence_is_not() {
    let spec = parse(
        r#"{ "rest": [ { "vehicle": "a", "position_m": [0, 0], "heading_deg": 3, "weight": 0 } ],
             "edr": [ { "vehicle": "b", "quantity": "impact_speed_mps", "value": 10, "weight": 0 } ] }"#,
    );
    let problems = problems_of(&spec);
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert_eq!(problems[0].0, "/evidence");
    assert!(problems[0].1.contains("weight") && problems[0].1.contains("> 0"), "{}", problems[0].1);

    let ev = build("{}", &["a"]);
    assert!(ev.is_empty());
    assert_eq!(ev.term_count(), 0);
    let (error, res) = score(&ev, &[&Sim::at([1.0, 2.0], 0.0)]);
    assert_eq!(error, 0.0);
    assert!(res.is_empty());
}

#[test]
fn scratch_reuse_gives_identical_results_across_cases() {
    // One scratch serves evidence of different sizes in turn without changing any answer.
    let small = build(r#"{ "rest": [ { "vehicle": "a", "position_m": [10, 0] } ] }"#, &["a"]);
    let big = build(
        r#"{ "intermediate": [ { "vehicle": "a", "position_m": [3, 0.15] }, { "vehicle": "a", "position_m": [8, 0] } ],
             "tire_marks": [ { "points_m": [[1, 0.2], [6, 0.2]] } ] }"#,
        &["a"],
    );
    let run = straight_run();
    let trip = out_and_back().with_wheels([0.0; 4]);
    let mut scratch = EvidenceScratch::default();
    let fresh_big = big.error_percent(&[trip.view()], &mut EvidenceScratch::default());
    for _ in 0..3 {
        assert_abs_diff_eq!(small.error_percent(&[run.view()], &mut scratch), 3.0, epsilon = TOL);
        assert_eq!(big.error_percent(&[trip.view()], &mut scratch), fresh_big);
    }
    // Ordered: 0.15/8 and 0 for the poses. The mark has no vehicle, so its points set no S_v and it
    // uses the larger S_v = 8 m: RMS 0.2 m → 0.025. Error 100·(0.01875 + 0 + 0.025)/3.
    assert_abs_diff_eq!(fresh_big, 100.0 * (0.01875 + 0.025) / 3.0, epsilon = TOL);
}
