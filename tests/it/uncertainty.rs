//! The posterior (physics.md §13): the Gaussian likelihood against closed forms, validation
//! pointers, a one-parameter posterior against its linear-Gaussian width, determinism, and a
//! small seeded calibration.

use std::ops::ControlFlow;
use std::sync::atomic::AtomicBool;

use crashfit::case::{Case, CaseSpec};
use crashfit::evidence::EvidenceScratch;
use crashfit::fit::validate_document;
use crashfit::pipeline::{simulate_trial, TrialBuffers};
use crashfit::uncertainty::calibration::calibration_case;
use crashfit::uncertainty::{UncertaintyProblem, UncertaintyReport, UncertaintySnapshot};
use crashfit::units::mps_to_mph;
use crashfit::validate::Problems;
use serde_json::json;

use crate::common::{fixture_spec, run};

/// The straight skid with `evidence` set.
fn skid_with(evidence: serde_json::Value) -> CaseSpec {
    let mut spec = fixture_spec("straight_skid.json");
    spec.evidence = Some(serde_json::from_value(evidence).unwrap());
    spec
}

/// ln L of a case's own simulation against its evidence.
fn log_likelihood(spec: CaseSpec) -> f64 {
    let case = Case::try_from(spec).unwrap();
    let mut buffers = TrialBuffers::default();
    let trial = simulate_trial(&case, &case.settings, &mut buffers).unwrap();
    let at_rest: Vec<bool> = trial.runouts.iter().map(|r| r.rest_reached).collect();
    let sims = trial.simulated_vehicles(&case, &buffers);
    case.evidence.as_ref().unwrap().log_likelihood(&sims, &at_rest, &mut EvidenceScratch::default())
}

#[test]
fn rest_likelihood_is_the_gaussian_closed_form_with_wrapped_heading() {
    let rest = run(fixture_spec("straight_skid.json")).vehicles[0].rest.clone();
    let [x, y] = rest.position_m;
    // Offset (0.3, 0.4) m = 0.5 m at σ 0.25 m: χ² 4; heading 3° off at σ 1.5°: χ² 4; ln L = −4.
    // The heading given a turn away (363°) is the same measurement: headings wrap.
    for turn in [0.0, 360.0] {
        let ll = log_likelihood(skid_with(json!({ "rest": [{
            "vehicle": "car", "position_m": [x + 0.3, y + 0.4], "heading_deg": rest.heading_deg + 3.0 + turn,
            "sigma_position_m": 0.25, "sigma_heading_deg": 1.5 }] })));
        assert!((ll + 4.0).abs() < 1e-9, "turn {turn}: {ll}");
    }
    // Defaults (0.15 m, 1.5°): 0.15 m off in x alone is χ² 1.
    let ll = log_likelihood(skid_with(json!({ "rest": [{ "vehicle": "car", "position_m": [x + 0.15, y] }] })));
    assert!((ll + 0.5).abs() < 1e-9, "{ll}");
    // EDR at its σ: a 1 m/s miss at σ 0.5 m/s is χ² 4.
    let ll = log_likelihood(skid_with(json!({ "edr": [{
        "vehicle": "car", "quantity": "impact_speed_mps", "value": 8.9408 + 1.0, "sigma_mps": 0.5 }] })));
    assert!((ll + 2.0).abs() < 1e-9, "{ll}");
}

#[test]
fn a_vehicle_short_of_rest_has_no_likelihood_from_its_rest_pose() {
    let mut spec = skid_with(json!({ "rest": [{ "vehicle": "car", "position_m": [5.4, 0.0] }] }));
    spec.simulation.max_time_s = 0.2;
    assert_eq!(log_likelihood(spec), f64::NEG_INFINITY);
}

