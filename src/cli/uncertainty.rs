//! `crashfit uncertainty CASE.json [--csv] [--plot OUT.svg]`.

use std::path::Path;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

use super::{fail, read_input, EXIT_INTERNAL, EXIT_INVALID};
use crate::case::{parse_case, Case, CaseError};
use crate::uncertainty::report::summary_text;
use crate::uncertainty::{Phase, UncertaintyProblem, UncertaintySnapshot};

/// Run `crashfit uncertainty`: the `crashfit.uncertainty/1` JSON (or with `csv` the thinned sample
/// table) on stdout, the SVG plot written to `plot` when given, and the text summary on stderr.
/// Exit 0 on success (also when the diagnostics are not met: the report says so), 1 for an
/// invalid case, 2 for an internal failure (serialising, drawing or writing the plot).
pub fn run(path: &Path, csv: bool, plot: Option<&Path>) -> ExitCode {
    let text = match read_input(path) {
        Ok(t) => t,
        Err(e) => return fail(EXIT_INVALID, &e),
    };
    let problem = match parse_case(&text)
        .and_then(|spec| Case::try_from(spec).map_err(CaseError::Invalid))
        .and_then(|case| UncertaintyProblem::new(case).map_err(CaseError::Invalid))
    {
        Ok(p) => p,
        Err(e) => return fail(EXIT_INVALID, &e.to_string()),
    };
    let cancel = AtomicBool::new(false);
    let report = if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        let bar = indicatif::ProgressBar::new(problem.spec.max_evaluations);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} evaluations, {elapsed} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        let mut progress = |s: &UncertaintySnapshot| {
            bar.set_position(s.evaluations);
            bar.set_message(match s.phase {
                Phase::Fit => "fitting".to_string(),
                _ => format!("sampling: step {}, acceptance {:.2}", s.steps, s.acceptance_rate),
            });
            std::ops::ControlFlow::Continue(())
        };
        let r = problem.run(&mut progress, &cancel);
        bar.finish_and_clear();
        r
    } else {
        problem.run(&mut |_: &UncertaintySnapshot| std::ops::ControlFlow::Continue(()), &cancel)
    };
    let report = match report {
        Ok(r) => r,
        Err(e) => return fail(EXIT_INTERNAL, &e.to_string()),
    };
    eprint!("{}", summary_text(&report));
    if let Some(out) = plot {
        let svg = match crate::uncertainty::plot::render_svg(&report) {
            Ok(svg) => svg,
            Err(e) => return fail(EXIT_INTERNAL, &format!("cannot draw the plot: {e}")),
        };
        if let Err(e) = std::fs::write(out, svg) {
            return fail(EXIT_INTERNAL, &format!("cannot write {}: {e}", out.display()));
        }
    }
    if csv {
        print!("{}", report.samples.to_csv());
        return ExitCode::SUCCESS;
    }
    match serde_json::to_string_pretty(&report) {
        Ok(json) => {
            println!("{json}");
            ExitCode::SUCCESS
        }
        Err(e) => fail(EXIT_INTERNAL, &format!("cannot serialise the report: {e}")),
    }
}
