//! `crashfit analyze FILE.json`: answer a `crashfit.analysis/1` document on stdout.

use std::path::Path;
use std::process::ExitCode;

use crate::cli::{EXIT_INTERNAL, EXIT_INVALID};

/// Read `path` (`-`: stdin), fail with `EXIT_INVALID` when it cannot be read.
pub(crate) fn read_input(path: &Path) -> Result<String, String> {
    if path.as_os_str() == "-" {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut std::io::stdin(), &mut s).map_err(|e| format!("cannot read stdin: {e}"))?;
        Ok(s)
    } else {
        std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))
    }
}

/// Print `error: message` on stderr and return `code`.
pub(crate) fn fail(code: u8, message: &str) -> ExitCode {
    eprintln!("error: {message}");
    ExitCode::from(code)
}

/// Run `crashfit analyze`: 0 with the answer on stdout, 1 for invalid input (every problem named
/// by its JSON pointer), 2 for an internal failure.
pub fn run(path: &Path) -> ExitCode {
    let text = match read_input(path) {
        Ok(t) => t,
        Err(e) => return fail(EXIT_INVALID, &e),
    };
    match crate::analysis::analyze_json(&text) {
        Ok(answer) => match serde_json::to_string_pretty(&answer) {
            Ok(json) => crate::cli_output::emit_line(&json),
            Err(e) => fail(EXIT_INTERNAL, &format!("cannot serialise the answer: {e}")),
        },
        Err(problems) => fail(EXIT_INVALID, &format!("invalid analysis:\n{problems}")),
    }
}
