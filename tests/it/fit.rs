//! The optimizer: recovering known impact parameters, determinism, cancellation, input errors.

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use crashfit::case::{Case, CaseSpec};
use crashfit::fit::{FitProblem, FitReport, Progress, Snapshot, Stage, Stopped};
use crashfit::units::MPS_PER_MPH;

use crate::common::{fixture_spec, run};

fn problem(spec: CaseSpec) -> FitProblem {
    FitProblem::new(Case::try_from(spec).expect("valid case")).unwrap_or_else(|p| panic!("not fittable: {p}"))
}

/// A run-out case whose only evidence is the rest pose of a known run of `fixture` (vehicle
/// `vehicle`): the fit must find its speed and yaw rate.
fn rest_fit(fixture: &str, vehicle: &str, speed_guess: f64) -> CaseSpec {
    let truth = fixture_spec(fixture);
    let rest = run(truth.clone()).vehicles.remove(0).rest;
    let mut spec = truth;
    spec.motion[0].at_impact.speed_mps = speed_guess;
    spec.evidence = Some(
        serde_json::from_value(serde_json::json!({
            "rest": [{ "vehicle": vehicle, "position_m": rest.position_m, "heading_deg": rest.heading_deg }]
        }))
        .unwrap(),
    );
    spec.fit = Some(
        serde_json::from_value(serde_json::json!({
            "vary": [
                { "param": "speed_mps", "vehicle": vehicle, "min": 5.0, "max": 30.0 },
                { "param": "yaw_rate_dps", "vehicle": vehicle, "min": 0.0, "max": 600.0 }
            ],
            "seed": 3, "max_evaluations": 1500, "time_limit_s": 600
        }))
        .unwrap(),
    );
    spec
}

/// The braked-and-steered SUV (truth 15 m/s, 60 °/s).
fn skid_fit(speed_guess: f64) -> CaseSpec {
    rest_fit("braked_steered.json", "suv", speed_guess)
}

#[test]
fn run_out_fit_recovers_speed_and_yaw_rate() {
    // Truth: 15 m/s and 60 °/s (braked_steered.json). Rest pose only; tolerance 0.05 m/s, 0.5 °/s.
    let report = problem(skid_fit(8.0)).run(&mut ()).unwrap();
    let speed = report.params[0].value;
    let yaw = report.params[1].value;
    assert!((speed - 15.0).abs() < 0.05, "speed {speed}");
    assert!((yaw - 60.0).abs() < 0.5, "yaw rate {yaw}");
    assert!(report.error_percent < 0.05, "error {}", report.error_percent);
    // The near-optimal ranges contain the best values.
    for (range, p) in report.near_optimal.ranges.iter().zip(&report.params) {
        assert!(range.min <= p.value && p.value <= range.max);
    }
    assert_eq!(report.case.motion[0].at_impact.speed_mps, speed);
    assert!(!report.near_optimal.basins.is_empty());
}

fn normalised_json(report: &FitReport) -> String {
    let mut r = report.clone();
    r.elapsed_s = 0.0; // the one wall-clock field
    serde_json::to_string(&r).unwrap()
}

#[test]
fn same_seed_gives_identical_reports_on_one_and_two_threads() {
    let mut spec = rest_fit("spin_check.json", "car", 20.0);
    // No wall-clock stop: only a time limit may make two runs differ.
    spec.fit.as_mut().unwrap().time_limit_s = 3600.0;
    let p = problem(spec);
    let on = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| p.run(&mut ()).unwrap())
    };
    let (one, two) = (on(1), on(2));
    assert_ne!(one.stopped, Stopped::TimeLimit);
    assert!(one.stages[1].evaluations > 0, "the polish ran: {:?}", one.stages);
    assert_eq!(normalised_json(&one), normalised_json(&two));
}

/// A fit of the locked-wheel spin check that only a cancellation can stop early (no evaluation
/// limit in reach, no wall-clock limit in reach).
fn cancellable_problem() -> FitProblem {
    let mut spec = rest_fit("spin_check.json", "car", 20.0);
    let fit = spec.fit.as_mut().unwrap();
    fit.max_evaluations = 1_000_000;
    fit.time_limit_s = 3600.0;
    problem(spec)
}