#[test]
fn intermediate_poses_match_at_the_closest_approach_between_samples() {
    // A straight skid: a target on the path between two 0.01 s samples. The nearest sample is up
    // to 0.045 m away (χ² 0.8 at σ 0.05 m); the closest approach on the segment is on the path.
    let result = run(fixture_spec("straight_skid.json"));
    let t = &result.vehicles[0].trajectory;
    let mid = [0.5 * (t[10].position_m[0] + t[11].position_m[0]), 0.5 * (t[10].position_m[1] + t[11].position_m[1])];
    let gap = (t[11].position_m[0] - t[10].position_m[0]).abs();
    assert!(gap > 0.05, "samples {gap} m apart");
    let ll = log_likelihood(skid_with(json!({ "intermediate": [{
        "vehicle": "car", "position_m": mid, "heading_deg": 0.0, "sigma_position_m": 0.05 }] })));
    assert!(ll > -1e-4, "{ll}");
}

fn problems_of(spec: &CaseSpec) -> Problems {
    let mut problems = Problems::default();
    validate_document(spec, &mut problems);
    problems
}

#[test]
fn invalid_uncertainty_blocks_name_their_fields() {
    let mut spec =
        skid_with(json!({ "rest": [{ "vehicle": "car", "position_m": [5.4, 0.0], "sigma_position_m": -1.0 }] }));
    spec.fit = Some(
        serde_json::from_value(json!({ "vary": [
            { "param": "speed_mps", "vehicle": "car", "min": 2, "max": 20 },
            { "param": "friction", "min": 0.5, "max": 0.9 } ] }))
        .unwrap(),
    );
    spec.uncertainty = Some(
        serde_json::from_value(json!({
            "credible_percent": 120,
            "inputs": [
                { "param": "mass_kg", "distribution": "normal", "mean": 1500 },
                { "param": "friction", "distribution": "uniform", "min": 0.7, "max": 0.8 },
                { "param": "cg_height_m", "vehicle": "car", "distribution": "truncated_normal",
                  "mean": 0.5, "sd": 0.05, "min": 0.6, "max": 0.4 }
            ] }))
        .unwrap(),
    );
    let problems = problems_of(&spec);
    let pointers: Vec<&str> = problems.0.iter().map(|p| p.pointer.as_str()).collect();
    for expected in [
        "/evidence/rest/0/sigma_position_m",
        "/uncertainty/credible_percent",
        "/uncertainty/inputs/0/vehicle",
        "/uncertainty/inputs/1/param",
        "/uncertainty/inputs/2/max",
    ] {
        assert!(pointers.contains(&expected), "{expected} missing from {pointers:?}");
    }
}

/// The straight skid fitted for its speed from a rest position measured with σ, friction known.
pub(crate) fn skid_posterior_case(sigma_m: f64, max_evaluations: u64) -> (CaseSpec, f64) {
    let rest = run(fixture_spec("straight_skid.json")).vehicles[0].rest.clone();
    let mut spec = skid_with(json!({ "rest": [{ "vehicle": "car", "position_m": rest.position_m,
                                                "sigma_position_m": sigma_m }] }));
    spec.simulation.integrator = crashfit::case::IntegratorName::Adaptive;
    spec.motion[0].at_impact.speed_mps = 6.0;
    spec.fit = Some(
        serde_json::from_value(json!({ "vary": [{ "param": "speed_mps", "vehicle": "car", "min": 4, "max": 14 }],
                                       "seed": 3, "max_evaluations": 600 }))
        .unwrap(),
    );
    spec.uncertainty = Some(
        serde_json::from_value(json!({ "seed": 5, "max_evaluations": max_evaluations, "time_limit_s": 600 })).unwrap(),
    );
    (spec, rest.position_m[0])
}

fn sample(spec: CaseSpec) -> UncertaintyReport {
    let problem = UncertaintyProblem::new(Case::try_from(spec).unwrap()).unwrap();
    problem.run(&mut |_: &UncertaintySnapshot| ControlFlow::Continue(()), &AtomicBool::new(false)).unwrap()
}

