//! Evidence-uncertainty studies: refit the case N times against evidence perturbed within stated
//! tolerances, and report the spread of every fitted parameter (the result's `summary` holds its
//! 5th, 50th and 95th percentiles).
//!
//! This is the cheaper, non-calibrated option: it cannot express uncertain inputs (road friction,
//! masses), a few refits cannot estimate tails, and a perturb-and-refit spread is not a posterior,
//! so its range held the true speed far less often than its nominal 90 % on synthetic cases. For an
//! interval that goes into a report use [`crate::uncertainty`] (`crashfit uncertainty`,
//! physics.md §13), whose coverage is measured by the calibration suite.
//!
//! Refit i perturbs the rest and intermediate poses with the random stream (seed, i) and searches
//! with its own seed derived from (seed, i), so a refit does not depend on the thread that ran it.
//! Refits run in parallel (each fit is itself parallel; rayon nests them). A helper thread
//! reports progress every [`REPORT_INTERVAL_S`] and relays cancellation into the running fits,
//! so a cancel takes effect within one generation of the fits.

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use rayon::prelude::*;

use crate::case::Case;
use crate::document::EvidenceSpec;
use crate::fit::search::stream_rng;
use crate::fit::{FitProblem, FitReport, Progress, SearchSettings, Snapshot, Stage, Stopped, MAX_TIME_LIMIT_S};
use crate::study::result::{self, Column, ColumnRole, NominalFit, NominalValue, RunFailure, StudyKind, StudyResult};
use crate::study::result::{StudyStopped, STUDY_RESULT_FORMAT};
use crate::study::spec::{EvidenceUncertaintySpec, PerturbationKind};
use crate::study::{sample, StudyLimits, REPORT_INTERVAL_S};
use crate::validate::{prefixed, Problems};

/// Random-stream tag of evidence perturbations and refit seeds.
pub const EVIDENCE_STREAM: u64 = 0x4555;

/// A validated evidence-uncertainty study.
#[derive(Clone, Debug)]
pub struct EvidencePlan {
    /// Number of refits.
    pub refits: usize,
    spec: EvidenceUncertaintySpec,
    problem: FitProblem,
    max_evaluations: u64,
    time_limit_s: f64,
}

/// One finished refit.
struct Refit {
    outcome: Result<(Vec<f64>, f64), String>,
}

impl EvidencePlan {
    /// Validate against the (valid) case; problems under `/evidence_uncertainty` and `/case`.
    pub fn new(e: &EvidenceUncertaintySpec, case: &Case, limits: &StudyLimits, p: &mut Problems) -> Option<Self> {
        let before = p.0.len();
        let base = "/evidence_uncertainty";
        if e.refits == 0 {
            p.push(format!("{base}/refits"), "a study needs at least one refit");
        } else if e.refits > limits.max_refits {
            p.push(
                format!("{base}/refits"),
                format!("{} refits exceed the configured maximum of {}", e.refits, limits.max_refits),
            );
        }
        let tolerances = [
            ("rest_position_m", e.rest_position_m, 100.0, "m"),
            ("rest_heading_deg", e.rest_heading_deg, 180.0, "deg"),
            ("intermediate_position_m", e.intermediate_position_m, 100.0, "m"),
            ("intermediate_heading_deg", e.intermediate_heading_deg, 180.0, "deg"),
        ];
        for (key, v, max, unit) in tolerances {
            p.range(&format!("{base}/{key}"), v, 0.0, max, unit);
        }
        if tolerances.iter().all(|t| t.1 == 0.0) {
            p.push(base.to_string(), "give at least one tolerance above 0 (rest_position_m, rest_heading_deg, ...)");
        }
        let problem = match FitProblem::new(case.clone()) {
            Ok(pr) => Some(pr),
            Err(e) => {
                p.0.extend(prefixed(e, "/case").0);
                None
            }
        };
        if let Some(ev) = &case.spec.evidence {
            if ev.rest.is_empty() && (e.rest_position_m > 0.0 || e.rest_heading_deg > 0.0) {
                p.push(format!("{base}/rest_position_m"), "the case has no rest evidence to perturb");
            }
            if ev.intermediate.is_empty() && (e.intermediate_position_m > 0.0 || e.intermediate_heading_deg > 0.0) {
                p.push(format!("{base}/intermediate_position_m"), "the case has no intermediate evidence to perturb");
            }
        }
        let problem = problem?;
        let max_evaluations = e.max_evaluations.unwrap_or(problem.fit.max_evaluations);
        if !(10..=10_000_000).contains(&max_evaluations) {
            p.push(format!("{base}/max_evaluations"), "must lie in [10, 10000000]");
        }
        let time_limit_s = e.time_limit_s.unwrap_or(problem.fit.time_limit_s);
        p.above(&format!("{base}/time_limit_s"), time_limit_s, 0.0, MAX_TIME_LIMIT_S, "s");
        (p.0.len() == before).then(|| Self {
            refits: e.refits as usize,
            spec: e.clone(),
            problem,
            max_evaluations,
            time_limit_s,
        })
    }

