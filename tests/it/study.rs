//! Sensitivity studies: the paper's Figure 3 trend, determinism across thread counts, outputs that
//! match `crashfit.result/1`, cancellation, bad definitions, evidence uncertainty, plots and the CLI.

use std::ops::ControlFlow;
use std::process::Command;

use crashfit::case::{simulate_case, Case};
use crashfit::fit::Snapshot;
use crashfit::study::{
    parse_study, render_svg, run_study_json, ColumnRole, Study, StudyKind, StudyLimits, StudyResult, StudySpec,
    StudyStopped,
};

use crate::common::{fixture_spec, fixture_text, run};

fn study_text(name: &str) -> String {
    fixture_text(&format!("studies/{name}"))
}

fn study(spec: serde_json::Value) -> Result<Study, crashfit::validate::Problems> {
    parse_study(&spec.to_string()).and_then(|s| Study::new(s, &StudyLimits::default()))
}

/// A study document around a fixture case.
fn doc(case: &str, kind: serde_json::Value) -> serde_json::Value {
    let mut v = serde_json::json!({
        "format": "crashfit.study/1",
        "case": serde_json::from_str::<serde_json::Value>(&fixture_text(case)).unwrap(),
    });
    for (k, x) in kind.as_object().unwrap() {
        v[k] = x.clone();
    }
    v
}

fn column(result: &StudyResult, name: &str) -> usize {
    result.column_index(name).unwrap_or_else(|| panic!("no column {name}"))
}

#[test]
fn figure3_drag_factor_falls_with_spin_and_the_attenuation_shrinks_with_speed() {
    let result = run_study_json(&study_text("figure3.json"), &StudyLimits::default(), &mut ()).unwrap();
    assert_eq!(result.completed, 96);
    assert!(result.failures.is_empty(), "{:?}", result.failures);
    let (v, w, f) =
        (column(&result, "speed_mps:car"), column(&result, "yaw_rate_dps:car"), column(&result, "drag_factor:car"));
    let mut speeds: Vec<f64> = result.rows.iter().map(|r| r[v].unwrap()).collect();
    speeds.dedup();
    let mut spins: Vec<f64> = result.rows.iter().map(|r| r[w].unwrap()).collect();
    spins.sort_by(f64::total_cmp);
    spins.dedup();
    assert_eq!((speeds.len(), spins.len()), (16, 6));
    let drag = |speed: f64, spin: f64| {
        result.rows.iter().find(|r| r[v] == Some(speed) && r[w] == Some(spin)).and_then(|r| r[f]).unwrap()
    };
    for &speed in &speeds {
        // At zero spin the drag factor is µ within 1 %.
        assert!((drag(speed, 0.0) - 0.75).abs() < 0.0075, "{speed} m/s: {}", drag(speed, 0.0));
        // It decreases as the spin rate increases, at every speed.
        for pair in spins.windows(2) {
            assert!(drag(speed, pair[1]) < drag(speed, pair[0]), "{speed} m/s, {pair:?} °/s");
        }
    }
    // The attenuation µ − f shrinks as the translational speed grows, for every spin rate.
    for &spin in &spins[1..] {
        for pair in speeds.windows(2) {
            let (slow, fast) = (0.75 - drag(pair[0], spin), 0.75 - drag(pair[1], spin));
            assert!(fast < slow, "{spin} °/s: attenuation {slow} at {} m/s, {fast} at {} m/s", pair[0], pair[1]);
        }
    }
    // The spin check (20 mph, 500 °/s) within physics.md §8's ±0.005 of 0.425.
    assert!((drag(8.9408, 500.0) - 0.425).abs() < 0.005);
}

#[test]
fn figure16_reports_a_decreasing_quadratic_trend() {
    let result = run_study_json(&study_text("figure16.json"), &StudyLimits::default(), &mut ()).unwrap();
    let t = result.trend.as_ref().expect("trend requested");
    assert_eq!((t.degree, t.coefficients.len(), t.points), (2, 3, 96));
    // Starts at µ for no rotation and falls: the paper's parabolic decrease.
    assert!((t.coefficients[0] - 0.75).abs() < 0.02, "{:?}", t.coefficients);
    let f = |x: f64| t.coefficients[0] + t.coefficients[1] * x + t.coefficients[2] * x * x;
    assert!(f(0.9) < f(0.5) && f(0.5) < f(0.1));
    assert!(t.r_squared > 0.95, "R² {}", t.r_squared);
}

