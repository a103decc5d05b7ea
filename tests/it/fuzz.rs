//! A seeded mutation fuzzer over every shipped fixture: each mutant goes to the endpoint that
//! takes its document, and every answer must be a success or a client error that names where the
//! problem is (a JSON pointer for a 422, a line and column for a 400); never a 5xx, never a panic.
//! Bounded by its mutant count, not by time. `CRASHFIT_FUZZ_SEED` and `CRASHFIT_FUZZ_SCALE`
//! (a multiplier of the counts) replay or widen a run.

use std::fmt::Write as _;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use axum::Router;
use crashfit::service::app;
use serde_json::{json, Map, Value};

use crate::common::{fixture_text, SplitMix64};
use crate::service::{config, send, state, TempDir};

/// A step from a value to one of its children.
#[derive(Clone, Debug)]
enum Step {
    Key(String),
    Index(usize),
}

/// Every path in `value` (the root included).
fn paths(value: &Value) -> Vec<Vec<Step>> {
    fn walk(v: &Value, at: &mut Vec<Step>, out: &mut Vec<Vec<Step>>) {
        out.push(at.clone());
        match v {
            Value::Object(o) => {
                for (k, child) in o {
                    at.push(Step::Key(k.clone()));
                    walk(child, at, out);
                    at.pop();
                }
            }
            Value::Array(a) => {
                for (i, child) in a.iter().enumerate() {
                    at.push(Step::Index(i));
                    walk(child, at, out);
                    at.pop();
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk(value, &mut Vec::new(), &mut out);
    out
}

fn at_mut<'a>(value: &'a mut Value, path: &[Step]) -> Option<&'a mut Value> {
    path.iter().try_fold(value, |v, step| match step {
        Step::Key(k) => v.get_mut(k.as_str()),
        Step::Index(i) => v.get_mut(*i),
    })
}

/// Numbers at and beyond the edges of every range.
const EXTREMES: [f64; 14] =
    [0.0, -0.0, -1.0, 1e-9, 5e-324, 1e-308, 1e308, -1e308, 1e15, 9.007_199_254_740_993e15, 0.5, 2.0, 1e6, -1e6];
/// Strings a careless parser might take for numbers.
const NUMBER_LIKE: [&str; 7] = ["NaN", "Infinity", "-Infinity", "1e999", "", "0x10", "1,5"];

/// Raw text the writer emits as is (JSON a [`Value`] cannot hold).
const RAW: &str = "\u{0}raw:";

/// One mutation of `doc`; returns text-level extras: a duplicated key at a path, trailing text.
fn mutate(doc: &mut Value, rng: &mut SplitMix64, extras: &mut Extras) {
    let all = paths(doc);
    let path = rng.pick(&all).clone();
    let replacement = match rng.below(10) {
        0 => Some(match rng.below(6) {
            0 => json!("text"),
            1 => json!(true),
            2 => Value::Null,
            3 => json!([]),
            4 => json!({}),
            _ => json!(1),
        }),
        1 => {
            // Delete the node from its parent.
            if let Some((last, parent)) = path.split_last() {
                match (at_mut(doc, parent), last) {
                    (Some(Value::Object(o)), Step::Key(k)) => {
                        o.remove(k);
                    }
                    (Some(Value::Array(a)), Step::Index(i)) if *i < a.len() => {
                        a.remove(*i);
                    }
                    _ => {}
                }
            }
            None
        }
        2 | 3 => Some(json!(*rng.pick(&EXTREMES))),
        4 => Some(json!(*rng.pick(&NUMBER_LIKE))),
        5 => {
            // A long array of copies (of the node, or of a number), within the body cap.
            let len = [2, 10, 1_000, 20_000][rng.below(4)];
            let node = at_mut(doc, &path).cloned().unwrap_or(Value::Null);
            let item = if node.to_string().len() * len < 400_000 { node } else { json!(1.0) };
            Some(Value::Array(vec![item; len]))
        }
        6 => {
            extras.duplicate = Some(path.clone());
            None
        }
        7 => {
            if let Some(Value::Object(o)) = at_mut(doc, &path) {
                o.insert(format!("unknown_{}", rng.below(100)), json!(rng.below(3)));
            }
            None
        }
        8 => Some(Value::String(format!("{RAW}{}", rng.pick(&["1e999", "-1e400", "1E+9999", "123456789e99999"])))),
        _ => {
            if rng.below(4) == 0 {
                extras.trailing = Some(rng.pick(&[" x", "}", ",", " {}", "\u{0}"]).to_string());
            }
            Some(json!(rng.below(1000) as f64 * 0.37 - 100.0))
        }
    };
    if let Some(r) = replacement {
        if let Some(slot) = at_mut(doc, &path) {
            *slot = r;
        }
    }
}

#[derive(Default)]
struct Extras {
    duplicate: Option<Vec<Step>>,
    trailing: Option<String>,
}

/// JSON text of `v`, with the first key of the object at `duplicate` written twice (the second
/// time with another value) and raw strings emitted unquoted.
fn write(v: &Value, at: &mut Vec<String>, duplicate: Option<&[String]>, out: &mut String) {
    match v {
        Value::String(s) if s.starts_with(RAW) => out.push_str(&s[RAW.len()..]),
        Value::Object(o) => {
            out.push('{');
            let twice = duplicate == Some(at.as_slice());
            for (n, (k, child)) in o.iter().enumerate() {
                if n > 0 {
                    out.push(',');
                }
                if n == 0 && twice {
                    write!(out, "{}:0,", Value::String(k.clone())).unwrap();
                }
                write!(out, "{}:", Value::String(k.clone())).unwrap();
                at.push(k.clone());
                write(child, at, duplicate, out);
                at.pop();
            }
            out.push('}');
        }
        Value::Array(a) => {
            out.push('[');
            for (i, child) in a.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                at.push(i.to_string());
                write(child, at, duplicate, out);
                at.pop();
            }
            out.push(']');
        }
        other => out.push_str(&other.to_string()),
    }
}

fn text_of(doc: &Value, extras: &Extras) -> String {
    let duplicate: Option<Vec<String>> = extras.duplicate.as_ref().map(|p| {
        p.iter()
            .map(|s| match s {
                Step::Key(k) => k.clone(),
                Step::Index(i) => i.to_string(),
            })
            .collect()
    });
    let mut out = String::new();
    write(doc, &mut Vec::new(), duplicate.as_deref(), &mut out);
    if let Some(t) = &extras.trailing {
        out.push_str(t);
    }
    out
}

/// What the fuzzer saw, for the summary line.
#[derive(Debug, Default)]
struct Tally {
    ok: usize,
    syntax: usize,
    invalid: usize,
}

/// Check one answer; `Err` describes a failure.
async fn check_answer(app: &Router, path: &str, text: &str, tally: &mut Tally) -> Result<(), String> {
    let req = Request::builder()
        .method("POST")
        .uri(path)
        .header("content-type", "application/json")
        .header("host", "localhost")
        .body(Body::from(text.to_string()))
        .unwrap();
    let answer = send(app, req).await;
    let status = answer.status;
    let body = String::from_utf8_lossy(&answer.body);
    let short = || text.chars().take(300).collect::<String>();
    if status.is_server_error() {
        return Err(format!("{path}: {status} {body} for {}", short()));
    }
    match status {
        StatusCode::OK => tally.ok += 1,
        StatusCode::ACCEPTED => {
            tally.ok += 1;
            // Cancel the job at once so that the queue never fills and no CPU is spent on it.
            let id = answer.json()["id"].as_str().unwrap().to_string();
            let req = Request::builder()
                .method("DELETE")
                .uri(format!("{path}/{id}"))
                .header("host", "localhost")
                .body(Body::empty())
                .unwrap();
            let cancel = send(app, req).await;
            if cancel.status.is_server_error() {
                return Err(format!("DELETE {path}/{id}: {}", cancel.status));
            }
        }
        StatusCode::BAD_REQUEST => {
            let p = answer.json();
            if !(p["line"].as_u64().is_some_and(|l| l >= 1) && p["column"].as_u64().is_some()) {
                return Err(format!("{path}: 400 without a position: {body} for {}", short()));
            }
            tally.syntax += 1;
        }
        StatusCode::UNPROCESSABLE_ENTITY => {
            let p = answer.json();
            let errors = p["errors"].as_array().cloned().unwrap_or_default();
            if errors.is_empty() {
                return Err(format!("{path}: 422 without problems: {body}"));
            }
            for e in &errors {
                let pointer = e["pointer"].as_str().unwrap_or("");
                let detail = e["detail"].as_str().unwrap_or("");
                if !pointer.starts_with('/') || detail.is_empty() {
                    return Err(format!("{path}: a problem without a pointer or detail: {e} for {}", short()));
                }
            }
            tally.invalid += 1;
        }
        s if s.is_client_error() => {
            // 413 only above the body cap, which the mutants stay under.
            return Err(format!("{path}: unexpected {s}: {body}"));
        }
        s => return Err(format!("{path}: unexpected {s}")),
    }
    Ok(())
}

fn seed() -> u64 {
    std::env::var("CRASHFIT_FUZZ_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0x0C2A_5F17)
}

fn scale() -> usize {
    std::env::var("CRASHFIT_FUZZ_SCALE").ok().and_then(|s| s.parse().ok()).unwrap_or(1)
}

/// Every shipped fixture with the endpoint that takes it and the mutants it gets.
fn targets() -> Vec<(&'static str, Value, usize)> {
    let mut out = Vec::new();
    let doc = |name: &str| -> Value { serde_json::from_str(&fixture_text(name)).unwrap() };
    for name in crate::common::case_fixture_names() {
        let case = doc(&name);
        out.push(("/v1/simulate", case.clone(), 300));
        if case.get("fit").is_some() {
            out.push(("/v1/fits", case, 120));
        }
    }
    for name in
        ["studies/figure16.json", "studies/figure3.json", "studies/figure4.json", "studies/flagship_monte_carlo.json"]
    {
        out.push(("/v1/studies", doc(name), 150));
    }
    for (name, member, path) in [
        ("analysis/spin_check_drag_factor.json", "drag_factor", "/v1/analysis/drag-factor"),
        ("analysis/spin_check_segment_speeds.json", "segment_speeds", "/v1/analysis/segment-speeds"),
    ] {
        out.push((path, doc(name)[member].clone(), 500));
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutants_of_every_fixture_get_a_client_error_naming_a_field_and_never_a_5xx() {
    let dir = TempDir::new("fuzz");
    let mut config = config(&dir);
    config.limits.workers = 1;
    let app = app(state(config));
    let mut rng = SplitMix64(seed());
    let mut tally = Tally::default();
    let mut failures = Vec::new();
    let mut mutants = 0;
    for (path, original, count) in targets() {
        for _ in 0..count * scale() {
            let mut doc = original.clone();
            let mut extras = Extras::default();
            for _ in 0..1 + rng.below(3) {
                mutate(&mut doc, &mut rng, &mut extras);
            }
            let text = text_of(&doc, &extras);
            mutants += 1;
            if let Err(e) = check_answer(&app, path, &text, &mut tally).await {
                failures.push(e);
                if failures.len() >= 10 {
                    break;
                }
            }
        }
    }
    eprintln!("fuzz: seed {:#x}, {mutants} mutants: {tally:?}", seed());
    assert!(failures.is_empty(), "{} failure(s):\n{}", failures.len(), failures.join("\n"));
    // The mutants reach every kind of answer (a fuzzer that only ever got 400s would test little).
    assert!(tally.ok > 0 && tally.syntax > 0 && tally.invalid > 0, "{tally:?}");
}

#[test]
fn the_writer_duplicates_a_key_and_passes_raw_numbers() {
    let doc = json!({"a": {"b": 1, "c": [2]}, "d": format!("{RAW}1e999")});
    let extras = Extras { duplicate: Some(vec![Step::Key("a".into())]), trailing: Some(" x".into()) };
    assert_eq!(text_of(&doc, &extras), r#"{"a":{"b":0,"b":1,"c":[2]},"d":1e999} x"#);
    let _ = Map::<String, Value>::new();
}