#[test]
fn one_parameter_posterior_has_the_linear_gaussian_width() {
    // Rest distance d(v) ≈ d₀ + d′·(v − v₀): with the rest x measured at σ the posterior of v is
    // Gaussian with sd σ/d′, d′ from two simulations at v₀ ± 0.1 m/s. The sampled 90 % interval's
    // half-width must be within 15 % of 1.645·σ/d′ and the median within 0.02 m/s of v₀ = 8.9408.
    let sigma = 0.1;
    let distance = |v: f64| {
        let mut s = fixture_spec("straight_skid.json");
        s.motion[0].at_impact.speed_mps = v;
        run(s).vehicles[0].rest.position_m[0]
    };
    let slope = (distance(9.0408) - distance(8.8408)) / 0.2;
    let expected_half = 1.645 * sigma / slope;
    let (spec, _) = skid_posterior_case(sigma, 40_000);
    let report = sample(spec);
    assert!(report.diagnostics.met, "{:?}", report.diagnostics.unmet);
    let p = &report.params[0];
    let half = 0.5 * (p.high - p.low);
    assert!((half / expected_half - 1.0).abs() < 0.15, "half-width {half} vs {expected_half}");
    assert!((p.median - 8.9408).abs() < 0.02, "median {}", p.median);
}

#[test]
fn same_seed_gives_the_same_samples_on_one_and_two_threads() {
    let run_on = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let mut spec = skid_posterior_case(0.1, 3000).0;
        spec.uncertainty = Some(
            serde_json::from_value(json!({ "seed": 9, "max_evaluations": 3000, "time_limit_s": 600,
                "inputs": [{ "param": "friction", "distribution": "truncated_normal", "mean": 0.75, "sd": 0.02,
                             "min": 0.7, "max": 0.8 }] }))
            .unwrap(),
        );
        let mut report = pool.install(|| sample(spec));
        report.elapsed_s = 0.0;
        report.evaluations_per_second = 0.0;
        report.best.elapsed_s = 0.0;
        serde_json::to_string(&report).unwrap()
    };
    assert_eq!(run_on(1), run_on(2));
}

#[test]
fn small_seeded_calibration_holds_most_true_speeds() {
    // Two synthetic collisions of the calibration suite (friction uniform ±7 %, poses at σ 0.15 m
    // and 1.5°), on a fixed evaluation budget: at least 2 of the 4 true speeds inside their 90 %
    // intervals (a calibrated posterior fails this with probability 0.004) and every median within
    // 3 mph of the truth. Loose on purpose: a few cases cannot measure coverage.
    let mut covered = 0;
    for index in 0..2 {
        let c = calibration_case(2026, index).expect("a usable truth");
        let mut spec = c.submitted.clone();
        let u = spec.uncertainty.as_mut().unwrap();
        (u.max_evaluations, u.time_limit_s) = (20_000, 3600.0);
        let report = sample(spec);
        for (v, truth) in c.true_speeds_mps.iter().enumerate() {
            let p = &report.params[v];
            covered += usize::from(p.low <= *truth && *truth <= p.high);
            let error = mps_to_mph((p.median - truth).abs());
            assert!(error < 3.0, "case {index} v{}: median off by {error:.2} mph", v + 1);
        }
    }
    assert!(covered >= 2, "{covered} of 4 true speeds covered");
}

/// A run of the skid posterior that sets its cancel flag at the first snapshot `at` accepts.
fn cancelled_at(at: impl Fn(&UncertaintySnapshot) -> bool + Send + Sync) -> UncertaintyReport {
    let (spec, _) = skid_posterior_case(0.1, 40_000);
    let problem = UncertaintyProblem::new(Case::try_from(spec).unwrap()).unwrap();
    let cancel = AtomicBool::new(false);
    let mut progress = |s: &UncertaintySnapshot| {
        if at(s) {
            cancel.store(true, std::sync::atomic::Ordering::Relaxed);
        }
        ControlFlow::Continue(())
    };
    problem.run(&mut progress, &cancel).unwrap()
}

#[test]
fn a_cancel_during_the_fit_evaluates_no_start_and_takes_no_step() {
    // Cancelled at the fit's first snapshot: the fit stops before its next evaluation, and the
    // start's scan, Laplace step and starting draws evaluate nothing, so the sampler's only
    // evaluations are the best point and the basins it weighed as anchors.
    let report = cancelled_at(|s| s.phase == crashfit::uncertainty::Phase::Fit);
    assert_eq!(report.stopped, crashfit::uncertainty::SamplingStopped::Cancelled);
    assert_eq!(report.best.stopped, crashfit::fit::Stopped::Cancelled);
    assert_eq!(report.steps, 0);
    let anchors = report.best.near_optimal.basins.len().max(1) as u64;
    assert!(
        report.sampler_evaluations <= anchors,
        "{} sampler evaluations after the cancel",
        report.sampler_evaluations
    );
    assert!(!report.diagnostics.met);
}

