//! The paper's analysis equations (1)–(5) through the request types, the JSON document and the CLI.

use std::process::Command;

use crashfit::analysis::equations::{crash_tire_friction, load_weighted_friction};
use crashfit::analysis::{
    analyze_json, drag_factor, segment_speeds, DragFactorRequest, FrictionMethod, SegmentInput, SegmentSpeedsRequest,
    SpeedSource, TireInput,
};
use crashfit::units::{mph_to_mps, N_PER_LBF};

fn tire(ft: f64, lb: f64) -> TireInput {
    TireInput { distance_ft: Some(ft), load_lb: Some(lb), ..Default::default() }
}

/// The paper's spin check: 3000 lb, 1500 lb·ft·s², 20 mph plus 500 °/s, four wheels locked at µ 0.75;
/// CG 31.0 ft, tyres LF 46.1, RF 45.1, LR 40.5, RR 40.5 ft at 743.7 / 756.3 lb.
fn paper_segment() -> DragFactorRequest {
    DragFactorRequest {
        weight_lb: Some(3000.0),
        yaw_inertia_lbfts2: Some(1500.0),
        cg_distance_ft: Some(31.0),
        friction: Some(0.75),
        tires: vec![tire(46.1, 743.7), tire(45.1, 743.7), tire(40.5, 756.3), tire(40.5, 756.3)],
        start_speed_mph: Some(20.0),
        start_yaw_rate_dps: Some(500.0),
        ..Default::default()
    }
}

#[test]
fn eq3_reproduces_the_papers_tyre_work() {
    let a = drag_factor(&paper_segment()).unwrap();
    // The paper: the right side of Eq. (3) is 96,879 ft·lb (0.2 %).
    let rel = (a.tire_work_ftlb - 96_879.0).abs() / 96_879.0;
    assert!(rel < 0.002, "tyre work {} ft·lb", a.tire_work_ftlb);
    // ... against an initial kinetic energy of 97,200 ft·lb (rounded in the paper; 0.2 %).
    let ke = a.kinetic_energy_change.total_ftlb;
    assert!((ke - 97_200.0).abs() / 97_200.0 < 0.002, "KE {ke} ft·lb");
    // physics.md §8 in SI: 54,398 J translational + 77,449 J rotational (58.7 % rotational), 0.1 %.
    assert!((a.kinetic_energy_change.translational_j - 54_398.0).abs() < 55.0);
    assert!((a.kinetic_energy_change.rotational_j - 77_449.0).abs() < 78.0);
    assert!((a.kinetic_energy_change.start_rotational_share - 0.587).abs() < 0.001);
    // Eq. (3) nearly balances, so the implied µ_eff is within 1 % of 0.75.
    assert!((a.implied_friction - 0.75).abs() < 0.0075, "µ_eff {}", a.implied_friction);
    assert_eq!(a.start_speed_source, SpeedSource::Given);
    // Eq. (5): the tyre-distance term exceeds µ (tyres out-travel the CG), the rotational term lowers f.
    let t = &a.drag_factor_terms;
    assert!(t.tire_distance_ratio > 1.0 && t.tire_distance_term > 0.75);
    assert!(t.rotational_term > 0.0);
    assert!(a.drag_factor < 0.75);
    // Eq. (2) from 31.0 ft ignores rotation and gives 26.4 mph (±0.05).
    assert!((a.naive_start_speed_mph - 26.4).abs() < 0.05, "{}", a.naive_start_speed_mph);
    assert!(a.warnings.is_empty(), "{:?}", a.warnings);
}

#[test]
fn eq2_gives_26_4_mph_from_31_ft() {
    let req = SegmentSpeedsRequest {
        segments: vec![SegmentInput { distance_ft: Some(31.0), friction: Some(0.75), ..Default::default() }],
        ..Default::default()
    };
    let a = segment_speeds(&req).unwrap();
    assert!((a.start_speed_mph - 26.4).abs() < 0.05, "{}", a.start_speed_mph);
    assert_eq!(a.segments[0].end_speed_mps, 0.0);
    assert!(a.energy_balance_start_speed_mps.is_none() && a.energy_balance_note.is_some());
}

#[test]
fn eq3_solves_the_start_speed_and_eq5_then_equals_eq4() {
    let mut req = paper_segment();
    req.start_speed_mph = None;
    let a = drag_factor(&req).unwrap();
    assert_eq!(a.start_speed_source, SpeedSource::EnergyBalance);
    // The paper's tyre work is 0.3 % below its KE, so the solved speed sits just under 20 mph.
    assert!((a.start_speed_mph - 20.0).abs() < 0.3, "{}", a.start_speed_mph);
    assert!((a.drag_factor - a.drag_factor_terms.drag_factor).abs() < 1e-12);
    assert!(a.energy_balance_residual_j.abs() < 1e-9);
    assert!((a.implied_friction - 0.75).abs() < 1e-12);
}

