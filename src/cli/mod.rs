//! The `crashfit` command line (feature `cli`): a thin shell over the library. Everything that
//! only a terminal needs lives here: reading files, exit codes and progress bars.

mod analysis;
pub mod output;
mod study;
mod uncertainty;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::case::{case_from_json, check_collision, simulate_case, CaseError};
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
// Parsed once per process: the size of `Serve`'s options does not matter.
#[allow(clippy::large_enum_variant)]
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
    /// Sample the posterior of a fit (its `fit.vary` parameters and the `uncertainty` block's
    /// inputs) and print the `crashfit.uncertainty/1` report (or, with `--csv`, the thinned
    /// sample table) on stdout and a text summary on stderr (progress bar when a terminal).
    Uncertainty {
        /// Path to a `crashfit.case/1` JSON file with `evidence` and `fit` blocks (`-` for stdin).
        case: PathBuf,
        /// Print the thinned sample table as CSV instead of the JSON report.
        #[arg(long)]
        csv: bool,
        /// Also draw the per-parameter histograms (median and interval marked) and the
        /// speed–speed scatter into this SVG file.
        #[arg(long)]
        plot: Option<PathBuf>,
    },
    /// Validate a case and list every problem found (exit 1 if any).
    Check {
        /// Path to a `crashfit.case/1` JSON file (`-` for stdin).
        case: PathBuf,
    },
    /// Evaluate the paper's equations (1)–(5) on a `crashfit.analysis/1` document (`drag_factor`
    /// or `segment_speeds`) and print `crashfit.analysis_result/1` JSON on stdout.
    Analyze {
        /// Path to a `crashfit.analysis/1` JSON file (`-` for stdin).
        file: PathBuf,
    },
    /// Run a sensitivity study (`crashfit.study/1`: grid, Monte Carlo or evidence uncertainty) and
    /// print `crashfit.study_result/1` JSON (or the CSV table) on stdout.
    Study {
        /// Path to a `crashfit.study/1` JSON file (`-` for stdin).
        file: PathBuf,
        /// Print the table as CSV instead of the JSON result.
        #[arg(long)]
        csv: bool,
        /// Also draw the study's plot into this SVG file.
        #[arg(long, value_name = "OUT.svg")]
        plot: Option<PathBuf>,
    },
    /// Run the HTTP service (`/v1/simulate`, `/v1/fits`, `/docs`, ...) until SIGTERM or SIGINT.
    #[cfg(feature = "service")]
    Serve(ServeArgs),
    /// Run queued jobs from a shared PostgreSQL job store, with no HTTP listener (scale the
    /// compute apart from the API), until SIGTERM or SIGINT.
    #[cfg(feature = "service")]
    Worker(WorkerArgs),
    /// Print the HTTP service's OpenAPI document on stdout (`api/openapi.json`).
    #[cfg(feature = "service")]
    Openapi,
    /// Exit 0 when a `crashfit serve` at `--addr` answers `GET /healthz` with 200 (for container
    /// health checks, where no HTTP client is installed).
    #[cfg(feature = "service")]
    Healthcheck {
        /// Address of the server.
        #[arg(long, default_value = "127.0.0.1:8080")]
        addr: std::net::SocketAddr,
    },
}