#[test]
fn a_cancel_during_sampling_stops_before_the_next_step() {
    let report = cancelled_at(|s| s.phase == crashfit::uncertainty::Phase::Sampling && s.steps == 3);
    assert_eq!(report.stopped, crashfit::uncertainty::SamplingStopped::Cancelled);
    assert_eq!(report.steps, 3);
}

#[test]
fn the_plot_has_a_histogram_per_parameter_the_speed_scatter_and_marks_the_intervals() {
    // A synthetic collision of the calibration suite on a small budget, through the CLI.
    let c = calibration_case(2026, 0).expect("a usable truth");
    let mut spec = c.submitted.clone();
    let u = spec.uncertainty.as_mut().unwrap();
    (u.max_evaluations, u.time_limit_s, u.walkers) = (2000, 600.0, None);
    let dir = crate::service::TempDir::new("uncertainty-plot");
    let case = dir.0.join("case.json");
    std::fs::write(&case, serde_json::to_vec(&spec).unwrap()).unwrap();
    let svg_path = dir.0.join("plot.svg");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_crashfit"))
        .arg("uncertainty")
        .arg(&case)
        .arg("--plot")
        .arg(&svg_path)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let svg = std::fs::read_to_string(&svg_path).expect("the SVG is written");
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"), "{}", &svg[..svg.len().min(200)]);
    let params = report["params"].as_array().unwrap();
    assert!(params.iter().filter(|p| p["param"] == "speed_mps").count() == 2, "two impact speeds: {params:?}");
    // One caption per histogram, each naming its median, and one for the scatter.
    assert_eq!(svg.matches("median ").count(), params.len());
    assert_eq!(svg.matches("impact speeds, joint draws").count(), 1);
    // The scatter draws every row of the sample table as a point.
    let rows = report["samples"]["rows"].as_array().unwrap().len();
    assert_eq!(svg.matches("<circle").count(), rows);
    // Each parameter's axis is labelled with its column and unit.
    for p in params.iter().filter(|p| p["param"] == "speed_mps") {
        let label = format!("speed ({}) [m/s]", p["vehicle"].as_str().unwrap());
        assert!(svg.matches(label.as_str()).count() >= 2, "{label}: its histogram's axis and the scatter's");
    }
    assert!(svg.matches("<rect").count() > params.len(), "histogram bars");
    // Diagnostics unmet on this budget: the intervals are withheld, as in the text summary.
    assert_eq!(report["diagnostics"]["met"], false);
    assert_eq!(svg.matches("interval withheld").count(), params.len());

    // Met, the same report marks each interval: the caption gives it and a shaded band spans it.
    let problem = UncertaintyProblem::new(Case::try_from(spec).unwrap()).unwrap();
    let mut report =
        problem.run(&mut |_: &UncertaintySnapshot| ControlFlow::Continue(()), &AtomicBool::new(false)).unwrap();
    let shading_before = crashfit::uncertainty::plot::render_svg(&report).unwrap().matches("opacity=\"0.12\"").count();
    report.diagnostics.met = true;
    let svg = crashfit::uncertainty::plot::render_svg(&report).unwrap();
    assert_eq!(svg.matches("90% [").count(), report.params.len());
    let shading = svg.matches("opacity=\"0.12\"").count();
    assert_eq!((shading_before, shading), (0, report.params.len()), "one interval band per histogram");
}

/// The skid posterior with road friction uncertain, sampled as `ensembles` independent
/// ensembles of 12 walkers on a 6,000-evaluation budget (stopped by it: deterministic).
pub(crate) fn ensembles_case(ensembles: usize) -> CaseSpec {
    let mut spec = skid_posterior_case(0.1, 6000).0;
    spec.uncertainty = Some(
        serde_json::from_value(json!({ "seed": 9, "max_evaluations": 6000, "time_limit_s": 100, "walkers": 12,
            "ensembles": ensembles,
            "inputs": [{ "param": "friction", "distribution": "truncated_normal", "mean": 0.75, "sd": 0.02,
                         "min": 0.7, "max": 0.8 }] }))
        .unwrap(),
    );
    spec
}