#[test]
fn segment_chain_runs_backwards_and_eq3_chain_uses_rotation() {
    // Two segments of the spin check: each half of every distance, yaw 500 → 200 → 0 °/s.
    let half = |ws: f64, we: f64| SegmentInput {
        distance_ft: Some(15.5),
        friction: Some(0.75),
        tires: vec![tire(23.05, 743.7), tire(22.55, 743.7), tire(20.25, 756.3), tire(20.25, 756.3)],
        start_yaw_rate_dps: Some(ws),
        end_yaw_rate_dps: Some(we),
        ..Default::default()
    };
    let req = SegmentSpeedsRequest {
        weight_lb: Some(3000.0),
        yaw_inertia_lbfts2: Some(1500.0),
        segments: vec![half(500.0, 200.0), half(200.0, 0.0)],
        ..Default::default()
    };
    let a = segment_speeds(&req).unwrap();
    // Eq. (2) over both halves equals Eq. (2) over the whole 31 ft.
    assert!((a.start_speed_mph - 26.4).abs() < 0.05);
    assert!((a.segments[0].end_speed_mps - a.segments[1].start_speed_mps).abs() < 1e-12);
    // Eq. (3) chain: the rotational energy is accounted for, so the start speed is close to 20 mph.
    let v = a.energy_balance_start_speed_mph.expect("every segment has Eq. (3) inputs");
    assert!((v - 20.0).abs() < 0.3, "{v}");
}

#[test]
fn eq1_per_tyre_and_for_the_vehicle() {
    // Locked wheels give µ0 whatever the slip angle; a free-rolling wheel gives µ0·|sin α|.
    assert!((crash_tire_friction(0.8, 0.7, 0.8) - 0.8).abs() < 1e-12);
    let mut req = paper_segment();
    req.friction = None;
    req.road_friction = Some(0.8);
    for (k, t) in req.tires.iter_mut().enumerate() {
        t.slip_angle_deg = Some(30.0);
        t.braking_level = Some(if k < 2 { 0.8 } else { 0.0 });
    }
    let a = drag_factor(&req).unwrap();
    assert_eq!(a.friction.method, FrictionMethod::CrashPerTire);
    let rear = 0.8 * 30f64.to_radians().sin();
    assert!((a.friction.tires[0] - 0.8).abs() < 1e-12 && (a.friction.tires[3] - rear).abs() < 1e-12);
    let w = |lb: f64| lb * N_PER_LBF;
    let expected = load_weighted_friction(&[(w(743.7), 0.8), (w(743.7), 0.8), (w(756.3), rear), (w(756.3), rear)]);
    assert!((a.friction.vehicle - expected).abs() < 1e-12);
    // The vehicle as a whole.
    let mut whole = paper_segment();
    whole.friction = None;
    whole.road_friction = Some(0.75);
    whole.slip_angle_deg = Some(90.0);
    whole.braking_level = Some(0.0);
    let a = drag_factor(&whole).unwrap();
    assert_eq!(a.friction.method, FrictionMethod::CrashVehicle);
    assert!((a.friction.vehicle - 0.75).abs() < 1e-12);
}

#[test]
fn si_and_us_keys_agree_and_are_never_both_accepted() {
    let us = drag_factor(&paper_segment()).unwrap();
    let mut si = paper_segment();
    si.start_speed_mph = None;
    si.start_speed_mps = Some(mph_to_mps(20.0));
    let si = drag_factor(&si).unwrap();
    assert!((si.drag_factor - us.drag_factor).abs() < 1e-12);

    type Edit = Box<dyn Fn(&mut DragFactorRequest)>;
    let cases: Vec<(Edit, &str)> = vec![
        (Box::new(|r| r.mass_kg = Some(1361.0)), "/weight_lb"),
        (Box::new(|r| r.weight_lb = None), "/mass_kg"),
        (Box::new(|r| r.tires[1].load_n = Some(3300.0)), "/tires/1/load_lb"),
        (Box::new(|r| r.tires[2].distance_ft = None), "/tires/2/distance_m"),
        (Box::new(|r| r.tires[0].load_lb = Some(-1.0)), "/tires/0/load_lb"),
        (Box::new(|r| r.friction = None), "/friction"),
        (Box::new(|r| r.road_friction = Some(0.7)), "/road_friction"),
        (Box::new(|r| r.start_yaw_rate_dps = None), "/start_yaw_rate_dps"),
        (Box::new(|r| r.tires.clear()), "/tires"),
        (Box::new(|r| r.tires[0].slip_angle_deg = Some(10.0)), "/tires/0"),
        (Box::new(|r| r.cg_distance_ft = Some(0.0)), "/cg_distance_ft"),
    ];
    for (edit, pointer) in cases {
        let mut r = paper_segment();
        edit(&mut r);
        let problems = drag_factor(&r).expect_err(pointer);
        assert!(problems.0.iter().any(|p| p.pointer == pointer), "{pointer} not in {problems}");
    }
}

