//! The `crashfit` binary: parses the command line and hands over to [`crashfit::cli::run`].

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    crashfit::cli::run(crashfit::cli::Cli::parse())
}