    /// One column per fitted parameter, then `error_percent`.
    pub fn columns(&self) -> Vec<Column> {
        let mut columns: Vec<Column> = self
            .problem
            .space
            .params
            .iter()
            .map(|prm| {
                let mut name = prm.kind.name().to_string();
                if let Some(v) = prm.vehicle {
                    name = format!("{name}:{}", self.problem.case.spec.vehicles[v].id);
                }
                if let Some(w) = prm.wheel {
                    name = format!("{name}:{}", w.name());
                }
                Column { unit: result::unit_of(&name), name, role: ColumnRole::Parameter }
            })
            .collect();
        columns.push(Column { name: "error_percent".into(), role: ColumnRole::ErrorPercent, unit: "%" });
        columns
    }

    fn settings(&self, problem: &FitProblem, seed: u64) -> SearchSettings {
        let mut s = problem.settings();
        s.seed = seed;
        s.max_evaluations = self.max_evaluations;
        s.time_limit_s = self.time_limit_s;
        s
    }

    /// The evidence of refit `index`, perturbed with its own random stream.
    pub fn perturbed_evidence(&self, index: usize) -> EvidenceSpec {
        let mut ev = self.problem.case.spec.evidence.clone().expect("validated: the case has evidence");
        let mut rng = sample::run_rng(self.spec.seed, EVIDENCE_STREAM, index as u64);
        let kind = self.spec.distribution;
        let mut shift = |tol: f64| -> f64 {
            match (tol > 0.0, kind) {
                (false, _) => 0.0,
                (true, PerturbationKind::Uniform) => (2.0 * sample::unit(&mut rng) - 1.0) * tol,
                (true, PerturbationKind::Normal) => sample::truncated_normal(&mut rng, 0.0, 0.5 * tol, -tol, tol),
            }
        };
        for r in &mut ev.rest {
            r.position_m[0] += shift(self.spec.rest_position_m);
            r.position_m[1] += shift(self.spec.rest_position_m);
            if let Some(h) = r.heading_deg.as_mut() {
                *h += shift(self.spec.rest_heading_deg);
            }
        }
        for r in &mut ev.intermediate {
            r.position_m[0] += shift(self.spec.intermediate_position_m);
            r.position_m[1] += shift(self.spec.intermediate_position_m);
            if let Some(h) = r.heading_deg.as_mut() {
                *h += shift(self.spec.intermediate_heading_deg);
            }
        }
        ev
    }

    fn refit(&self, index: usize, progress: &mut dyn Progress) -> Option<Refit> {
        let mut spec = (*self.problem.case.spec).clone();
        spec.evidence = Some(self.perturbed_evidence(index));
        let problem = match Case::try_from(spec).and_then(FitProblem::new) {
            Ok(p) => p,
            Err(e) => return Some(Refit { outcome: Err(format!("perturbed evidence rejected: {e}")) }),
        };
        let seed = stream_rng(self.spec.seed, EVIDENCE_STREAM, 1, index as u64);
        match problem.run_with(&self.settings(&problem, seed), progress) {
            Ok(r) if r.stopped == Stopped::Cancelled => None,
            Ok(r) => Some(Refit { outcome: Ok(values(&r)) }),
            Err(e) => Some(Refit { outcome: Err(e.to_string()) }),
        }
    }