/// Options of `crashfit serve`; the limits' defaults are [`crate::service::Limits::default`].
#[cfg(feature = "service")]
#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// Address to listen on. Loopback by default; `0.0.0.0:8080` exposes the service.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub addr: std::net::SocketAddr,
    /// Directory of the SQLite job store (created if missing); unused with --database-url.
    #[arg(long, default_value = "./crashfit-data")]
    pub data_dir: PathBuf,
    /// Keep the jobs in this PostgreSQL database (`postgres://user:password@host:port/db`)
    /// instead of SQLite in --data-dir. Migrations are applied at startup; several servers and
    /// `crashfit worker`s may share the database, and any of them runs any queued job. Never
    /// logged with its password.
    #[arg(long, env = "CRASHFIT_DATABASE_URL", hide_env_values = true)]
    pub database_url: Option<crate::store::DatabaseUrl>,
    /// Lease of a running job on PostgreSQL, s: a job whose process dies is re-queued for another
    /// worker this long after the last renewal.
    #[arg(long, default_value_t = crate::service::DEFAULT_LEASE.as_secs_f64())]
    pub lease_s: f64,
    /// Starts a job gets on PostgreSQL before an expired lease ends it `failed`.
    #[arg(long, default_value_t = crate::store::DEFAULT_MAX_ATTEMPTS)]
    pub max_attempts: u32,
    /// Log format (stderr; filter with RUST_LOG, default `info`).
    #[arg(long, value_enum, default_value_t = crate::service::LogFormat::Human)]
    pub log_format: crate::service::LogFormat,
    /// Allow this one origin (e.g. `https://crashfit.example`) cross-origin access. CORS is off
    /// when absent.
    #[arg(long)]
    pub cors_origin: Option<String>,
    /// Require `Authorization: Bearer <TOKEN>` on every /v1 route; /healthz, /metrics,
    /// /openapi.json, /docs and the web page (/, /web/*) stay open.
    #[arg(long, env = "CRASHFIT_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Jobs (fits, studies and uncertainty runs) running at once [default: the number of cores];
    /// 0 runs none (an API-only instance in front of `crashfit worker`s on PostgreSQL).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Jobs that may wait for a worker before POST /v1/fits or /v1/studies answers 503.
    #[arg(long, default_value_t = crate::service::Limits::default().queue_capacity)]
    pub queue: usize,
    /// Largest request body, bytes (413 above).
    #[arg(long, default_value_t = crate::service::Limits::default().max_body_bytes)]
    pub max_body_bytes: usize,
    /// Cap on a fit's `fit.time_limit_s`, s (422 above).
    #[arg(long, default_value_t = crate::service::Limits::default().max_fit_time_s)]
    pub max_fit_time_s: f64,
    /// Cap on a fit's `fit.max_evaluations` (422 above).
    #[arg(long, default_value_t = crate::service::Limits::default().max_fit_evaluations)]
    pub max_fit_evaluations: u64,
    /// Cap on `simulation.max_time_s`, s (422 above).
    #[arg(long, default_value_t = crate::service::Limits::default().max_simulation_time_s)]
    pub max_simulation_time_s: f64,
    /// Largest answer of `POST /v1/simulate`, bytes (a larger result is a 422), and largest
    /// stored result of a fit or a study (a larger one fails the job).
    #[arg(long, default_value_t = crate::service::Limits::default().max_response_bytes)]
    pub max_response_bytes: usize,
    /// Longest `POST /v1/fits?wait=true` waits for the fit before answering 202, s.
    #[arg(long, default_value_t = crate::service::Limits::default().wait_timeout.as_secs_f64())]
    pub wait_timeout_s: f64,
    /// Cap on the runs of a grid or Monte Carlo study (422 above).
    #[arg(long, default_value_t = crate::service::Limits::default().max_study_runs)]
    pub max_study_runs: u64,
    /// Cap on the refits of an evidence-uncertainty study (422 above).
    #[arg(long, default_value_t = crate::service::Limits::default().max_study_refits)]
    pub max_study_refits: u64,
    /// Longest a study runs, s; it then ends with `stopped: time_limit` and the runs finished.
    #[arg(long, default_value_t = crate::service::Limits::default().max_study_time.as_secs_f64())]
    pub max_study_time_s: f64,
    /// Cap on an uncertainty run's `uncertainty.time_limit_s`, s (422 above).
    #[arg(long, default_value_t = crate::service::Limits::default().max_uncertainty_time_s)]
    pub max_uncertainty_time_s: f64,
    /// Cap on an uncertainty run's `uncertainty.max_evaluations` (422 above).
    #[arg(long, default_value_t = crate::service::Limits::default().max_uncertainty_evaluations)]
    pub max_uncertainty_evaluations: u64,
    /// Also answer these host names (comma-separated; port ignored). Without a token only loopback
    /// names (localhost, 127.0.0.0/8, `[::1]`) and these are answered.
    #[arg(long = "allowed-host", env = "CRASHFIT_ALLOWED_HOSTS", value_delimiter = ',')]
    pub allowed_hosts: Vec<String>,
    /// Threads of each running job's own pool [default: the number of cores].
    #[arg(long)]
    pub job_threads: Option<usize>,
    /// Time a connection has to deliver a complete request head, s.
    #[arg(long, default_value_t = crate::service::Limits::default().header_read_timeout.as_secs_f64())]
    pub header_read_timeout_s: f64,
    /// Time a kept-alive connection may wait for its next request, s.
    #[arg(long, default_value_t = crate::service::Limits::default().keep_alive_timeout.as_secs_f64())]
    pub keep_alive_timeout_s: f64,
    /// Time a request body has to arrive, s (408 after).
    #[arg(long, default_value_t = crate::service::Limits::default().body_read_timeout.as_secs_f64())]
    pub body_read_timeout_s: f64,
    /// Connections open at once; beyond, new ones get 503 and are closed.
    #[arg(long, default_value_t = crate::service::Limits::default().max_connections)]
    pub max_connections: usize,
}