#[test]
fn shipped_studies_are_valid() {
    for name in ["figure3.json", "figure4.json", "figure16.json"] {
        let spec: StudySpec = parse_study(&study_text(name)).unwrap_or_else(|p| panic!("{name}: {p}"));
        let s = Study::new(spec, &StudyLimits::default()).unwrap_or_else(|p| panic!("{name}: {p}"));
        assert_eq!(s.run_count(), 96, "{name}");
    }
}

fn monte_carlo_doc(runs: u64) -> serde_json::Value {
    doc(
        "spin_check.json",
        serde_json::json!({
            "monte_carlo": { "runs": runs, "seed": 11, "draws": [
                { "param": "speed_mps", "vehicle": "car", "distribution": "normal", "mean": 8.94, "sd": 1.0 },
                { "param": "yaw_rate_dps", "vehicle": "car", "distribution": "uniform", "min": 0.0, "max": 500.0 },
                { "param": "friction", "distribution": "truncated_normal", "mean": 0.75, "sd": 0.1, "min": 0.6, "max": 0.9 },
                { "param": "mass_kg", "vehicle": "car", "distribution": "uniform", "min": 1200.0, "max": 1500.0 }
            ] },
            "outputs": ["travel_m", "drag_factor", "rotational_energy_share", "rest_x_m"]
        }),
    )
}

#[test]
fn csv_is_byte_identical_on_one_and_two_threads() {
    let s = study(monte_carlo_doc(40)).unwrap();
    let on = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| s.run(&mut ()).to_csv())
    };
    let (one, two) = (on(1), on(2));
    assert_eq!(one, two);
    assert_eq!(one.lines().count(), 41);
    assert!(one.starts_with(
        "speed_mps:car,yaw_rate_dps:car,friction,mass_kg:car,travel_m:car,drag_factor:car,rotational_energy_share:car,rest_x_m:car\n"
    ));
    // Draws respect their distributions.
    let r = s.run(&mut ());
    for row in &r.rows {
        let mu = row[2].unwrap();
        assert!((0.6..=0.9).contains(&mu));
        assert!((0.0..=500.0).contains(&row[1].unwrap()));
    }
    // A grid too.
    let g = study(fig3_small()).unwrap();
    let pool = |n: usize| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap();
    assert_eq!(pool(1).install(|| g.run(&mut ()).to_csv()), pool(2).install(|| g.run(&mut ()).to_csv()));
}

fn fig3_small() -> serde_json::Value {
    doc(
        "spin_check.json",
        serde_json::json!({
            "grid": [
                { "param": "speed_mps", "vehicle": "car", "values": [4.47, 8.94] },
                { "param": "yaw_rate_dps", "vehicle": "car", "values": [0.0, 250.0, 500.0] }
            ],
            "outputs": ["drag_factor", "travel_m"]
        }),
    )
}