    /// Run the nominal fit and the refits; see the module docs.
    pub fn run(&self, progress: &mut dyn Progress, started: Instant) -> StudyResult {
        let cancel = AtomicBool::new(false);
        let finished = AtomicUsize::new(0);
        let done = AtomicBool::new(false);
        let best: Mutex<Option<(f64, Vec<f64>)>> = Mutex::new(None);
        let (nominal, refits) = std::thread::scope(|s| {
            let monitor = s.spawn(|| {
                let mut last = Instant::now();
                while !done.load(Ordering::Acquire) {
                    std::thread::sleep(Duration::from_millis(10));
                    if progress.cancel_requested() {
                        cancel.store(true, Ordering::Release);
                    }
                    if last.elapsed().as_secs_f64() < REPORT_INTERVAL_S {
                        continue;
                    }
                    last = Instant::now();
                    let (best_error_percent, best_params) =
                        best.lock().map(|b| b.clone()).ok().flatten().unwrap_or((f64::NAN, Vec::new()));
                    let snapshot = Snapshot {
                        stage: Stage::Global,
                        evaluations: finished.load(Ordering::Relaxed) as u64,
                        best_error_percent,
                        best_params,
                        elapsed_s: started.elapsed().as_secs_f64(),
                    };
                    if progress.report(&snapshot).is_break() {
                        cancel.store(true, Ordering::Release);
                    }
                }
                progress
            });
            let work = || {
                let relay = |_: &Snapshot| {
                    if cancel.load(Ordering::Acquire) {
                        ControlFlow::Break(())
                    } else {
                        ControlFlow::Continue(())
                    }
                };
                let nominal_seed = stream_rng(self.spec.seed, EVIDENCE_STREAM, 2, 0);
                let nominal =
                    match self.problem.run_with(&self.settings(&self.problem, nominal_seed), &mut relay.clone()) {
                        Ok(r) if r.stopped != Stopped::Cancelled => Some(values(&r)),
                        _ => None,
                    };
                if nominal.is_none() {
                    return (None, Vec::new());
                }
                let refits: Vec<Option<Refit>> = (0..self.refits)
                    .into_par_iter()
                    .map(|i| {
                        if cancel.load(Ordering::Acquire) {
                            return None;
                        }
                        let r = self.refit(i, &mut relay.clone())?;
                        if let Ok((params, e)) = &r.outcome {
                            if let Ok(mut b) = best.lock() {
                                if b.as_ref().is_none_or(|(be, _)| e < be) {
                                    *b = Some((*e, params.clone()));
                                }
                            }
                        }
                        finished.fetch_add(1, Ordering::Relaxed);
                        Some(r)
                    })
                    .collect();
                (nominal, refits)
            };
            let out = work();
            done.store(true, Ordering::Release);
            // The monitor hands the progress receiver back for the final report.
            let progress = monitor.join().expect("the progress monitor does not panic");
            let cancelled = cancel.load(Ordering::Acquire);
            if !cancelled {
                let (e, params) = best.lock().map(|b| b.clone()).ok().flatten().unwrap_or((f64::NAN, Vec::new()));
                let _ = progress.report(&Snapshot {
                    stage: Stage::Done,
                    evaluations: finished.load(Ordering::Relaxed) as u64,
                    best_error_percent: e,
                    best_params: params,
                    elapsed_s: started.elapsed().as_secs_f64(),
                });
            }
            out
        });
        // Keep the finished prefix, so that `rows` always holds runs 0 … completed − 1.
        let finished: Vec<Refit> = refits.into_iter().map_while(|r| r).collect();
        let stopped = if finished.len() == self.refits { StudyStopped::Completed } else { StudyStopped::Cancelled };
        let columns = self.columns();
        let mut failures = Vec::new();
        let rows: Vec<Vec<Option<f64>>> = finished
            .into_iter()
            .enumerate()
            .map(|(i, r)| match r.outcome {
                Ok((params, e)) => params.into_iter().chain(std::iter::once(e)).map(Some).collect(),
                Err(message) => {
                    failures.push(RunFailure { run: i, message });
                    vec![None; columns.len()]
                }
            })
            .collect();
        let elapsed = started.elapsed().as_secs_f64();
        StudyResult {
            format: STUDY_RESULT_FORMAT,
            name: None,
            kind: StudyKind::EvidenceUncertainty,
            seed: Some(self.spec.seed),
            runs: self.refits,
            completed: rows.len(),
            stopped,
            summary: result::summarise(&columns, &rows),
            nominal: nominal.map(|(params, e)| NominalFit {
                error_percent: e,
                params: columns
                    .iter()
                    .zip(params)
                    .map(|(c, value)| NominalValue { column: c.name.clone(), value })
                    .collect(),
            }),
            columns,
            runs_per_s: if elapsed > 0.0 { rows.len() as f64 / elapsed } else { 0.0 },
            rows,
            failures,
            clamped: Vec::new(),
            trend: None,
            plot: None,
            elapsed_s: elapsed,
        }
    }
}

fn values(r: &FitReport) -> (Vec<f64>, f64) {
    (r.params.iter().map(|p| p.value).collect(), r.error_percent)
}