#[cfg(feature = "service")]
impl ServeArgs {
    /// The service configuration these options describe.
    pub fn config(&self) -> Result<crate::service::Config, String> {
        let mut config = crate::service::Config::new(&self.data_dir);
        config.database_url = self.database_url.clone();
        let l = &mut config.limits;
        if let Some(w) = self.workers {
            if w == 0 && self.database_url.is_none() {
                return Err("--workers 0 needs --database-url: with SQLite no other process runs the jobs".into());
            }
            l.workers = w;
        }
        l.queue_capacity = self.queue;
        l.max_body_bytes = self.max_body_bytes;
        l.max_fit_time_s = self.max_fit_time_s;
        l.max_fit_evaluations = self.max_fit_evaluations;
        l.max_simulation_time_s = self.max_simulation_time_s;
        l.max_response_bytes = self.max_response_bytes;
        l.wait_timeout = std::time::Duration::try_from_secs_f64(self.wait_timeout_s)
            .map_err(|_| "--wait-timeout-s must be a non-negative number of seconds".to_string())?;
        l.max_study_runs = self.max_study_runs;
        l.max_study_refits = self.max_study_refits;
        l.max_study_time = std::time::Duration::try_from_secs_f64(self.max_study_time_s)
            .map_err(|_| "--max-study-time-s must be a non-negative number of seconds".to_string())?;
        l.max_uncertainty_time_s = self.max_uncertainty_time_s;
        l.max_uncertainty_evaluations = self.max_uncertainty_evaluations;
        crate::service::apply_serve_limits(
            l,
            self.job_threads,
            [
                ("--header-read-timeout-s", self.header_read_timeout_s),
                ("--keep-alive-timeout-s", self.keep_alive_timeout_s),
                ("--body-read-timeout-s", self.body_read_timeout_s),
            ],
            self.max_connections,
        )?;
        config.allowed_hosts = self.allowed_hosts.clone();
        if self.token.as_deref() == Some("") {
            return Err("the token (--token / CRASHFIT_TOKEN) is empty".into());
        }
        config.token = self.token.clone();
        config.cors_origin = self.cors_origin.clone();
        config.lease = lease(self.lease_s)?;
        config.max_attempts = attempts(self.max_attempts)?;
        Ok(config)
    }
}

#[cfg(feature = "service")]
fn lease(seconds: f64) -> Result<std::time::Duration, String> {
    std::time::Duration::try_from_secs_f64(seconds)
        .ok()
        .filter(|d| *d >= std::time::Duration::from_millis(500))
        .ok_or_else(|| "--lease-s must be at least 0.5 s".to_string())
}

#[cfg(feature = "service")]
fn attempts(n: u32) -> Result<u32, String> {
    if n == 0 {
        return Err("--max-attempts must be at least 1".into());
    }
    Ok(n)
}

/// Options of `crashfit worker`: the store, the workers and their threads. The job limits are the
/// defaults of `crashfit serve` ([`crate::service::Limits::default`]); a claimed job is validated
/// against them again before it runs.
#[cfg(feature = "service")]
#[derive(Debug, clap::Args)]
pub struct WorkerArgs {
    /// The shared PostgreSQL job store (`postgres://user:password@host:port/db`). Never logged
    /// with its password.
    #[arg(long, env = "CRASHFIT_DATABASE_URL", hide_env_values = true)]
    pub database_url: crate::store::DatabaseUrl,
    /// Jobs running at once [default: the number of cores].
    #[arg(long)]
    pub workers: Option<usize>,
    /// Threads of each running job's own pool [default: the number of cores].
    #[arg(long)]
    pub job_threads: Option<usize>,
    /// Lease of a running job, s (as `crashfit serve --lease-s`).
    #[arg(long, default_value_t = crate::service::DEFAULT_LEASE.as_secs_f64())]
    pub lease_s: f64,
    /// Starts a job gets before an expired lease ends it `failed`.
    #[arg(long, default_value_t = crate::store::DEFAULT_MAX_ATTEMPTS)]
    pub max_attempts: u32,
    /// Log format (stderr; filter with RUST_LOG, default `info`).
    #[arg(long, value_enum, default_value_t = crate::service::LogFormat::Human)]
    pub log_format: crate::service::LogFormat,
}

