//! `crashfit analyze FILE.json`: answer a `crashfit.analysis/1` document on stdout.

use std::path::Path;
use std::process::ExitCode;

use super::{fail, read_input, EXIT_INTERNAL, EXIT_INVALID};

/// Run `crashfit analyze`: 0 with the answer on stdout, 1 for invalid input (every problem named
/// by its JSON pointer), 2 for an internal failure.
pub fn run(path: &Path) -> ExitCode {
    let text = match read_input(path) {
        Ok(t) => t,
        Err(e) => return fail(EXIT_INVALID, &e),
    };
    match crate::analysis::analyze_json(&text) {
        Ok(answer) => match serde_json::to_string_pretty(&answer) {
            Ok(json) => crate::cli::output::emit_line(&json),
            Err(e) => fail(EXIT_INTERNAL, &format!("cannot serialise the answer: {e}")),
        },
        Err(problems) => fail(EXIT_INVALID, &format!("invalid analysis:\n{problems}")),
    }
}