#[test]
fn analysis_documents_name_json_pointers() {
    let doc = serde_json::json!({
        "format": "crashfit.analysis/1",
        "segment_speeds": { "segments": [ { "distance_ft": 31.0, "friction": 0.75 } ] }
    });
    let a = analyze_json(&doc.to_string()).unwrap();
    assert_eq!(a.format, "crashfit.analysis_result/1");
    assert!((a.segment_speeds.unwrap().start_speed_mph - 26.4).abs() < 0.05);
    let bad = [
        (
            serde_json::json!({"format": "crashfit.analysis/1", "segment_speeds": {"segments": [{"distance_ft": 31.0, "distance_yd": 1.0}]}}),
            "/segment_speeds/segments/0/distance_yd",
        ),
        (
            serde_json::json!({"format": "crashfit.analysis/1", "segment_speeds": {"segments": [{"distance_ft": 31.0}]}}),
            "/segment_speeds/segments/0/friction",
        ),
        (
            serde_json::json!({"format": "crashfit.analysis/1", "segment_speeds": {"segments": [{"distance_ft": 31.0, "distance_m": 9.0, "friction": 0.7}]}}),
            "/segment_speeds/segments/0/distance_ft",
        ),
        (serde_json::json!({"format": "crashfit.analysis/1"}), "/drag_factor"),
        (serde_json::json!({"format": "crashfit.analysis/2", "segment_speeds": {"segments": []}}), "/format"),
        (
            serde_json::json!({"format": "crashfit.analysis/1", "drag_factor": {"weight_lb": "heavy"}}),
            "/drag_factor/weight_lb",
        ),
    ];
    for (doc, pointer) in bad {
        let problems = analyze_json(&doc.to_string()).expect_err(pointer);
        assert!(problems.0.iter().any(|p| p.pointer == pointer), "{pointer} not in {problems}");
    }
}

#[test]
fn cli_analyze_prints_the_answer_and_exits_1_naming_the_field() {
    let scratch = crate::service::TempDir::new("analyze");
    let dir = &scratch.0;
    let good = dir.join("good.json");
    let doc = serde_json::json!({ "format": "crashfit.analysis/1", "drag_factor": serde_json::to_value(paper_segment()).unwrap() });
    std::fs::write(&good, doc.to_string()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_crashfit")).args(["analyze", good.to_str().unwrap()]).output().unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let work = v["drag_factor"]["tire_work_ftlb"].as_f64().unwrap();
    assert!((work - 96_879.0).abs() / 96_879.0 < 0.002);

    let bad = dir.join("bad.json");
    let mut doc = doc;
    doc["drag_factor"]["tires"][0]["load_n"] = 3300.0.into();
    std::fs::write(&bad, doc.to_string()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_crashfit")).args(["analyze", bad.to_str().unwrap()]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("/drag_factor/tires/0/load_lb"), "{err}");
}

#[test]
fn inputs_whose_quotients_overflow_are_refused_not_answered_with_nulls() {
    // A subnormal CG distance and tyre load pass the "> 0" checks, but Eq. (4) and (5) divide by
    // them: the answer is a 422 naming the field, not a 200 with non-numbers.
    let doc = serde_json::json!({
        "start_speed_mps": 7.4e-134, "end_speed_mps": 108.13, "start_yaw_rate_dps": 2514.9,
        "friction": 1.0593, "mass_kg": 236885.2, "yaw_inertia_kgm2": 2473365.7, "cg_distance_ft": 1e-323,
        "tires": [{ "wheel": "rear_right", "load_n": 2.2250738585e-313, "distance_ft": 9672.17 }]
    });
    let req: DragFactorRequest = serde_json::from_value(doc).unwrap();
    let problems = drag_factor(&req).expect_err("overflowing inputs are refused");
    assert!(problems.0.iter().any(|p| p.pointer == "/cg_distance_ft"), "{problems}");
}
