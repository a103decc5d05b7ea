//! Calibration of the posterior (`cargo run --release --example calibration`): synthetic
//! collisions of varied geometry, vehicles, brake and steering patterns, road friction drawn
//! uniformly within ±7 % of the value the case states and survey noise of σ 0.15 m per coordinate
//! and 1.5° in heading ([`crashfit::uncertainty::calibration`]). Each submitted case goes through
//! the same run as `crashfit uncertainty`; the table says how often the nominal 90 % speed interval
//! holds the true speed.
//!
//! `CRASHFIT_CALIBRATION_CASES` (default 40) and `CRASHFIT_CALIBRATION_SEED` (default 2026)
//! choose the suite. One line per case on stderr, the summary table (Markdown) on stdout.

use std::ops::ControlFlow;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use crashfit::case::Case;
use crashfit::uncertainty::calibration::{
    calibration_case, friction_range, wilson_interval, FRICTION_HALF_WIDTH, NOMINAL_FRICTION,
};
use crashfit::uncertainty::diagnostics::quantile;
use crashfit::uncertainty::{RunoutCheck, UncertaintyProblem, UncertaintySnapshot};
use crashfit::units::mps_to_mph;

fn env_or<T: std::str::FromStr>(key: &str, default: T) -> T {
    std::env::var(key).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    quantile(&v, 0.5)
}

/// The suite's running totals.
#[derive(Default)]
struct Tally {
    covered: usize,
    speeds: usize,
    covered_met: usize,
    speeds_met: usize,
    /// Speeds of the cases whose truth has a secondary impact, and how many were covered.
    covered_secondary: usize,
    speeds_secondary: usize,
    widths: Vec<f64>,
    errors: Vec<f64>,
    friction_shifts: Vec<f64>,
    noise_sds: Vec<f64>,
    walls: Vec<f64>,
    evals_per_s: Vec<f64>,
    /// Per case, the largest rest-pose distance at the truth between the sampler's run-outs and
    /// the case's own, m.
    runout_gaps: Vec<f64>,
    /// Truths whose friction lies in the outer 5 % of its prior on either side (10 % expected):
    /// with friction the main uncertainty, both of such a case's speeds tend to fall outside.
    friction_tails: usize,
    failing: Vec<String>,
}

impl Tally {
    /// The summary table (Markdown) of the cases run so far.
    fn render(&self, seed: u64, total_s: f64) -> String {
        let share = |k: usize, n: usize| {
            let (lo, hi) = wilson_interval(k, n);
            format!(
                "{k}/{n} = {:.1} % (Wilson 95 %: {:.1}–{:.1} %)",
                100.0 * k as f64 / n.max(1) as f64,
                100.0 * lo,
                100.0 * hi
            )
        };
        let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
        let mut out = String::new();
        out.push_str("| quantity | value |\n|---|---|\n");
        out.push_str(&format!("| cases (seed {seed}) | {} |\n", self.walls.len()));
        out.push_str(&format!("| speeds | {} |\n", self.speeds));
        out.push_str(&format!(
            "| coverage of the 90 % interval, every case | {} |\n",
            share(self.covered, self.speeds)
        ));
        out.push_str(&format!(
            "| coverage of the 90 % interval, cases meeting the diagnostics | {} |\n",
            share(self.covered_met, self.speeds_met)
        ));
        out.push_str(&format!(
            "| coverage of the 90 % interval, cases whose truth has a secondary impact | {} |\n",
            share(self.covered_secondary, self.speeds_secondary)
        ));
        out.push_str(&format!("| median interval width | {:.2} mph |\n", median(self.widths.clone())));
        out.push_str(&format!("| median abs(median − truth) | {:.2} mph |\n", median(self.errors.clone())));
        out.push_str(&format!(
            "| median speed shift of a 7 % friction change | {:.2} mph |\n",
            median(self.friction_shifts.clone())
        ));
        out.push_str(&format!(
            "| median speed sd at fixed friction (pose noise) | {:.2} mph |\n",
            median(self.noise_sds.clone())
        ));
        out.push_str(&format!(
            "| wall time per case, median (max) | {:.1} s ({:.1} s) |\n",
            median(self.walls.clone()),
            self.walls.iter().copied().fold(0.0, f64::max)
        ));
        out.push_str(&format!(
            "| sampler evaluations per second, median | {:.0} |\n",
            median(self.evals_per_s.clone())
        ));
        out.push_str(&format!(
            "| rest poses at the truth, sampler's run-outs against the case's, median (max) | {:.3} m ({:.3} m) |\n",
            median(self.runout_gaps.clone()),
            self.runout_gaps.iter().copied().fold(0.0, f64::max)
        ));
        out.push_str(&format!(
            "| truths whose friction lies in the outer 5 % of its prior on either side (10 % expected) | {} of {} |\n",
            self.friction_tails,
            self.walls.len()
        ));
        out.push_str(&format!("| cases failing the diagnostics | {} |\n", self.failing.len()));
        out.push_str(&format!("| total wall time | {total_s:.0} s (load average: {}) |\n", load.trim()));
        for f in &self.failing {
            out.push_str(&format!("\nfailing: {f}"));
        }
        out.push('\n');
        out
    }
}