/// Cancelling from a progress snapshot (`ControlFlow::Break` between two generations) stops the
/// fit before its next evaluation: the report counts exactly the evaluations of that snapshot,
/// the later stages spent none, and the best so far is reported. Deterministic: it counts
/// evaluations, not milliseconds (the latency is measured by `cargo bench --bench fit`).
#[test]
fn cancelling_from_a_snapshot_stops_before_the_next_evaluation() {
    let p = cancellable_problem();
    let mut cancelled_at: Option<u64> = None;
    let mut after: Vec<(Stage, u64)> = Vec::new();
    let mut progress = |s: &Snapshot| {
        if cancelled_at.is_some() {
            after.push((s.stage, s.evaluations));
            return ControlFlow::Break(());
        }
        if s.evaluations >= 200 {
            cancelled_at = Some(s.evaluations);
            return ControlFlow::Break(());
        }
        ControlFlow::Continue(())
    };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let report = pool.install(|| p.run(&mut progress).unwrap());
    let at = cancelled_at.expect("the fit reached 200 evaluations");
    assert_eq!(report.stopped, Stopped::Cancelled);
    assert!(report.error_percent.is_finite());
    assert_eq!(report.evaluations, at, "evaluations after the cancel: {:?}", report.stages);
    assert_eq!(report.stages[0].evaluations, at, "{:?}", report.stages);
    assert_eq!((report.stages[1].evaluations, report.stages[2].evaluations), (0, 0), "{:?}", report.stages);
    // After the cancel only the final snapshot came, with no evaluation added.
    assert_eq!(after, [(Stage::Done, at)]);
}

/// Cancels through [`Progress::cancel_requested`], which the search polls before every
/// evaluation: the flag is set by the `cancel_at`-th poll, as a `DELETE` arriving in the middle
/// of a generation sets the service's flag.
struct CancelAtPoll {
    cancel_at: u64,
    polls: AtomicU64,
    cancel: AtomicBool,
    snapshots: Vec<Snapshot>,
}

impl Progress for CancelAtPoll {
    fn report(&mut self, snapshot: &Snapshot) -> ControlFlow<()> {
        self.snapshots.push(snapshot.clone());
        ControlFlow::Continue(())
    }

    fn cancel_requested(&self) -> bool {
        if self.polls.fetch_add(1, Ordering::SeqCst) + 1 >= self.cancel_at {
            self.cancel.store(true, Ordering::SeqCst);
        }
        self.cancel.load(Ordering::SeqCst)
    }
}

/// A cancel flag set in the middle of a generation: no evaluation starts after it is seen (every
/// evaluation counted passed a poll that came before the flag), the generation in flight is
/// dropped, and the report keeps the best of the generations completed before it.
#[test]
fn a_cancel_flag_set_mid_generation_stops_before_the_next_evaluation() {
    let p = cancellable_problem();
    let population = p.settings().de.population as u64;
    // In the middle of the third generation.
    let cancel_at = 2 * population + population / 2;
    for threads in [1, 2] {
        let mut progress =
            CancelAtPoll { cancel_at, polls: AtomicU64::new(0), cancel: AtomicBool::new(false), snapshots: Vec::new() };
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let report = pool.install(|| p.run(&mut progress).unwrap());
        assert_eq!(report.stopped, Stopped::Cancelled, "{threads} thread(s)");
        assert!(report.error_percent.is_finite());
        // The polls before the flag each let one evaluation start; none started afterwards.
        let started = report.stages[0].evaluations;
        assert_eq!(started, cancel_at - 1, "{threads} thread(s): {:?}", report.stages);
        assert_eq!((report.stages[1].evaluations, report.stages[2].evaluations), (0, 0));
        // The report holds the two whole generations scored before the flag; the third, cut
        // short, is not archived.
        assert_eq!(report.evaluations, 2 * population, "{threads} thread(s)");
        let last = progress.snapshots.last().expect("a final snapshot");
        assert_eq!((last.stage, last.evaluations), (Stage::Done, started));
        assert!(
            progress.snapshots.iter().all(|s| s.evaluations <= started),
            "no evaluation after the flag: {:?}",
            progress.snapshots.iter().map(|s| s.evaluations).collect::<Vec<_>>()
        );
    }
}