#[test]
fn grid_order_and_outputs_match_a_plain_simulation() {
    let s = study(fig3_small()).unwrap();
    let r = s.run(&mut ());
    // First axis slowest.
    let firsts: Vec<(f64, f64)> = r.rows.iter().map(|row| (row[0].unwrap(), row[1].unwrap())).collect();
    assert_eq!(firsts, vec![(4.47, 0.0), (4.47, 250.0), (4.47, 500.0), (8.94, 0.0), (8.94, 250.0), (8.94, 500.0)]);
    // Every output of every run equals crashfit.result/1 of the same case.
    let full = study(doc("flagship.json", serde_json::json!({
        "grid": [{ "param": "restitution", "values": [0.1, 0.3] }, { "param": "mass_kg", "vehicle": "e250", "values": [2500.0, 3000.0] }]
    })))
    .unwrap();
    let fr = full.run(&mut ());
    assert_eq!(fr.kind, StudyKind::Grid);
    for i in 0..full.run_count() {
        let result = simulate_case(&full.run_case(i)).unwrap();
        for v in &result.vehicles {
            let cell = |out: &str| fr.rows[i][column(&fr, &format!("{out}:{}", v.vehicle))].unwrap();
            assert_eq!(cell("travel_m"), v.travel_m);
            assert_eq!(cell("rotation_deg"), v.rotation_deg);
            assert_eq!(cell("drag_factor"), v.drag_factor);
            assert_eq!(cell("rotational_energy_share"), v.kinetic_energy_j.rotational_share);
            assert_eq!(cell("peak_yaw_rate_dps"), v.peak_yaw_rate_dps);
            assert_eq!(cell("rest_x_m"), v.rest.position_m[0]);
            assert_eq!(cell("rest_heading_deg"), v.rest.heading_deg);
            assert_eq!(cell("translational_energy_j"), v.kinetic_energy_j.translational);
        }
    }
    // The mass change reached the collision and the run-out: the runs differ.
    assert_ne!(fr.rows[0][column(&fr, "travel_m:e250")], fr.rows[1][column(&fr, "travel_m:e250")]);
}

#[test]
fn mass_changes_rebuild_the_static_loads() {
    // A straight locked skid stops in v²/(2µg) whatever the mass, provided the loads follow the mass.
    let s = study(doc("straight_skid.json", serde_json::json!({
        "grid": [{ "param": "mass_kg", "vehicle": "car", "values": [1000.0, 3000.0] }, { "param": "cg_height_m", "vehicle": "car", "values": [0.0] }],
        "outputs": ["travel_m", "translational_energy_j"]
    })))
    .unwrap();
    let r = s.run(&mut ());
    let (d0, d1) = (r.rows[0][2].unwrap(), r.rows[1][2].unwrap());
    assert!((d0 - d1).abs() < 1e-3, "{d0} vs {d1}");
    assert!((r.rows[1][3].unwrap() / r.rows[0][3].unwrap() - 3.0).abs() < 1e-12);
    let base = run(fixture_spec("straight_skid.json"));
    assert!((base.vehicles[0].travel_m - d0).abs() < 0.05);
}

#[test]
fn evidence_error_is_reported_when_the_case_has_evidence() {
    let mut case: serde_json::Value = serde_json::from_str(&fixture_text("braked_steered.json")).unwrap();
    let truth = run(fixture_spec("braked_steered.json")).vehicles.remove(0).rest;
    case["evidence"] = serde_json::json!({ "rest": [{ "vehicle": "suv", "position_m": truth.position_m, "heading_deg": truth.heading_deg }] });
    let v = serde_json::json!({ "format": "crashfit.study/1", "case": case,
        "grid": [{ "param": "speed_mps", "vehicle": "suv", "values": [14.0, 15.0, 16.0] }], "outputs": ["travel_m", "error_percent"] });
    let r = study(v).unwrap().run(&mut ());
    assert_eq!(r.columns.last().unwrap().role, ColumnRole::ErrorPercent);
    let e: Vec<f64> = r.rows.iter().map(|row| row.last().unwrap().unwrap()).collect();
    // The true speed (15 m/s) reproduces its own rest pose.
    assert!(e[1] < 1e-6 && e[0] > e[1] && e[2] > e[1], "{e:?}");
}

#[test]
fn cancellation_keeps_the_finished_prefix() {
    let s = study(monte_carlo_doc(400)).unwrap();
    let full = s.run(&mut ());
    let mut reports = 0;
    let mut progress = |snap: &Snapshot| {
        reports += 1;
        assert!(snap.evaluations <= 400);
        ControlFlow::Break(())
    };
    let cut = s.run(&mut progress);
    assert_eq!(cut.stopped, StudyStopped::Cancelled);
    assert!(cut.completed < 400 && cut.completed > 0);
    assert_eq!(cut.rows[..], full.rows[..cut.completed]);
    assert_eq!(reports, 1);
    assert_eq!(full.stopped, StudyStopped::Completed);
}