fn main() {
    let cases: u64 = env_or("CRASHFIT_CALIBRATION_CASES", 40);
    let seed: u64 = env_or("CRASHFIT_CALIBRATION_SEED", 2026);
    let mut tally = Tally::default();
    let started = Instant::now();
    for index in 0..cases {
        let Some(c) = calibration_case(seed, index) else {
            eprintln!("case {index}: no usable truth drawn");
            continue;
        };
        let case = Case::try_from(c.submitted.clone()).expect("generated case is valid");
        let problem = UncertaintyProblem::new(case).expect("generated case is ready to sample");
        let posterior = problem.posterior();
        let at_truth = |settings| posterior.rest_poses(&c.true_theta, settings);
        let gap = RunoutCheck::compare(
            0.0,
            at_truth(&posterior.settings).as_deref(),
            at_truth(&problem.fit.case.settings).as_deref(),
        );
        tally.runout_gaps.push(gap.rest_distance_m);
        let (lo, hi) = friction_range();
        let friction_rank = (c.true_friction - lo) / (hi - lo);
        tally.friction_tails += usize::from(!(0.05..=0.95).contains(&friction_rank));
        let t0 = Instant::now();
        let report = problem
            .run(&mut |_: &UncertaintySnapshot| ControlFlow::Continue(()), &AtomicBool::new(false))
            .expect("the run completes");
        let wall = t0.elapsed().as_secs_f64();
        tally.walls.push(wall);
        tally.evals_per_s.push(report.evaluations_per_second);
        if !report.diagnostics.met {
            tally.failing.push(format!("case {index}: {}", report.diagnostics.unmet.join("; ")));
        }
        // Columns: speed v1, speed v2, restitution, impulse ratio, friction, log posterior.
        let friction_col = report.samples.columns.iter().position(|c| c == "friction").expect("friction sampled");
        let mut line = format!(
            "case {index} ({:.1} s, µ {:.3}, {} secondary impact(s) in the truth): ",
            wall, c.true_friction, c.true_secondary_impacts
        );
        for (v, truth) in c.true_speeds_mps.iter().enumerate() {
            let p = &report.params[v];
            let hit = p.low <= *truth && *truth <= p.high;
            tally.speeds += 1;
            tally.covered += usize::from(hit);
            if report.diagnostics.met {
                tally.speeds_met += 1;
                tally.covered_met += usize::from(hit);
            }
            if c.true_secondary_impacts > 0 {
                tally.speeds_secondary += 1;
                tally.covered_secondary += usize::from(hit);
            }
            tally.widths.push(mps_to_mph(p.high - p.low));
            tally.errors.push(mps_to_mph((p.median - truth).abs()));
            // Linear read of the sample: dv/dµ·(7 % of µ) and the spread left at fixed µ.
            let rows = &report.samples.rows;
            let n = rows.len() as f64;
            let (mv, mf) =
                (rows.iter().map(|r| r[v]).sum::<f64>() / n, rows.iter().map(|r| r[friction_col]).sum::<f64>() / n);
            let cov = rows.iter().map(|r| (r[v] - mv) * (r[friction_col] - mf)).sum::<f64>() / n;
            let var_f = rows.iter().map(|r| (r[friction_col] - mf).powi(2)).sum::<f64>() / n;
            let var_v = rows.iter().map(|r| (r[v] - mv).powi(2)).sum::<f64>() / n;
            let slope = if var_f > 0.0 { cov / var_f } else { 0.0 };
            tally.friction_shifts.push(mps_to_mph(slope.abs() * FRICTION_HALF_WIDTH * NOMINAL_FRICTION));
            tally.noise_sds.push(mps_to_mph((var_v - slope * slope * var_f).max(0.0).sqrt()));
            line.push_str(&format!(
                "v{} truth {:.2} mph, median {:.2}, 90% [{:.2}, {:.2}] {}; ",
                v + 1,
                mps_to_mph(*truth),
                mps_to_mph(p.median),
                mps_to_mph(p.low),
                mps_to_mph(p.high),
                if hit { "hit" } else { "MISS" }
            ));
        }
        line.push_str(&format!(
            "R-hat {:.3}, ESS {:.0}, acc {:.2}, {} evals, {:?}, run-outs at the truth {:.3} m apart — {}",
            report.diagnostics.max_rhat,
            report.diagnostics.smallest_ess,
            report.diagnostics.acceptance_rate,
            report.evaluations,
            report.stopped,
            gap.rest_distance_m,
            c.name
        ));
        eprintln!("{line}");
        if let Ok(path) = std::env::var("CRASHFIT_CALIBRATION_TABLE") {
            let _ = std::fs::write(path, tally.render(seed, started.elapsed().as_secs_f64()));
        }
    }
    print!("{}", tally.render(seed, started.elapsed().as_secs_f64()));
}
