//! `crashfit study STUDY.json [--csv] [--plot OUT.svg]`.

use std::path::Path;
use std::process::ExitCode;

use super::{fail, read_input, EXIT_INTERNAL, EXIT_INVALID};
use crate::fit::Snapshot;
use crate::study::{parse_study, render_svg, Study, StudyLimits};

/// Run `crashfit study`: the `crashfit.study_result/1` JSON (or with `csv` the table) on stdout,
/// the SVG plot written to `plot` when given, and a one-line timing summary on stderr. Exit 0 on
/// success, 1 for an invalid study (every problem named by its JSON pointer), 2 for an internal
/// failure (serialising, drawing or writing the plot).
pub fn run(path: &Path, csv: bool, plot: Option<&Path>) -> ExitCode {
    let text = match read_input(path) {
        Ok(t) => t,
        Err(e) => return fail(EXIT_INVALID, &e),
    };
    let study = match parse_study(&text).and_then(|spec| Study::new(spec, &StudyLimits::default())) {
        Ok(s) => s,
        Err(problems) => return fail(EXIT_INVALID, &format!("invalid study:\n{problems}")),
    };
    let total = study.run_count() as u64;
    let result = if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        let bar = indicatif::ProgressBar::new(total);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} runs, {elapsed} (eta {eta})")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        let mut progress = |s: &Snapshot| {
            bar.set_position(s.evaluations);
            std::ops::ControlFlow::Continue(())
        };
        let r = study.run(&mut progress);
        bar.finish_and_clear();
        r
    } else {
        study.run(&mut ())
    };
    eprintln!(
        "study: {} of {} runs in {:.2} s ({:.0} runs/s, {} thread(s)), {} failed",
        result.completed,
        result.runs,
        result.elapsed_s,
        result.runs_per_s,
        rayon::current_num_threads(),
        result.failures.len()
    );
    if let Some(t) = &result.trend {
        eprintln!("trend {} on {}: coefficients {:?}, R² {:.4}", t.y, t.x, t.coefficients, t.r_squared);
    }
    if let Some(out) = plot {
        let svg = match render_svg(&result) {
            Ok(svg) => svg,
            Err(e) => return fail(EXIT_INTERNAL, &format!("cannot draw the plot: {e}")),
        };
        if let Err(e) = std::fs::write(out, svg) {
            return fail(EXIT_INTERNAL, &format!("cannot write {}: {e}", out.display()));
        }
    }
    if csv {
        return crate::cli::output::emit(&result.to_csv());
    }
    match serde_json::to_string_pretty(&result) {
        Ok(json) => crate::cli::output::emit_line(&json),
        Err(e) => fail(EXIT_INTERNAL, &format!("cannot serialise the result: {e}")),
    }
}