#[test]
fn bad_study_definitions_name_the_field() {
    let mc = |draw: serde_json::Value| {
        doc("spin_check.json", serde_json::json!({ "monte_carlo": { "runs": 10, "draws": [draw] } }))
    };
    let cases = vec![
        (doc("spin_check.json", serde_json::json!({ "grid": [] })), "/grid"),
        (
            doc("spin_check.json", serde_json::json!({ "grid": [{ "param": "friction", "values": [] }] })),
            "/grid/0/values",
        ),
        (
            doc("spin_check.json", serde_json::json!({ "grid": [{ "param": "friction", "values": [0.5, 3.0] }] })),
            "/grid/0/values/1",
        ),
        (
            doc("spin_check.json", serde_json::json!({ "grid": [{ "param": "speed_mps", "values": [5.0] }] })),
            "/grid/0/vehicle",
        ),
        (
            doc(
                "spin_check.json",
                serde_json::json!({ "grid": [{ "param": "mass_kg", "vehicle": "van", "values": [5.0] }] }),
            ),
            "/grid/0/vehicle",
        ),
        (
            doc("spin_check.json", serde_json::json!({ "grid": [{ "param": "restitution", "values": [0.1] }] })),
            "/grid/0/param",
        ),
        (
            doc(
                "spin_check.json",
                serde_json::json!({ "grid": [{ "param": "brake_factor", "vehicle": "car", "values": [0.1] }] }),
            ),
            "/grid/0/wheel",
        ),
        (
            doc(
                "spin_check.json",
                serde_json::json!({ "grid": [
            { "param": "friction", "values": [0.5] }, { "param": "friction", "values": [0.7] }] }),
            ),
            "/grid/1/param",
        ),
        (
            doc(
                "spin_check.json",
                serde_json::json!({ "grid": [{ "param": "friction", "values": [0.5] }], "outputs": ["error_percent"] }),
            ),
            "/outputs/0",
        ),
        (
            doc(
                "spin_check.json",
                serde_json::json!({ "grid": [{ "param": "friction", "values": [0.5] }], "outputs": [] }),
            ),
            "/outputs",
        ),
        (
            doc(
                "spin_check.json",
                serde_json::json!({ "grid": [{ "param": "friction", "values": [0.5] }], "plot": { "x": "friction:car" } }),
            ),
            "/plot/x",
        ),
        (
            doc(
                "spin_check.json",
                serde_json::json!({ "grid": [{ "param": "friction", "values": [0.5] }], "plot": { "x": "friction", "x_unit": "mph" } }),
            ),
            "/plot/x_unit",
        ),
        (
            doc(
                "spin_check.json",
                serde_json::json!({ "grid": [{ "param": "friction", "values": [0.5] }], "trend": { "x": "friction", "y": "travel_m:car", "degree": 9 } }),
            ),
            "/trend/degree",
        ),
        (
            mc(serde_json::json!({ "param": "friction", "distribution": "normal", "mean": 0.7, "sd": -0.1 })),
            "/monte_carlo/draws/0/sd",
        ),
        (
            mc(serde_json::json!({ "param": "friction", "distribution": "normal", "mean": 0.7 })),
            "/monte_carlo/draws/0/sd",
        ),
        (
            mc(serde_json::json!({ "param": "friction", "distribution": "uniform", "min": 0.8, "max": 0.7 })),
            "/monte_carlo/draws/0/max",
        ),
        (
            mc(
                serde_json::json!({ "param": "friction", "distribution": "uniform", "min": 0.6, "max": 0.7, "sd": 1.0 }),
            ),
            "/monte_carlo/draws/0/sd",
        ),
        (
            mc(
                serde_json::json!({ "param": "friction", "distribution": "truncated_normal", "mean": 0.1, "sd": 0.01, "min": 0.6, "max": 0.7 }),
            ),
            "/monte_carlo/draws/0/min",
        ),
        (
            doc(
                "spin_check.json",
                serde_json::json!({ "monte_carlo": { "runs": 0, "draws": [
            { "param": "friction", "distribution": "uniform", "min": 0.6, "max": 0.7 }] } }),
            ),
            "/monte_carlo/runs",
        ),
        (
            doc(
                "spin_check.json",
                serde_json::json!({ "monte_carlo": { "runs": 100001, "draws": [
            { "param": "friction", "distribution": "uniform", "min": 0.6, "max": 0.7 }] } }),
            ),
            "/monte_carlo/runs",
        ),
        (doc("spin_check.json", serde_json::json!({})), "/grid"),
        (
            doc(
                "spin_check.json",
                serde_json::json!({ "grid": [{ "param": "friction", "values": [0.5] }],
            "monte_carlo": { "runs": 1, "draws": [] } }),
            ),
            "/monte_carlo",
        ),
        (
            doc(
                "spin_check.json",
                serde_json::json!({ "grid": [{ "param": "friction", "values": [0.5] }],
            "evidence_uncertainty": { "refits": 2, "rest_position_m": 0.3 } }),
            ),
            "/evidence_uncertainty",
        ),
        (
            doc(
                "spin_check.json",
                serde_json::json!({ "evidence_uncertainty": { "refits": 2, "rest_position_m": 0.3 } }),
            ),
            "/case/fit",
        ),
    ];
    for (v, pointer) in cases {
        let problems = study(v).expect_err(pointer);
        assert!(problems.0.iter().any(|p| p.pointer == pointer), "{pointer} not in {problems}");
    }
    // Schema errors: an unknown parameter or output, an unknown key, a bad base case.
    let schema = [
        (|v: &mut serde_json::Value| v["grid"][0]["param"] = "speed_kmh".into()) as fn(&mut serde_json::Value),
        |v| v["outputs"] = serde_json::json!(["travel_ft"]),
        |v| v["grid"][0]["step"] = 1.0.into(),
        |v| v["case"]["vehicles"][0]["mass_kg"] = (-1.0).into(),
    ];
    let pointers = ["/grid/0/param", "/outputs/0", "/grid/0/step", "/case/vehicles/0/mass_kg"];
    for (edit, pointer) in schema.iter().zip(pointers) {
        let mut v = fig3_small();
        edit(&mut v);
        let problems = study(v).expect_err(pointer);
        assert!(problems.0.iter().any(|p| p.pointer == pointer), "{pointer} not in {problems}");
    }
    // A configured maximum: a 6-run grid under a limit of 5.
    let spec = parse_study(&fig3_small().to_string()).unwrap();
    let problems = Study::new(spec, &StudyLimits { max_runs: 5, ..Default::default() }).unwrap_err();
    assert!(problems.0.iter().any(|p| p.pointer == "/grid" && p.detail.contains("maximum of 5")), "{problems}");
}