#[test]
fn bad_fit_blocks_name_the_field() {
    let cases = [
        (serde_json::json!({ "vary": [] }), "/fit/vary"),
        (
            serde_json::json!({ "vary": [{ "param": "speed_mps", "vehicle": "suv", "min": 10.0, "max": 10.0 }] }),
            "/fit/vary/0/max",
        ),
        (
            serde_json::json!({ "vary": [{ "param": "speed_mps", "vehicle": "van", "min": 1.0, "max": 10.0 }] }),
            "/fit/vary/0/vehicle",
        ),
        (serde_json::json!({ "vary": [{ "param": "restitution", "min": 0.0, "max": 0.5 }] }), "/fit/vary/0/param"),
        (serde_json::json!({ "vary": [{ "param": "speed_mps", "min": 1.0, "max": 10.0 }] }), "/fit/vary/0/vehicle"),
    ];
    for (fit, pointer) in cases {
        let mut spec = skid_fit(10.0);
        spec.fit = Some(serde_json::from_value(fit).unwrap());
        let problems = Case::try_from(spec).expect_err("must be rejected");
        assert!(problems.0.iter().any(|p| p.pointer == pointer), "{pointer} not in {problems}");
    }
    // An unknown parameter name is a schema error naming the field.
    let mut v = serde_json::to_value(skid_fit(10.0)).unwrap();
    v["fit"]["vary"][0]["param"] = "speed_kmh".into();
    let err = crashfit::case::parse_case(&v.to_string()).unwrap_err().to_string();
    assert!(err.contains("/fit/vary/0/param"), "{err}");
}

/// A fit fixture with the wall-clock limit lifted, so the search stops for a deterministic reason.
fn paper_fit(fixture: &str) -> FitReport {
    let mut spec = fixture_spec(fixture);
    spec.fit.as_mut().unwrap().time_limit_s = 3600.0;
    let report = problem(spec).run(&mut ()).unwrap();
    assert_ne!(report.stopped, Stopped::TimeLimit);
    report
}

/// The paper's experiment (physics.md §10.2) with crashfit's own simulator: evidence from the
/// baseline with the E250's 360° steering ramp; speeds searched from 20–80 and 5–50 mph.
#[test]
fn paper_experiment_steering_free_recovers_speeds_and_beats_no_steering() {
    let truth = fixture_spec("flagship_tuned.json");
    let v_true: Vec<f64> = truth.motion.iter().map(|m| m.at_impact.speed_mps).collect();
    let free = paper_fit("fit_paper_steering_free.json");
    let none = paper_fit("fit_paper_no_steering.json");
    for (label, r) in [("(c) steering free", &free), ("(a) no steering", &none)] {
        println!(
            "fit {label}: error {:.3} %, speeds {:.2} / {:.2} mph, e {:.3}, mu {:.3}, {} evaluations, {:.1} s, {:?}",
            r.error_percent,
            r.params[0].value / MPS_PER_MPH,
            r.params[1].value / MPS_PER_MPH,
            r.params[2].value,
            r.params[3].value,
            r.evaluations,
            r.elapsed_s,
            r.stopped
        );
    }
    // Fit (c): both speeds within 0.5 mph, error below 0.5 %.
    for (i, v) in v_true.iter().enumerate() {
        let miss_mph = (free.params[i].value - v).abs() / MPS_PER_MPH;
        assert!(miss_mph < 0.5, "speed {i} off by {miss_mph} mph");
    }
    assert!(free.error_percent < 0.5, "fit (c) error {}", free.error_percent);
    // Fit (a) cannot reproduce the steered run-out: clearly higher error (at least 3× and +0.3 pp).
    assert!(
        none.error_percent > 3.0 * free.error_percent && none.error_percent > free.error_percent + 0.3,
        "no-steering error {} vs steering-free {}",
        none.error_percent,
        free.error_percent
    );
}

