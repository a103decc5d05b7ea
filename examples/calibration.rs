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
use crashfit::uncertainty::calibration::{calibration_case, wilson_interval, FRICTION_HALF_WIDTH, NOMINAL_FRICTION};
use crashfit::uncertainty::diagnostics::quantile;
use crashfit::uncertainty::{UncertaintyProblem, UncertaintySnapshot};
use crashfit::units::mps_to_mph;

fn env_or<T: std::str::FromStr>(key: &str, default: T) -> T {
    std::env::var(key).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    quantile(&v, 0.5)
}

fn main() {
    let cases: u64 = env_or("CRASHFIT_CALIBRATION_CASES", 40);
    let seed: u64 = env_or("CRASHFIT_CALIBRATION_SEED", 2026);
    let (mut covered, mut speeds) = (0usize, 0usize);
    let (mut widths, mut errors, mut walls) = (Vec::new(), Vec::new(), Vec::new());
    let (mut friction_shifts, mut noise_sds) = (Vec::new(), Vec::new());
    let (mut failing, mut evals_per_s) = (Vec::new(), Vec::new());
    let started = Instant::now();
    for index in 0..cases {
        let Some(c) = calibration_case(seed, index) else {
            eprintln!("case {index}: no usable truth drawn");
            continue;
        };
        let case = Case::try_from(c.submitted.clone()).expect("generated case is valid");
        let problem = UncertaintyProblem::new(case).expect("generated case is ready to sample");
        let t0 = Instant::now();
        let report = problem
            .run(&mut |_: &UncertaintySnapshot| ControlFlow::Continue(()), &AtomicBool::new(false))
            .expect("the run completes");
        let wall = t0.elapsed().as_secs_f64();
        walls.push(wall);
        evals_per_s.push(report.evaluations_per_second);
        if !report.diagnostics.met {
            failing.push(format!("case {index}: {}", report.diagnostics.unmet.join("; ")));
        }
        // Columns: speed v1, speed v2, restitution, impulse ratio, friction, log posterior.
        let friction_col = report.samples.columns.iter().position(|c| c == "friction").expect("friction sampled");
        let mut line = format!("case {index} ({:.1} s, µ {:.3}): ", wall, c.true_friction);
        for (v, truth) in c.true_speeds_mps.iter().enumerate() {
            let p = &report.params[v];
            let hit = p.low <= *truth && *truth <= p.high;
            speeds += 1;
            covered += usize::from(hit);
            widths.push(mps_to_mph(p.high - p.low));
            errors.push(mps_to_mph((p.median - truth).abs()));
            // Linear read of the sample: dv/dµ·(7 % of µ) and the spread left at fixed µ.
            let rows = &report.samples.rows;
            let n = rows.len() as f64;
            let (mv, mf) =
                (rows.iter().map(|r| r[v]).sum::<f64>() / n, rows.iter().map(|r| r[friction_col]).sum::<f64>() / n);
            let cov = rows.iter().map(|r| (r[v] - mv) * (r[friction_col] - mf)).sum::<f64>() / n;
            let var_f = rows.iter().map(|r| (r[friction_col] - mf).powi(2)).sum::<f64>() / n;
            let var_v = rows.iter().map(|r| (r[v] - mv).powi(2)).sum::<f64>() / n;
            let slope = if var_f > 0.0 { cov / var_f } else { 0.0 };
            friction_shifts.push(mps_to_mph(slope.abs() * FRICTION_HALF_WIDTH * NOMINAL_FRICTION));
            noise_sds.push(mps_to_mph((var_v - slope * slope * var_f).max(0.0).sqrt()));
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
            "R-hat {:.3}, ESS {:.0}, acc {:.2}, {} evals, {:?} — {}",
            report.diagnostics.max_rhat,
            report.diagnostics.smallest_ess,
            report.diagnostics.acceptance_rate,
            report.evaluations,
            report.stopped,
            c.name
        ));
        eprintln!("{line}");
    }
    let (lo, hi) = wilson_interval(covered, speeds);
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("| quantity | value |");
    println!("|---|---|");
    println!("| cases (seed {seed}) | {} |", walls.len());
    println!("| speeds | {speeds} |");
    println!(
        "| coverage of the 90 % interval | {covered}/{speeds} = {:.1} % (Wilson 95 %: {:.1}–{:.1} %) |",
        100.0 * covered as f64 / speeds.max(1) as f64,
        100.0 * lo,
        100.0 * hi
    );
    println!("| median interval width | {:.2} mph |", median(widths));
    println!("| median abs(median − truth) | {:.2} mph |", median(errors));
    println!("| median speed shift of a 7 % friction change | {:.2} mph |", median(friction_shifts));
    println!("| median speed sd at fixed friction (pose noise) | {:.2} mph |", median(noise_sds));
    println!(
        "| wall time per case, median (max) | {:.1} s ({:.1} s) |",
        median(walls.clone()),
        walls.iter().copied().fold(0.0, f64::max)
    );
    println!("| sampler evaluations per second, median | {:.0} |", median(evals_per_s));
    println!("| cases failing the diagnostics | {} |", failing.len());
    println!(
        "| total wall time | {:.0} s (load average at the end: {}) |",
        started.elapsed().as_secs_f64(),
        load.trim()
    );
    for f in &failing {
        println!("\nfailing: {f}");
    }
}