#[test]
fn normal_draws_outside_the_valid_range_are_clamped_and_counted() {
    let v = doc(
        "spin_check.json",
        serde_json::json!({ "monte_carlo": { "runs": 50, "seed": 3, "draws": [
        { "param": "yaw_rate_dps", "vehicle": "car", "distribution": "normal", "mean": 3500.0, "sd": 200.0 }] },
        "outputs": ["travel_m"] }),
    );
    let r = study(v).unwrap().run(&mut ());
    let clamped = r.clamped.first().expect("about 30 % of the draws lie above 3600 °/s");
    assert_eq!(clamped.column, "yaw_rate_dps:car");
    let at_limit = r.rows.iter().filter(|row| row[0] == Some(3600.0)).count();
    assert_eq!(at_limit, clamped.count);
    assert!(r.rows.iter().all(|row| row[0].unwrap() <= 3600.0));
}

/// The skid case of tests/it/fit.rs (rest pose only, speed and yaw rate fitted), at a 2 ms step
/// and a small budget per refit to keep the test cheap.
fn evidence_study(refits: u64, budget: u64) -> serde_json::Value {
    let mut truth = fixture_spec("braked_steered.json");
    truth.simulation.time_step_s = 0.002;
    let rest = run(truth.clone()).vehicles.remove(0).rest;
    let mut case = serde_json::to_value(truth).unwrap();
    case["evidence"] = serde_json::json!({ "rest": [{ "vehicle": "suv", "position_m": rest.position_m, "heading_deg": rest.heading_deg }] });
    case["fit"] = serde_json::json!({ "vary": [
        { "param": "speed_mps", "vehicle": "suv", "min": 5.0, "max": 30.0 },
        { "param": "yaw_rate_dps", "vehicle": "suv", "min": 0.0, "max": 120.0 }
    ], "seed": 3, "max_evaluations": 1500 });
    serde_json::json!({ "format": "crashfit.study/1", "case": case,
        "evidence_uncertainty": { "refits": refits, "seed": 5, "rest_position_m": 0.3, "rest_heading_deg": 3.0, "max_evaluations": budget } })
}