/// The global stage's early exit: with a threshold the objective may stop after the first
/// vehicle's run-out, and what it returns is then a lower bound on the full error (never above
/// it), and exactly the full error whenever the threshold is not exceeded. The early exit needs
/// independent run-outs (secondary impacts off); with the joint run-out every error is exact.
#[test]
fn early_exit_returns_a_lower_bound_and_exact_errors_below_the_threshold() {
    {
        // With secondary impacts the vehicles run out together: no early exit, the error is exact.
        let mut spec = fixture_spec("fit_paper_steering_free.json");
        spec.simulation.secondary_impacts = true;
        let p = problem(spec);
        let search = crashfit::fit::search_settings(&p.case);
        let objective = crashfit::fit::Objective { base: &p.case, space: &p.space, evidence: &p.evidence, search };
        let x = vec![0.5; p.space.dim()];
        assert_eq!(objective.error_percent_above(&x, 0.0), objective.error_percent(&x), "joint: exact");
    }
    let mut independent = fixture_spec("fit_paper_steering_free.json");
    independent.simulation.secondary_impacts = false;
    let p = problem(independent);
    let search = crashfit::fit::search_settings(&p.case);
    let objective = crashfit::fit::Objective { base: &p.case, space: &p.space, evidence: &p.evidence, search };
    let d = p.space.dim();
    let mut cut_short = 0;
    for k in 0..12 {
        let x: Vec<f64> = (0..d).map(|j| ((k * 7 + j * 3) % 11) as f64 / 10.0).collect();
        let full = objective.error_percent(&x);
        let bound = objective.error_percent_above(&x, 0.0);
        assert!(bound <= full, "bound {bound} above the full error {full} at {x:?}");
        assert!(bound > 0.0);
        if bound < full {
            cut_short += 1;
        }
        assert_eq!(objective.error_percent_above(&x, full + 1.0), full, "below the threshold the error is exact");
    }
    assert!(cut_short > 0, "the second run-out was never skipped");
}

/// A `fit.vary` bound of an impulse ratio that the collision model cannot take is refused up
/// front, naming the bound: the secondary ratio under Brach is a fraction of the critical ratio
/// ([0, 1]), a Kudlich–Slibar ratio (primary or secondary) a friction bound ([0, 5]), an obstacle's
/// ratio Kudlich–Slibar's whatever the collision model.
#[test]
fn vary_bounds_of_impulse_ratios_follow_the_collision_model() {
    let check = |fixture: &str, brach: bool, entry: serde_json::Value, pointer: Option<&str>| {
        let mut v = serde_json::to_value(fixture_spec(fixture)).unwrap();
        if brach {
            v["collision"]["model"] = "brach".into();
            v["collision"]["impulse_ratio"] = 0.3.into();
        }
        v["fit"] = serde_json::json!({ "vary": [entry] });
        let spec = crashfit::case::parse_case(&v.to_string()).expect("parses");
        let problems = match Case::try_from(spec) {
            Ok(_) => Vec::new(),
            Err(p) => p.0.into_iter().filter(|p| p.pointer.starts_with("/fit/vary/0/")).collect(),
        };
        match pointer {
            Some(pointer) => assert!(problems.iter().any(|p| p.pointer == pointer), "{pointer} not in {problems:?}"),
            None => assert!(problems.is_empty(), "{entry}: {problems:?}"),
        }
    };
    let secondary = |max: f64| serde_json::json!({ "param": "secondary_impulse_ratio", "min": 0.0, "max": max });
    check("flagship.json", true, secondary(1.5), Some("/fit/vary/0/max"));
    check("flagship.json", true, secondary(1.0), None);
    check("flagship.json", false, secondary(1.5), None);
    check("flagship.json", false, secondary(5.5), Some("/fit/vary/0/max"));
    let primary = serde_json::json!({ "param": "impulse_ratio", "min": -0.2, "max": 0.8 });
    check("flagship.json", false, primary.clone(), Some("/fit/vary/0/min"));
    check("flagship.json", true, primary, None);
    let obstacle = |max: f64| serde_json::json!({ "param": "obstacle_impulse_ratio", "obstacle": "barrier", "min": 0.0, "max": max });
    check("barrier_and_pole.json", false, obstacle(6.0), Some("/fit/vary/0/max"));
    check("barrier_and_pole.json", false, obstacle(2.0), None);
}