#[cfg(feature = "service")]
impl WorkerArgs {
    /// The service configuration these options describe.
    pub fn config(&self) -> Result<crate::service::Config, String> {
        let mut config = crate::service::Config::new("./crashfit-data");
        config.database_url = Some(self.database_url.clone());
        if let Some(w) = self.workers {
            if w == 0 {
                return Err("--workers must be at least 1".into());
            }
            config.limits.workers = w;
        }
        if let Some(n) = self.job_threads {
            if n == 0 {
                return Err("--job-threads must be at least 1".into());
            }
            config.limits.job_threads = n;
        }
        config.lease = lease(self.lease_s)?;
        config.max_attempts = attempts(self.max_attempts)?;
        Ok(config)
    }
}

/// Exit code for invalid input.
pub const EXIT_INVALID: u8 = 1;
/// Exit code for an internal failure.
pub const EXIT_INTERNAL: u8 = 2;

/// The text of `path` (`-`: stdin), or why it cannot be read.
pub(crate) fn read_input(path: &Path) -> Result<String, String> {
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
            let result = case_from_json(&text).map_err(CaseError::Invalid).and_then(|case| simulate_case(&case));
            match result {
                Ok(result) => match serde_json::to_string_pretty(&result) {
                    Ok(json) => crate::cli::output::emit_line(&json),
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
            let problem = match case_from_json(&text).and_then(FitProblem::new).map_err(CaseError::Invalid) {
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
                Ok(Ok(json)) => crate::cli::output::emit_line(&json),
                Ok(Err(e)) => fail(EXIT_INTERNAL, &format!("cannot serialise the report: {e}")),
                Err(e) => fail(EXIT_INTERNAL, &e.to_string()),
            }
        }
        #[cfg(feature = "service")]
        Command::Serve(args) => {
            crate::service::init_tracing(args.log_format);
            let config = match args.config() {
                Ok(c) => c,
                Err(e) => return fail(EXIT_INVALID, &e),
            };
            match crate::service::run(args.addr, config) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => fail(EXIT_INTERNAL, &crate::service::error::cause_chain(&e)),
            }
        }
        #[cfg(feature = "service")]
        Command::Worker(args) => {
            crate::service::init_tracing(args.log_format);
            let config = match args.config() {
                Ok(c) => c,
                Err(e) => return fail(EXIT_INVALID, &e),
            };
            match crate::service::run_worker(config) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => fail(EXIT_INTERNAL, &crate::service::error::cause_chain(&e)),
            }
        }
        #[cfg(feature = "service")]
        Command::Openapi => crate::cli::output::emit(&crate::service::openapi_json()),
        #[cfg(feature = "service")]
        Command::Healthcheck { addr } => match crate::service::healthcheck(addr, std::time::Duration::from_secs(3)) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => fail(EXIT_INVALID, &e),
        },
        Command::Uncertainty { case, csv, plot } => uncertainty::run(&case, csv, plot.as_deref()),
        Command::Analyze { file } => analysis::run(&file),
        Command::Study { file, csv, plot } => study::run(&file, csv, plot.as_deref()),
        Command::Check { case } => {
            let text = match read_input(&case) {
                Ok(t) => t,
                Err(e) => return fail(EXIT_INVALID, &e),
            };
            // Every check `simulate` makes before it runs the vehicles out: the schema (all unknown
            // keys with the value problems of the rest), the values, and the collision.
            let (vehicles, problems) = match case_from_json(&text) {
                Ok(case) => {
                    let mut problems = Problems::default();
                    check_collision(&case, &mut problems);
                    (case.spec.vehicles.len(), problems)
                }
                Err(problems) => (0, problems),
            };
            if problems.is_empty() {
                crate::cli::output::emit_line(&format!("ok: {vehicles} vehicle(s), no problems found"))
            } else {
                let lines: String = problems.0.iter().map(|p| format!("{p}\n")).collect();
                let _ = crate::cli::output::emit(&lines);
                eprintln!("{} problem(s) found", problems.0.len());
                ExitCode::from(EXIT_INVALID)
            }
        }
    }
}

/// Print `error: message` on stderr and return `code`.
pub(crate) fn fail(code: u8, message: &str) -> ExitCode {
    eprintln!("error: {message}");
    ExitCode::from(code)
}