#[test]
fn evidence_uncertainty_reports_percentiles_of_every_fitted_parameter() {
    let r = study(evidence_study(3, 150)).unwrap().run(&mut ());
    assert_eq!(r.kind, StudyKind::EvidenceUncertainty);
    assert_eq!((r.completed, r.stopped), (3, StudyStopped::Completed));
    assert!(r.failures.is_empty(), "{:?}", r.failures);
    let names: Vec<&str> = r.columns.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["speed_mps:suv", "yaw_rate_dps:suv", "error_percent"]);
    for col in ["speed_mps:suv", "yaw_rate_dps:suv"] {
        let sm = r.summary.iter().find(|s| s.column == col).unwrap();
        assert!(sm.p5 <= sm.p50 && sm.p50 <= sm.p95, "{sm:?}");
        assert!(sm.p95 > sm.p5, "perturbed evidence must spread the fit: {sm:?}");
    }
    // Truth 15 m/s; ±0.3 m and ±3° of rest evidence cannot move the fitted speed by 2 m/s.
    let speed = r.summary.iter().find(|s| s.column == "speed_mps:suv").unwrap();
    assert!(speed.p5 > 13.0 && speed.p95 < 17.0, "{speed:?}");
    let nominal = r.nominal.as_ref().unwrap();
    assert_eq!(nominal.params[0].column, "speed_mps:suv");
    assert!((nominal.params[0].value - 15.0).abs() < 1.0, "{nominal:?}");
}

#[test]
fn evidence_uncertainty_is_deterministic_at_any_thread_count() {
    let s = study(evidence_study(2, 40)).unwrap();
    let on = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| s.run(&mut ()).to_csv())
    };
    assert_eq!(on(1), on(2));
}

#[test]
fn plots_are_svg_with_labelled_axes() {
    let r = run_study_json(&study_text("figure3.json"), &StudyLimits::default(), &mut ()).unwrap();
    let svg = render_svg(&r).unwrap();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    assert!(svg.contains("initial speed [mph]") && svg.contains("drag factor"), "axis labels");
    assert!(svg.contains("yaw rate (car) = 500 deg/s"), "one series per spin rate");
    // A Monte Carlo scatter with default axes: first output against the first draw.
    let mc = study(monte_carlo_doc(30)).unwrap().run(&mut ());
    let svg = render_svg(&mc).unwrap();
    assert!(svg.contains("speed (car) [m/s]") && svg.contains("travel (car) [m]"));
}

