//! A bounded load run against a `crashfit serve` on loopback: `/v1/simulate` throughput and latency
//! percentiles at several concurrency levels, then (optionally) many small fits and the server's
//! resident memory.
//!
//! ```text
//! cargo run --release -- serve --addr 127.0.0.1:18080 --data-dir /tmp/crashfit-load &
//! cargo run --release --example load -- --addr 127.0.0.1:18080 --pid $! --fits 1000
//! ```
//!
//! Every phase is bounded in count (`--requests`, `--fits`) and time (`--max-seconds`), and only
//! loopback addresses are accepted.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Parser;

/// Load-test a local crashfit server.
#[derive(Debug, Parser)]
struct Args {
    /// Server address (loopback only).
    #[arg(long, default_value = "127.0.0.1:18080")]
    addr: SocketAddr,
    /// Concurrency levels for /v1/simulate.
    #[arg(long, value_delimiter = ',', default_value = "1,8,64")]
    concurrency: Vec<usize>,
    /// Requests per concurrency level.
    #[arg(long, default_value_t = 500)]
    requests: usize,
    /// Case file for /v1/simulate.
    #[arg(long, default_value = "fixtures/flagship.json")]
    case: std::path::PathBuf,
    /// Small fits to run after the simulations (0: none).
    #[arg(long, default_value_t = 0)]
    fits: usize,
    /// Fits in flight at once (keep it within the server's workers + queue).
    #[arg(long, default_value_t = 4)]
    fit_concurrency: usize,
    /// Server process id, to report its resident memory (VmRSS).
    #[arg(long)]
    pid: Option<u32>,
    /// Upper bound on each phase's duration, s.
    #[arg(long, default_value_t = 120)]
    max_seconds: u64,
}

fn rss_kib(pid: Option<u32>) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{}/status", pid?)).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// A cheap fit: the rest pose of `braked_steered.json` as evidence, two parameters, 10 evaluations.
fn small_fit() -> String {
    let text = std::fs::read_to_string("fixtures/braked_steered.json").expect("run from the repository root");
    let mut case: serde_json::Value = serde_json::from_str(&text).unwrap();
    case["simulation"]["time_step_s"] = 0.002.into();
    let result = crashfit::case::simulate_case_json(&case.to_string()).expect("fixture simulates");
    let rest = &result.vehicles[0].rest;
    case["motion"][0]["at_impact"]["speed_mps"] = 20.0.into();
    case["evidence"] = serde_json::json!({
        "rest": [{ "vehicle": "suv", "position_m": rest.position_m, "heading_deg": rest.heading_deg }]
    });
    case["fit"] = serde_json::json!({
        "vary": [
            { "param": "speed_mps", "vehicle": "suv", "min": 5.0, "max": 30.0 },
            { "param": "yaw_rate_dps", "vehicle": "suv", "min": 0.0, "max": 120.0 }
        ],
        "seed": 3, "max_evaluations": 10
    });
    case.to_string()
}

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    if !args.addr.ip().is_loopback() {
        return Err("only loopback addresses are load-tested".into());
    }
    let base = format!("http://{}", args.addr);
    let client = reqwest::Client::builder().pool_max_idle_per_host(256).build()?;
    let body = Arc::new(std::fs::read_to_string(&args.case)?);
    let limit = Duration::from_secs(args.max_seconds);
    let (requests, fits) = (args.requests, args.fits);
    println!("server RSS at start: {:?} KiB", rss_kib(args.pid));

    println!("| clients | requests | errors | throughput (req/s) | p50 (ms) | p99 (ms) |");
    println!("|---|---|---|---|---|---|");
    for &clients in &args.concurrency {
        let next = Arc::new(AtomicUsize::new(0));
        let started = Instant::now();
        let mut tasks = Vec::new();
        for _ in 0..clients.max(1) {
            let (client, body, next, url) = (client.clone(), body.clone(), next.clone(), format!("{base}/v1/simulate"));
            tasks.push(tokio::spawn(async move {
                let mut latencies = Vec::new();
                let mut errors = 0usize;
                while next.fetch_add(1, Ordering::Relaxed) < requests && started.elapsed() < limit {
                    let t = Instant::now();
                    let ok = match client
                        .post(&url)
                        .header("content-type", "application/json")
                        .body(body.as_bytes().to_vec())
                        .send()
                        .await
                    {
                        Ok(res) => res.status().is_success() && res.bytes().await.is_ok(),
                        Err(_) => false,
                    };
                    if ok {
                        latencies.push(t.elapsed());
                    } else {
                        errors += 1;
                    }
                }
                (latencies, errors)
            }));
        }
        let (mut all, mut errors) = (Vec::new(), 0);
        for t in tasks {
            let (l, e) = t.await?;
            all.extend(l);
            errors += e;
        }
        let wall = started.elapsed();
        all.sort();
        if all.is_empty() {
            println!("| {clients} | 0 | {errors} | - | - | - |");
            continue;
        }
        println!(
            "| {clients} | {} | {errors} | {:.0} | {:.1} | {:.1} |",
            all.len(),
            all.len() as f64 / wall.as_secs_f64(),
            percentile(&all, 0.50).as_secs_f64() * 1e3,
            percentile(&all, 0.99).as_secs_f64() * 1e3,
        );
    }
    println!("server RSS after the simulations: {:?} KiB", rss_kib(args.pid));

    if args.fits > 0 {
        let fit = Arc::new(small_fit());
        let next = Arc::new(AtomicUsize::new(0));
        let started = Instant::now();
        let mut tasks = Vec::new();
        for _ in 0..args.fit_concurrency.max(1) {
            let (client, fit, next) = (client.clone(), fit.clone(), next.clone());
            let url = format!("{base}/v1/fits?wait=true");
            tasks.push(tokio::spawn(async move {
                let (mut done, mut other) = (0usize, 0usize);
                while next.fetch_add(1, Ordering::Relaxed) < fits && started.elapsed() < limit {
                    let res =
                        client.post(&url).header("content-type", "application/json").body(fit.to_string()).send().await;
                    match res {
                        Ok(r) if r.status() == 200 => {
                            let _ = r.bytes().await;
                            done += 1;
                        }
                        Ok(r) if r.status() == 503 => {
                            other += 1;
                            tokio::time::sleep(Duration::from_millis(100)).await;
                        }
                        _ => other += 1,
                    }
                }
                (done, other)
            }));
        }
        let (mut done, mut other) = (0, 0);
        for t in tasks {
            let (d, o) = t.await?;
            done += d;
            other += o;
        }
        println!(
            "{done} fits done ({other} refused or failed) in {:.1} s; server RSS after them: {:?} KiB",
            started.elapsed().as_secs_f64(),
            rss_kib(args.pid)
        );
    }
    Ok(())
}