/// A report as JSON without its wall-clock fields.
fn timeless(mut report: UncertaintyReport) -> String {
    report.elapsed_s = 0.0;
    report.evaluations_per_second = 0.0;
    report.best.elapsed_s = 0.0;
    serde_json::to_string(&report).unwrap()
}

#[test]
fn several_ensembles_give_the_same_report_on_one_and_two_threads() {
    let run_on = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| sample(ensembles_case(3)))
    };
    let one = run_on(1);
    // 3 × 12 walkers, sampled in rounds until the budget: more than one round of 50 steps.
    assert_eq!(one.walkers, 36);
    assert_eq!(one.stopped, crashfit::uncertainty::SamplingStopped::EvaluationLimit);
    assert!(one.steps > 50, "{} steps", one.steps);
    assert!(one.evaluations <= 6000, "{} evaluations", one.evaluations);
    assert_eq!(timeless(one), timeless(run_on(2)));
}

/// A worker's round: each ensemble's state sent as JSON, advanced on a posterior rebuilt from the
/// case's JSON, and its segment sent back as JSON.
struct ThroughJson {
    case_json: String,
    rounds: u64,
}

impl crashfit::uncertainty::Shards for ThroughJson {
    fn advance(
        &mut self,
        _posterior: &crashfit::uncertainty::Posterior<'_>,
        round: u64,
        states: &[crashfit::uncertainty::EnsembleState],
        steps: usize,
        _cancel: &AtomicBool,
    ) -> Result<Option<Vec<crashfit::uncertainty::EnsembleSegment>>, String> {
        assert_eq!(round, self.rounds, "rounds are numbered in order");
        self.rounds += 1;
        let spec: CaseSpec = serde_json::from_str(&self.case_json).unwrap();
        let problem = UncertaintyProblem::new(Case::try_from(spec).unwrap()).unwrap();
        let posterior = problem.posterior();
        let log_density = |x: &[f64], t: f64| posterior.log_density_above(x, t);
        let segments = states
            .iter()
            .map(|state| {
                let sent = serde_json::to_string(state).unwrap();
                let received: crashfit::uncertainty::EnsembleState = serde_json::from_str(&sent).unwrap();
                let segment = crashfit::uncertainty::advance_ensemble(&log_density, &received, steps, &mut |_| {
                    ControlFlow::Continue(())
                });
                serde_json::from_str(&serde_json::to_string(&segment).unwrap()).unwrap()
            })
            .collect();
        Ok(Some(segments))
    }
}

#[test]
fn ensembles_advanced_through_json_on_a_rebuilt_posterior_give_the_in_process_report() {
    let spec = ensembles_case(2);
    let case_json = serde_json::to_string(&spec).unwrap();
    let problem = UncertaintyProblem::new(Case::try_from(spec.clone()).unwrap()).unwrap();
    let mut shards = ThroughJson { case_json, rounds: 0 };
    let through = problem
        .run_sharded(
            &mut |_: &UncertaintySnapshot| ControlFlow::Continue(()),
            &AtomicBool::new(false),
            None,
            &mut shards,
        )
        .unwrap();
    assert!(shards.rounds >= 2, "{} rounds", shards.rounds);
    assert_eq!(timeless(through), timeless(sample(spec)));
}

