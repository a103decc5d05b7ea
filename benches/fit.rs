//! The paper's fit (c) end to end: wall time, evaluations, evaluations per second, and the
//! speed-up from one worker thread to two (issue 4's measure); then the cancellation latency, the
//! time from a cancel request to the fit's report (what `tests/it/fit.rs` checks by counting
//! evaluations instead of milliseconds).
//!
//! `cargo bench --bench fit` runs both groups; `cargo bench --bench fit -- fit` or `-- cancel` one
//! of them. The fit runs three times per thread count and the best wall time is reported (each
//! takes seconds, so this is a timed run rather than a criterion sample). `CRASHFIT_BENCH_FIXTURE`
//! picks another fit case.

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use crashfit::case::{parse_case, Case};
use crashfit::fit::{FitProblem, Progress, SearchSettings, Snapshot, Stopped};
use crashfit::units::MPS_PER_MPH;

/// Runs per thread count.
const RUNS: usize = 3;
/// Cancellations measured per way of cancelling.
const CANCEL_RUNS: usize = 5;
/// The cancel request comes once this many evaluations have been made.
const CANCEL_AFTER: u64 = 200;

fn main() {
    let name = std::env::var("CRASHFIT_BENCH_FIXTURE").unwrap_or_else(|_| "fit_paper_steering_free.json".into());
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(&name);
    let text = std::fs::read_to_string(&path).expect("fixture");
    let case = Case::try_from(parse_case(&text).expect("parse")).expect("valid case");
    let problem = FitProblem::new(case).expect("fittable");
    // `cargo bench` passes `--bench`; any other argument picks groups by name.
    let groups: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let wanted = |group: &str| groups.is_empty() || groups.iter().any(|g| group.contains(g.as_str()));
    if wanted("fit") {
        fit_timing(&name, &problem);
    }
    if wanted("cancel") {
        cancel_latency(&name, &problem);
    }
}

fn fit_timing(name: &str, problem: &FitProblem) {
    // A generous wall limit so both runs stop for the same reason and do the same work.
    let mut settings = problem.settings();
    settings.time_limit_s = 3600.0;
    println!("fit of {name}");
    let mut walls = Vec::new();
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool");
        // Best of three: the machine is shared, and the least disturbed run is the figure to
        // compare (every run does the same evaluations, as the deterministic report shows).
        let mut wall = f64::INFINITY;
        let mut report = None;
        for _ in 0..RUNS {
            let started = Instant::now();
            let r = pool.install(|| problem.run_with(&settings, &mut ())).expect("fit");
            wall = wall.min(started.elapsed().as_secs_f64());
            report = Some(r);
        }
        let report = report.expect("at least one run");
        walls.push(wall);
        let speeds: Vec<String> = report
            .params
            .iter()
            .filter(|p| p.param == "speed_mps")
            .map(|p| format!("{:.2} mph", p.value / MPS_PER_MPH))
            .collect();
        println!(
            "threads {threads}: wall {wall:.2} s (best of {RUNS}), {} evaluations, {:.0} evaluations/s, error {:.3} %, speeds {}, stopped {:?}",
            report.evaluations,
            report.evaluations as f64 / wall,
            report.error_percent,
            speeds.join(" / "),
            report.stopped,
        );
    }
    println!("speed-up 1 -> 2 threads: {:.2}x", walls[0] / walls[1]);
}

/// Cancels through a snapshot (`ControlFlow::Break` between generations) or through the flag the
/// search polls before every evaluation, once `CANCEL_AFTER` evaluations are made, and notes when.
struct TimedCancel {
    through_flag: bool,
    polls: AtomicU64,
    requested: Mutex<Option<Instant>>,
}

impl TimedCancel {
    fn request(&self) {
        self.requested.lock().expect("lock").get_or_insert_with(Instant::now);
    }
}

impl Progress for TimedCancel {
    fn report(&mut self, snapshot: &Snapshot) -> ControlFlow<()> {
        if !self.through_flag && snapshot.evaluations >= CANCEL_AFTER {
            self.request();
            return ControlFlow::Break(());
        }
        ControlFlow::Continue(())
    }

    fn cancel_requested(&self) -> bool {
        if !self.through_flag {
            return false;
        }
        if self.polls.fetch_add(1, Ordering::Relaxed) + 1 >= CANCEL_AFTER {
            self.request();
            return true;
        }
        false
    }
}

/// Time from the cancel request to the report (the evaluations in flight, then the report's
/// simulation of the best case with the case's own settings), on two threads.
fn cancel_latency(name: &str, problem: &FitProblem) {
    let mut settings: SearchSettings = problem.settings();
    settings.time_limit_s = 3600.0;
    settings.max_evaluations = 10_000_000;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("thread pool");
    println!("cancellation of {name} after {CANCEL_AFTER} evaluations, 2 threads");
    for (label, through_flag) in [("from a snapshot (between generations)", false), ("through the polled flag", true)] {
        let mut latencies: Vec<Duration> = (0..CANCEL_RUNS)
            .map(|_| {
                let mut progress = TimedCancel { through_flag, polls: AtomicU64::new(0), requested: Mutex::new(None) };
                let report = pool.install(|| problem.run_with(&settings, &mut progress)).expect("fit");
                let returned = Instant::now();
                assert_eq!(report.stopped, Stopped::Cancelled, "the fit ended before the cancel");
                let requested = progress.requested.into_inner().expect("lock").expect("a cancel request");
                returned - requested
            })
            .collect();
        latencies.sort();
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        println!(
            "cancel {label}: report {:.1} ms after the request (best of {CANCEL_RUNS}; median {:.1} ms, worst {:.1} ms)",
            ms(latencies[0]),
            ms(latencies[CANCEL_RUNS / 2]),
            ms(latencies[CANCEL_RUNS - 1]),
        );
    }
}
