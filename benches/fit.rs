//! The paper's fit (c) end to end: wall time, evaluations, evaluations per second, and the
//! speed-up from one worker thread to two (issue 4's measure).
//!
//! `cargo bench --bench fit` (three fits per thread count, best wall time reported: each takes
//! seconds, so this is a timed run rather than a criterion sample). `CRASHFIT_BENCH_FIXTURE` picks
//! another fit case.

use std::time::Instant;

use crashfit::case::{parse_case, Case};
use crashfit::fit::FitProblem;
use crashfit::units::MPS_PER_MPH;

/// Runs per thread count.
const RUNS: usize = 3;

fn main() {
    let name = std::env::var("CRASHFIT_BENCH_FIXTURE").unwrap_or_else(|_| "fit_paper_steering_free.json".into());
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures").join(&name);
    let text = std::fs::read_to_string(&path).expect("fixture");
    let case = Case::try_from(parse_case(&text).expect("parse")).expect("valid case");
    let problem = FitProblem::new(case).expect("fittable");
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