#[test]
fn one_ensemble_ignores_the_shards_and_several_differ_from_one() {
    // One ensemble samples as it always has: the rounds' advancer is never asked.
    struct Never;
    impl crashfit::uncertainty::Shards for Never {
        fn advance(
            &mut self,
            _: &crashfit::uncertainty::Posterior<'_>,
            _: u64,
            _: &[crashfit::uncertainty::EnsembleState],
            _: usize,
            _: &AtomicBool,
        ) -> Result<Option<Vec<crashfit::uncertainty::EnsembleSegment>>, String> {
            panic!("one ensemble needs no rounds")
        }
    }
    let spec = ensembles_case(1);
    let problem = UncertaintyProblem::new(Case::try_from(spec.clone()).unwrap()).unwrap();
    let one = problem
        .run_sharded(
            &mut |_: &UncertaintySnapshot| ControlFlow::Continue(()),
            &AtomicBool::new(false),
            None,
            &mut Never,
        )
        .unwrap();
    assert_eq!(one.walkers, 12);
    // `ensembles: 1` is the default, and is not echoed: the document is today's.
    let mut default = spec.clone();
    let block = default.uncertainty.as_mut().unwrap();
    block.ensembles = 1;
    let text = serde_json::to_string(&default).unwrap();
    assert!(!text.contains("ensembles"), "{text}");
    let two = sample(ensembles_case(2));
    assert_eq!(two.walkers, 24);
    assert_ne!(one.samples, two.samples);
}

#[test]
fn a_failed_round_fails_the_run_with_its_detail() {
    struct Failing;
    impl crashfit::uncertainty::Shards for Failing {
        fn advance(
            &mut self,
            _: &crashfit::uncertainty::Posterior<'_>,
            round: u64,
            _: &[crashfit::uncertainty::EnsembleState],
            _: usize,
            _: &AtomicBool,
        ) -> Result<Option<Vec<crashfit::uncertainty::EnsembleSegment>>, String> {
            Err(format!("round {round}: chunk 2 of 2 failed"))
        }
    }
    let problem = UncertaintyProblem::new(Case::try_from(ensembles_case(2)).unwrap()).unwrap();
    let err = problem
        .run_sharded(
            &mut |_: &UncertaintySnapshot| ControlFlow::Continue(()),
            &AtomicBool::new(false),
            None,
            &mut Failing,
        )
        .unwrap_err();
    assert!(err.to_string().contains("round 0: chunk 2 of 2 failed"), "{err}");
}

#[test]
fn ensembles_outside_one_to_sixteen_are_named() {
    for bad in [0, 17] {
        let mut spec = ensembles_case(2);
        spec.uncertainty.as_mut().unwrap().ensembles = bad;
        let problems = problems_of(&spec);
        let pointers: Vec<&str> = problems.0.iter().map(|p| p.pointer.as_str()).collect();
        assert_eq!(pointers, ["/uncertainty/ensembles"], "{bad} ensembles");
    }
}

/// The starting fit searches the uncertain friction with the fit.vary parameters. Calibration
/// case 27 (seed 2026) states µ 0.75 where its truth has 0.711, and its evidence moves with
/// friction: the fit at the stated friction ends with vehicle 2 more than 2 mph slow, in a basin
/// every walker would then start in (and agree in: the sampler converged there and missed both
/// speeds). Fitting friction too, the best point lies within 1 mph of both true speeds and within
/// 0.015 of the true friction.
#[test]
fn the_starting_fit_searches_the_uncertain_friction() {
    let c = calibration_case(2026, 27).expect("a usable truth");
    let problem = UncertaintyProblem::new(Case::try_from(c.submitted.clone()).unwrap()).unwrap();
    let at_stated = problem.fit.run(&mut ()).unwrap();
    let (start_fit, fitted) = problem.start_fit();
    assert_eq!(fitted, [true], "friction is fitted");
    let joint = start_fit.run(&mut ()).unwrap();
    assert_eq!(joint.params.len(), at_stated.params.len() + 1);
    let off_mph =
        |report: &crashfit::fit::FitReport, v: usize| mps_to_mph(report.params[v].value - c.true_speeds_mps[v]);
    assert!(
        off_mph(&at_stated, 1).abs() > 2.0,
        "at the stated friction v2 is off by {:.2} mph",
        off_mph(&at_stated, 1)
    );
    for v in 0..2 {
        assert!(off_mph(&joint, v).abs() < 1.0, "v{}: {:.2} mph off", v + 1, off_mph(&joint, v));
    }
    let friction = joint.params.last().unwrap().value;
    assert!((friction - c.true_friction).abs() < 0.015, "friction {friction} against {}", c.true_friction);
}