#[test]
fn cli_study_prints_csv_writes_the_plot_and_names_bad_fields() {
    let dir = std::env::temp_dir().join(format!("crashfit-study-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("small.json");
    std::fs::write(&file, fig3_small().to_string()).unwrap();
    let svg = dir.join("small.svg");
    let out = Command::new(env!("CARGO_BIN_EXE_crashfit"))
        .args(["study", file.to_str().unwrap(), "--csv", "--plot", svg.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let csv = String::from_utf8(out.stdout).unwrap();
    assert!(csv.starts_with("speed_mps:car,yaw_rate_dps:car,drag_factor:car,travel_m:car\n"), "{csv}");
    assert_eq!(csv.lines().count(), 7);
    assert!(std::fs::read_to_string(&svg).unwrap().contains("drag factor (car)"));
    // JSON by default.
    let out = Command::new(env!("CARGO_BIN_EXE_crashfit")).args(["study", file.to_str().unwrap()]).output().unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["format"], "crashfit.study_result/1");
    assert_eq!(v["rows"].as_array().unwrap().len(), 6);
    // Invalid: exit 1, the field named.
    let mut bad = fig3_small();
    bad["grid"][1]["values"] = serde_json::json!([]);
    std::fs::write(&file, bad.to_string()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_crashfit")).args(["study", file.to_str().unwrap()]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("/grid/1/values"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn base_case_is_checked_like_any_case() {
    // A valid base case runs as given: a one-value grid equals the plain simulation.
    let r = study(doc(
        "spin_check.json",
        serde_json::json!({ "grid": [{ "param": "friction", "values": [0.75] }], "outputs": ["travel_m"] }),
    ))
    .unwrap()
    .run(&mut ());
    let plain = simulate_case(&Case::try_from(fixture_spec("spin_check.json")).unwrap()).unwrap();
    assert_eq!(r.rows[0][1], Some(plain.vehicles[0].travel_m));
}

/// The JSON of a study result without its wall-time fields, which differ between any two runs.
fn result_json_without_timing(r: &StudyResult) -> String {
    let mut v = serde_json::to_value(r).unwrap();
    for key in ["elapsed_s", "runs_per_s"] {
        v.as_object_mut().unwrap().remove(key);
    }
    v.to_string()
}

#[test]
fn chunks_run_apart_and_sent_as_json_merge_into_the_single_run_result() {
    // Monte Carlo with clamped draws and a grid: chunks of uneven size, each run on its own pool,
    // serialised and read back as another process would, merged out of order.
    let mut clamping = monte_carlo_doc(97);
    clamping["monte_carlo"]["draws"][1] = serde_json::json!(
        { "param": "yaw_rate_dps", "vehicle": "car", "distribution": "normal", "mean": 3500.0, "sd": 200.0 });
    for doc in [clamping, fig3_small()] {
        let s = study(doc).unwrap();
        assert!(s.is_shardable());
        let whole = s.run(&mut ());
        let ranges = s.chunk_ranges((s.run_count() / 3).max(2));
        assert!(ranges.len() >= 2, "{ranges:?}");
        assert_eq!(ranges.iter().map(|r| r.len()).sum::<usize>(), s.run_count());
        let mut chunks: Vec<crashfit::study::StudyChunk> = ranges
            .iter()
            .enumerate()
            .map(|(k, r)| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(1 + k % 2).build().unwrap();
                let chunk = pool.install(|| s.run_chunk(r.clone(), &mut ()));
                serde_json::from_str(&serde_json::to_string(&chunk).unwrap()).unwrap()
            })
            .collect();
        chunks.reverse();
        let merged = s.merge_chunks(&chunks, 1.0).unwrap();
        assert_eq!(merged.to_csv(), whole.to_csv());
        assert_eq!(result_json_without_timing(&merged), result_json_without_timing(&whole));
        assert_eq!(merged.stopped, StudyStopped::Completed);

        // A missing chunk is refused, not merged into a table with a hole.
        let gap: Vec<_> = chunks.iter().filter(|c| c.start != ranges[1].start).cloned().collect();
        assert!(s.merge_chunks(&gap, 1.0).is_err());
        // A repeated one too.
        let mut twice = chunks.clone();
        twice.push(chunks[0].clone());
        assert!(s.merge_chunks(&twice, 1.0).is_err());
    }
}

#[test]
fn a_cancelled_chunk_ends_the_merged_table_at_its_finished_prefix() {
    let s = study(monte_carlo_doc(400)).unwrap();
    let whole = s.run(&mut ());
    let ranges = s.chunk_ranges(200);
    let first = s.run_chunk(ranges[0].clone(), &mut ());
    let cut = s.run_chunk(ranges[1].clone(), &mut |_: &Snapshot| ControlFlow::Break(()));
    assert_eq!(cut.stopped, StudyStopped::Cancelled);
    assert!(!cut.rows.is_empty() && cut.rows.len() < 200);
    let merged = s.merge_chunks(&[first, cut.clone()], 1.0).unwrap();
    assert_eq!(merged.stopped, StudyStopped::Cancelled);
    assert_eq!(merged.completed, 200 + cut.rows.len());
    assert_eq!(merged.rows[..], whole.rows[..merged.completed]);
}
