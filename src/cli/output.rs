//! The command line's one way of writing a result to stdout.
//!
//! `println!` panics when stdout is a pipe whose reader has gone (`crashfit simulate case.json |
//! head -c 80`: "failed printing to stdout: Broken pipe", exit 101). [`emit`] writes through the
//! locked handle instead and treats a closed pipe as the reader's choice to stop: the command
//! ends quietly with exit code 0, as `head` asked for no more. Any other write error is reported
//! on stderr with exit code 2 (an internal failure).

use std::io::Write;
use std::process::ExitCode;

/// Write `text` to stdout and flush: [`ExitCode::SUCCESS`] when it was written or the reader had
/// closed the pipe, 2 (with a message on stderr) for any other failure.
pub fn emit(text: &str) -> ExitCode {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: cannot write to stdout: {e}");
            ExitCode::from(2)
        }
    }
}

/// [`emit`] with a newline after `text`.
pub fn emit_line(text: &str) -> ExitCode {
    emit(&format!("{text}\n"))
}
