//! The `crashfit` command line: a thin shell over the library.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::case::{parse_case, simulate_case, validate_spec, Case, CaseError};
use crate::fit::FitProblem;
use crate::validate::Problems;

/// crashfit: traffic-collision reconstruction.
#[derive(Debug, Parser)]
#[command(name = "crashfit", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Simulate a case and print its `crashfit.result/1` JSON on stdout.
    Simulate {
        /// Path to a `crashfit.case/1` JSON file (`-` for stdin).
        case: PathBuf,
    },
    /// Fit a case to its evidence and print the `crashfit.fit/1` report on stdout (progress bar on
    /// stderr when it is a terminal).
    Fit {
        /// Path to a `crashfit.case/1` JSON file with `evidence` and `fit` blocks (`-` for stdin).
        case: PathBuf,
    },
    /// Validate a case and list every problem found (exit 1 if any).
    Check {
        /// Path to a `crashfit.case/1` JSON file (`-` for stdin).
        case: PathBuf,
    },
}

/// Exit code for invalid input.
pub const EXIT_INVALID: u8 = 1;
/// Exit code for an internal failure.
pub const EXIT_INTERNAL: u8 = 2;

fn read_input(path: &PathBuf) -> Result<String, String> {
    if path.as_os_str() == "-" {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut std::io::stdin(), &mut s).map_err(|e| format!("cannot read stdin: {e}"))?;
        Ok(s)
    } else {
        std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))
    }
}

/// Run a parsed command line; returns the process exit code.
pub fn run(cli: Cli) -> ExitCode {
    match cli.command {
        Command::Simulate { case } => {
            let text = match read_input(&case) {
                Ok(t) => t,
                Err(e) => return fail(EXIT_INVALID, &e),
            };
            let result = parse_case(&text)
                .and_then(|spec| Case::try_from(spec).map_err(CaseError::Invalid))
                .and_then(|case| simulate_case(&case));
            match result {
                Ok(result) => match serde_json::to_string_pretty(&result) {
                    Ok(json) => {
                        println!("{json}");
                        ExitCode::SUCCESS
                    }
                    Err(e) => fail(EXIT_INTERNAL, &format!("cannot serialise the result: {e}")),
                },
                Err(e @ CaseError::Numeric { .. }) => fail(EXIT_INTERNAL, &e.to_string()),
                Err(e) => fail(EXIT_INVALID, &e.to_string()),
            }
        }
        Command::Fit { case } => {
            let text = match read_input(&case) {
                Ok(t) => t,
                Err(e) => return fail(EXIT_INVALID, &e),
            };
            let problem = match parse_case(&text)
                .and_then(|spec| Case::try_from(spec).map_err(CaseError::Invalid))
                .and_then(|case| FitProblem::new(case).map_err(CaseError::Invalid))
            {
                Ok(p) => p,
                Err(e) => return fail(EXIT_INVALID, &e.to_string()),
            };
            let report = if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
                let bar = indicatif::ProgressBar::new_spinner();
                bar.set_style(
                    indicatif::ProgressStyle::with_template("{spinner} {elapsed} {msg}")
                        .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
                );
                let mut progress = |s: &crate::fit::Snapshot| {
                    bar.set_message(format!(
                        "{:?}: {} evaluations, best error {:.3} %",
                        s.stage, s.evaluations, s.best_error_percent
                    ));
                    bar.tick();
                    std::ops::ControlFlow::Continue(())
                };
                let report = problem.run(&mut progress);
                bar.finish_and_clear();
                report
            } else {
                problem.run(&mut ())
            };
            match report.map(|r| serde_json::to_string_pretty(&r)) {
                Ok(Ok(json)) => {
                    println!("{json}");
                    ExitCode::SUCCESS
                }
                Ok(Err(e)) => fail(EXIT_INTERNAL, &format!("cannot serialise the report: {e}")),
                Err(e) => fail(EXIT_INTERNAL, &e.to_string()),
            }
        }
        Command::Check { case } => {
            let text = match read_input(&case) {
                Ok(t) => t,
                Err(e) => return fail(EXIT_INVALID, &e),
            };
            let spec = match parse_case(&text) {
                Ok(spec) => spec,
                Err(e) => return fail(EXIT_INVALID, &e.to_string()),
            };
            let mut problems = Problems::default();
            validate_spec(&spec, &mut problems);
            if problems.is_empty() {
                println!("ok: {} vehicle(s), no problems found", spec.vehicles.len());
                ExitCode::SUCCESS
            } else {
                for p in &problems.0 {
                    println!("{p}");
                }
                eprintln!("{} problem(s) found", problems.0.len());
                ExitCode::from(EXIT_INVALID)
            }
        }
    }
}

fn fail(code: u8, message: &str) -> ExitCode {
    eprintln!("error: {message}");
    ExitCode::from(code)
}
