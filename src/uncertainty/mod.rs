//! The posterior of a fit (physics.md §13, `crashfit uncertainty`, `crashfit.uncertainty/1`): the
//! joint distribution of the `fit.vary` parameters and the case's uncertain inputs given the
//! evidence and its measurement σ.
//!
//! A run fits the case first ([`crate::fit`]), starts an affine-invariant ensemble
//! ([`ensemble`]) at the fit's best point and its distinct near-optimal basins, samples until the
//! convergence diagnostics ([`diagnostics`]) are met or a limit is reached, and summarises every
//! parameter's median, mean, sd and central credible interval ([`report`]).
//!
//! Here: validating the `uncertainty` block and running. The priors are in [`prior`], the
//! log-posterior in [`posterior`].

pub mod calibration;
pub mod diagnostics;
pub mod ensemble;
pub mod plot;
pub mod posterior;
pub mod prior;
pub mod report;

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::Serialize;

use crate::case::Case;
use crate::document::{CaseSpec, InputParam, ParamKind, UncertaintySpec, VarySpec};
use crate::fit::search::stream_rng;
use crate::fit::space::resolve_entry;
use crate::fit::{FitError, FitProblem, Snapshot};
use crate::motion::Integrator;
use crate::study::params::{Applier, ResolvedParam};
use crate::study::spec::StudyParam;
use crate::validate::Problems;

pub use crate::document::{DistributionName, UncertainInputSpec};
pub use ensemble::{advance_ensemble, Chains, Ensemble, EnsembleSegment, EnsembleState};
pub use posterior::Posterior;
pub use prior::Prior;
pub use report::{
    Diagnostics, ParamSummary, RestDraw, RunoutCheck, SampleTable, UncertaintyReport, UNCERTAINTY_FORMAT,
};

/// Factor on the measured cost of the run's closing rest draws reserved out of the time limit:
/// the draws' run-outs vary in length around the best point's, which is the one timed.
pub const EPILOGUE_MARGIN: f64 = 2.0;
/// Time reserved out of the limit for building and writing the report, s: the CLI's whole
/// process, a 1 MB JSON report included, ended 0.4 s after the run's own clock on a loaded
/// machine (0.1 s had been reserved, and the minute was overrun by 0.08 s).
pub const REPORT_ALLOWANCE_S: f64 = 0.5;
/// Seed used when neither `uncertainty.seed` nor `fit.seed` is given.
pub const DEFAULT_SEED: u64 = 1;
/// Share of the run's time and evaluation limits the fit may use.
pub const FIT_SHARE: f64 = 0.35;
/// Valid `uncertainty.credible_percent`.
pub const CREDIBLE_PERCENT: crate::validate::Bounds = crate::validate::Bounds::closed(50.0, 99.9);
/// Smallest `uncertainty.max_evaluations` accepted.
pub const MIN_MAX_EVALUATIONS: u64 = 1000;
/// Largest `uncertainty.max_evaluations` accepted.
pub const MAX_MAX_EVALUATIONS: u64 = 10_000_000;
/// Most walkers accepted.
pub const MAX_WALKERS: usize = 512;
/// Most independent ensembles (`uncertainty.ensembles`) accepted.
pub const MAX_ENSEMBLES: usize = 16;
/// Largest split R̂ of a converged run.
pub const RHAT_LIMIT: f64 = 1.05;
/// Smallest effective sample size per parameter of a converged run.
pub const MIN_ESS: f64 = 100.0;
/// Acceptance rate below which the ensemble counts as stuck.
pub const MIN_ACCEPTANCE: f64 = 0.05;
/// Steps before convergence is first checked (the first half of every run is burn-in).
pub const MIN_STEPS: usize = 200;
/// Steps between convergence checks.
pub const CHECK_EVERY: usize = 50;
/// First step of the scan along each coordinate: a fraction of each `fit.vary` range, and
/// of each input prior's spread.
pub const START_BALL: f64 = 1e-3;
/// Doublings of the starting scan at most (from [`START_BALL`] to a quarter of the range).
pub const SCAN_DOUBLINGS: usize = 8;
/// Rounds in which a start the posterior excludes is redrawn (the last puts it on its anchor).
pub const START_REDRAWS: u64 = 3;
/// Smallest eigenvalue of the Laplace precision kept, relative to the largest (in the coordinates
/// scaled by the scan's steps): a flatter direction is capped at this curvature.
pub const LAPLACE_EIGEN_FLOOR: f64 = 1e-6;
/// Basins whose ln posterior lies within this of the best point's get walkers of their own.
pub const BASIN_LOG_DENSITY_MARGIN: f64 = 5.0;
/// Half-width, in standard deviations, of the range over which the starting fit searches an
/// uncertain input with a normal prior (within its support).
pub const START_FIT_NORMAL_SDS: f64 = 3.0;
/// Rows of the thinned sample table at most.
pub const MAX_SAMPLE_ROWS: usize = 2000;

/// Why sampling stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum SamplingStopped {
    /// The diagnostics were met.
    Converged,
    /// `uncertainty.time_limit_s` ran out.
    TimeLimit,
    /// `uncertainty.max_evaluations` was reached.
    EvaluationLimit,
    /// The run was cancelled.
    Cancelled,
}

/// Which phase a progress report comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// The fit that finds the starting points.
    Fit,
    /// The ensemble sampler.
    Sampling,
    /// Finished.
    Done,
}

/// A progress report of an uncertainty run.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct UncertaintySnapshot {
    /// The running phase.
    pub phase: Phase,
    /// Simulations evaluated so far (fit and sampler).
    pub evaluations: u64,
    /// Ensemble steps so far.
    pub steps: usize,
    /// Acceptance rate so far.
    pub acceptance_rate: f64,
    /// Wall time since the run started, s.
    pub elapsed_s: f64,
    /// The fit's snapshot, during the fit.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fit: Option<Snapshot>,
    /// The largest split R̂ at the latest convergence check (every [`CHECK_EVERY`] steps from
    /// [`MIN_STEPS`]); absent before the first.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_rhat: Option<f64>,
    /// The smallest effective sample size at the latest convergence check; absent before the first.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub smallest_ess: Option<f64>,
}

/// The fit phase's progress: forwards the fit's snapshots, and is polled before every evaluation
/// so that a cancel stops the fit at once rather than at its next snapshot.
struct FitPhase<'a, F> {
    forward: F,
    cancel: &'a AtomicBool,
}

impl<F: FnMut(&Snapshot) -> ControlFlow<()> + Send> crate::fit::Progress for FitPhase<'_, F> {
    fn report(&mut self, snapshot: &Snapshot) -> ControlFlow<()> {
        (self.forward)(snapshot)
    }

    fn cancel_requested(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }
}

/// Why an uncertainty run could not run.
#[derive(Debug, thiserror::Error)]
pub enum UncertaintyError {
    /// The case, its fit block or its uncertainty block is invalid.
    #[error("invalid uncertainty run:\n{0}")]
    Invalid(Problems),
    /// The fit failed.
    #[error(transparent)]
    Fit(#[from] FitError),
    /// A round of the independent ensembles could not be advanced (a task failed).
    #[error("sampling failed: {0}")]
    Shard(String),
}

/// Advances the independent ensembles of a run with several (`uncertainty.ensembles` > 1), one
/// round at a time.
pub trait Shards {
    /// Every ensemble of round `round` advanced from its state in `states` by `steps` steps of
    /// [`ensemble::advance_ensemble`] over `posterior`, in ensemble order. `Ok(None)` when the
    /// run was stopped (a cancel) before every ensemble made them; `Err` names what failed.
    fn advance(
        &mut self,
        posterior: &Posterior<'_>,
        round: u64,
        states: &[EnsembleState],
        steps: usize,
        cancel: &AtomicBool,
    ) -> Result<Option<Vec<EnsembleSegment>>, String>;
}

/// [`Shards`] in this process: the ensembles of a round advanced side by side on rayon's pool.
#[derive(Clone, Copy, Debug, Default)]
pub struct InProcess;

impl Shards for InProcess {
    fn advance(
        &mut self,
        posterior: &Posterior<'_>,
        _round: u64,
        states: &[EnsembleState],
        steps: usize,
        cancel: &AtomicBool,
    ) -> Result<Option<Vec<EnsembleSegment>>, String> {
        use rayon::prelude::*;
        let log_density = |x: &[f64], threshold: f64| posterior.log_density_above(x, threshold);
        let segments: Vec<EnsembleSegment> = states
            .par_iter()
            .map(|state| {
                let mut poll =
                    |_| if cancel.load(Ordering::Relaxed) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) };
                advance_ensemble(&log_density, state, steps, &mut poll)
            })
            .collect();
        Ok(segments.iter().all(|s| s.steps == steps).then_some(segments))
    }
}

/// The limits sampling in rounds stops at (as the one-ensemble loop's).
struct SamplingLimits {
    started: Instant,
    time_limit_s: f64,
    epilogue_s: f64,
    max_evaluations: u64,
}

/// Where sampling in rounds starts: every walker's start (ensemble-major) and ln density.
struct RoundsStart<'a> {
    start: Vec<Vec<f64>>,
    start_density: Vec<f64>,
    scales: &'a [f64],
    seed: u64,
    ensembles: usize,
    evaluations: u64,
}

/// What sampling in rounds produced.
struct Sampled {
    chains: Chains,
    diagnostics: Option<Diagnostics>,
    stopped: SamplingStopped,
    evaluations: u64,
}

/// What the sampling loops keep between steps (or rounds): the latest convergence check, the
/// longest step so far and the cost of the latest check (which grows with the chains, and which the
/// report repeats): a step is begun only when one as long, the next check and the report's still
/// end in time.
struct Watch {
    started: Instant,
    diagnostics: Option<Diagnostics>,
    longest_s: f64,
    diagnose_s: f64,
}

impl Watch {
    fn new(started: Instant) -> Self {
        Self { started, diagnostics: None, longest_s: 0.0, diagnose_s: 0.0 }
    }

    /// Whether a step as long as the longest so far, the next check and the closing work would
    /// end past `time_limit_s`.
    fn out_of_time(&self, epilogue_s: f64, time_limit_s: f64) -> bool {
        self.started.elapsed().as_secs_f64() + self.longest_s + 2.0 * self.diagnose_s + epilogue_s >= time_limit_s
    }

    /// After a step (or a round) begun at `step_started`: the convergence check when one is due
    /// (every [`CHECK_EVERY`] steps from [`MIN_STEPS`]), the snapshot to `progress`, and why
    /// sampling stops, if it does.
    fn after(
        &mut self,
        chains: &Chains,
        evaluations: u64,
        step_started: Instant,
        progress: &mut (dyn FnMut(&UncertaintySnapshot) -> ControlFlow<()> + Send),
    ) -> Option<SamplingStopped> {
        let steps = chains.steps() - 1;
        let checked = (steps >= MIN_STEPS && steps.is_multiple_of(CHECK_EVERY)).then(|| {
            let timer = Instant::now();
            let d = report::diagnose(chains);
            self.diagnose_s = timer.elapsed().as_secs_f64();
            d
        });
        self.longest_s = self.longest_s.max(step_started.elapsed().as_secs_f64());
        let latest = checked.as_ref().or(self.diagnostics.as_ref());
        let snapshot = UncertaintySnapshot {
            phase: Phase::Sampling,
            evaluations,
            steps,
            acceptance_rate: chains.acceptance_rate(),
            elapsed_s: self.started.elapsed().as_secs_f64(),
            fit: None,
            max_rhat: latest.map(|d| d.max_rhat),
            smallest_ess: latest.map(|d| d.smallest_ess),
        };
        if let Some(d) = checked {
            let met = d.met;
            self.diagnostics = Some(d);
            if met {
                let _ = progress(&snapshot);
                return Some(SamplingStopped::Converged);
            }
        }
        progress(&snapshot).is_break().then_some(SamplingStopped::Cancelled)
    }
}

/// Sample G independent ensembles in rounds of [`CHECK_EVERY`] steps (fewer when the evaluation
/// limit leaves fewer), each round advanced by `shards` and merged walker-wise in ensemble order
/// into one set of chains, on which the diagnostics and the stopping rules of the one-ensemble
/// loop apply after every round.
fn sample_rounds(
    posterior: &Posterior<'_>,
    from: RoundsStart<'_>,
    limits: &SamplingLimits,
    progress: &mut (dyn FnMut(&UncertaintySnapshot) -> ControlFlow<()> + Send),
    cancel: &AtomicBool,
    shards: &mut dyn Shards,
) -> Result<Sampled, UncertaintyError> {
    let RoundsStart { start, start_density, scales, seed, ensembles, mut evaluations } = from;
    let all = start.len();
    let walkers = all / ensembles;
    let mut chains = Chains::starting_at(&start, &start_density);
    let mut states: Vec<EnsembleState> = (0..ensembles)
        .map(|g| {
            let range = g * walkers..(g + 1) * walkers;
            ensemble::initial_state(
                start[range.clone()].to_vec(),
                start_density[range].to_vec(),
                scales,
                ensemble::ensemble_seed(seed, g),
            )
        })
        .collect();
    let mut watch = Watch::new(limits.started);
    let mut round = 0u64;
    let stopped = loop {
        if cancel.load(Ordering::Relaxed) {
            break SamplingStopped::Cancelled;
        }
        if watch.out_of_time(limits.epilogue_s, limits.time_limit_s) {
            break SamplingStopped::TimeLimit;
        }
        let affordable = limits.max_evaluations.saturating_sub(evaluations) / all as u64;
        let steps = (affordable as usize).min(CHECK_EVERY);
        if steps == 0 {
            break SamplingStopped::EvaluationLimit;
        }
        let round_started = Instant::now();
        let Some(segments) =
            shards.advance(posterior, round, &states, steps, cancel).map_err(UncertaintyError::Shard)?
        else {
            break SamplingStopped::Cancelled;
        };
        if segments.len() != ensembles || segments.iter().any(|s| s.steps != steps) {
            return Err(UncertaintyError::Shard(format!("round {round} did not make {steps} steps of every ensemble")));
        }
        ensemble::merge_round(&mut chains, &segments);
        states = segments.into_iter().map(|s| s.end).collect();
        evaluations += (steps * all) as u64;
        round += 1;
        if let Some(stop) = watch.after(&chains, evaluations, round_started, progress) {
            break stop;
        }
    };
    let diagnostics = watch.diagnostics;
    Ok(Sampled { chains, diagnostics, stopped, evaluations })
}

/// One resolved uncertain input.
#[derive(Clone, Debug, PartialEq)]
pub struct Input {
    /// Where it is set.
    pub param: ResolvedParam,
    /// Its prior.
    pub prior: Prior,
}

/// The study parameter an uncertain input sets.
fn study_param(p: InputParam) -> StudyParam {
    match p {
        InputParam::Friction => StudyParam::Fit(ParamKind::Friction),
        InputParam::MassKg => StudyParam::MassKg,
        InputParam::YawInertiaKgm2 => StudyParam::YawInertiaKgm2,
        InputParam::CgHeightM => StudyParam::CgHeightM,
        InputParam::BrakeFactor => StudyParam::Fit(ParamKind::BrakeFactor),
    }
}

/// A resolved parameter of the sampled point (a `fit.vary` entry or an input).
fn resolved(
    param: StudyParam,
    vehicle: Option<usize>,
    wheel: Option<crate::vehicle::Wheel>,
    spec: &CaseSpec,
) -> ResolvedParam {
    let mut column = param.name().to_string();
    if let Some(i) = vehicle {
        column.push(':');
        column.push_str(&spec.vehicles[i].id);
    }
    if let Some(w) = wheel {
        column.push(':');
        column.push_str(w.name());
    }
    let (min, max) = param.limits(spec);
    ResolvedParam { param, vehicle, wheel, min, max, column }
}

/// Check the `uncertainty` block against its case (`base` is its pointer, `/uncertainty`);
/// returns the inputs when it is valid.
pub fn validate_uncertainty(
    u: &UncertaintySpec,
    spec: &CaseSpec,
    base: &str,
    problems: &mut Problems,
) -> Option<Vec<Input>> {
    let before = problems.0.len();
    problems.within(&format!("{base}/credible_percent"), u.credible_percent, CREDIBLE_PERCENT, "%");
    problems.within(&format!("{base}/time_limit_s"), u.time_limit_s, crate::fit::TIME_LIMIT_S, "s");
    if !(MIN_MAX_EVALUATIONS..=MAX_MAX_EVALUATIONS).contains(&u.max_evaluations) {
        problems.push(
            format!("{base}/max_evaluations"),
            format!("must lie in [{MIN_MAX_EVALUATIONS}, {MAX_MAX_EVALUATIONS}]"),
        );
    }
    if u.inputs.len() > crate::fit::MAX_VARY {
        problems.push(format!("{base}/inputs"), format!("at most {} inputs", crate::fit::MAX_VARY));
        return None;
    }
    let mut inputs = Vec::new();
    for (i, input) in u.inputs.iter().enumerate() {
        let pointer = format!("{base}/inputs/{i}");
        let param = study_param(input.param);
        let Some(vehicle) =
            resolve_entry(param, input.vehicle.as_deref(), input.wheel, spec, &pointer, "/vehicles", problems)
        else {
            continue;
        };
        let r = resolved(param, vehicle, input.wheel, spec);
        if inputs.iter().any(|q: &Input| q.param.column == r.column) {
            problems.push(format!("{pointer}/param"), format!("{} is uncertain twice", r.column));
        }
        if let Some(fit) = &spec.fit {
            let varied = fit.vary.iter().any(|v| {
                let index = v.vehicle.as_ref().and_then(|id| spec.vehicles.iter().position(|veh| &veh.id == id));
                StudyParam::Fit(v.param) == param && index == vehicle && v.wheel == input.wheel
            });
            if varied {
                problems.push(format!("{pointer}/param"), format!("{} is also in /fit/vary; give it once", r.column));
            }
        }
        if let Some(prior) = prior::input_prior(input, r.min, r.max, &pointer, problems) {
            inputs.push(Input { param: r, prior });
        }
    }
    if let Some(w) = u.walkers {
        let dim = spec.fit.as_ref().map_or(0, |f| f.vary.len()) + u.inputs.len();
        let least = 2 * dim + 2;
        if w < least || w > MAX_WALKERS || w % 2 != 0 {
            problems.push(
                format!("{base}/walkers"),
                format!(
                    "{w} walkers: give an even number in [{least}, {MAX_WALKERS}] (at least 2·d + 2 for d = {dim})"
                ),
            );
        }
    }
    if !(1..=MAX_ENSEMBLES).contains(&u.ensembles) {
        problems.push(
            format!("{base}/ensembles"),
            format!("{} ensembles: give an integer in [1, {MAX_ENSEMBLES}]", u.ensembles),
        );
    }
    (problems.0.len() == before).then_some(inputs)
}

/// A case prepared for an uncertainty run: the fit problem, the uncertainty block and its inputs.
#[derive(Clone, Debug)]
pub struct UncertaintyProblem {
    /// The fit that finds the starting points (its evidence is the likelihood's).
    pub fit: FitProblem,
    /// The uncertainty block (defaults when the case has none).
    pub spec: UncertaintySpec,
    /// The uncertain inputs.
    pub inputs: Vec<Input>,
}

impl UncertaintyProblem {
    /// Validate a case for an uncertainty run: a fit block, evidence and a valid uncertainty block
    /// (optional: without one, the defaults and no uncertain inputs).
    pub fn new(case: Case) -> Result<Self, Problems> {
        let spec = case.spec.uncertainty.clone().unwrap_or_default();
        let mut problems = Problems::default();
        let inputs = validate_uncertainty(&spec, &case.spec, "/uncertainty", &mut problems);
        let fit = FitProblem::new(case);
        match (fit, inputs) {
            (Ok(fit), Some(inputs)) if problems.is_empty() => Ok(Self { fit, spec, inputs }),
            (fit, _) => {
                if let Err(p) = fit {
                    problems.0.extend(p.0);
                }
                Err(problems)
            }
        }
    }

    /// The fit that finds the sampler's starting points: the case's fit with every uncertain input
    /// the fit can vary (`friction`, `brake_factor`) added to `fit.vary` over its prior's bulk (a
    /// uniform's support; a normal's mean ± [`START_FIT_NORMAL_SDS`] sd within its support; extra
    /// `fit.starts` take the input's centre). The best point and the basins are then those of the
    /// joint posterior: with the inputs held at their centres, a case whose evidence moves with
    /// friction could start every walker in a basin that only nominal friction favours, and the
    /// walkers would agree there (physics.md §13.3). Also returns, per input, whether it is fitted.
    pub fn start_fit(&self) -> (FitProblem, Vec<bool>) {
        let spec = &self.fit.case.spec;
        let mut fit = self.fit.clone();
        let mut fitted = Vec::with_capacity(self.inputs.len());
        for input in &self.inputs {
            let prior = input.prior;
            let (lo, hi) = match prior.shape {
                prior::Shape::Uniform => (prior.lo, prior.hi),
                prior::Shape::Normal { mean, sd } => {
                    ((mean - START_FIT_NORMAL_SDS * sd).max(prior.lo), (mean + START_FIT_NORMAL_SDS * sd).min(prior.hi))
                }
            };
            let kind = match input.param.param {
                StudyParam::Fit(kind) if hi > lo => kind,
                _ => {
                    fitted.push(false);
                    continue;
                }
            };
            fit.fit.vary.push(VarySpec {
                param: kind,
                vehicle: input.param.vehicle.map(|v| spec.vehicles[v].id.clone()),
                wheel: input.param.wheel,
                obstacle: None,
                min: lo,
                max: hi,
            });
            for start in &mut fit.fit.starts {
                start.push(prior.centre());
            }
            fitted.push(true);
        }
        if !fitted.contains(&true) {
            return (fit, fitted);
        }
        let mut problems = Problems::default();
        match crate::fit::validate_fit(&fit.fit, spec, "/fit", &mut problems) {
            Some(space) if problems.is_empty() => {
                fit.space = space;
                (fit, fitted)
            }
            _ => (self.fit.clone(), vec![false; self.inputs.len()]),
        }
    }

    /// The seed: `uncertainty.seed`, else `fit.seed`, else [`DEFAULT_SEED`].
    pub fn seed(&self) -> u64 {
        self.spec.seed.or(self.fit.fit.seed).unwrap_or(DEFAULT_SEED)
    }

    /// The sampled coordinates: the `fit.vary` entries, then the inputs.
    fn parameters(&self) -> Vec<ResolvedParam> {
        let spec = &self.fit.case.spec;
        self.fit
            .space
            .params
            .iter()
            .map(|p| resolved(StudyParam::Fit(p.kind), p.vehicle, p.wheel, spec))
            .chain(self.inputs.iter().map(|i| i.param.clone()))
            .collect()
    }

    /// The posterior: uniform priors on the `fit.vary` bounds, the inputs' priors, and the fit's
    /// adaptive run-outs (10⁻⁴ m, or the case's own tolerance when that is looser). A tolerance
    /// tied to the evidence σ (1.5 mm at σ 0.15 m) moved rest poses by up to metres from the
    /// case's own run-outs in calibration truths (physics.md §13.3).
    pub fn posterior(&self) -> Posterior<'_> {
        let params = self.parameters();
        let pointers: Vec<String> = (0..params.len()).map(|i| format!("/{i}")).collect();
        let applier = Applier::new(params, &pointers, &mut Problems::default());
        let priors = self
            .fit
            .space
            .params
            .iter()
            .map(|p| Prior::uniform(p.min, p.max))
            .chain(self.inputs.iter().map(|i| i.prior))
            .collect();
        let settings = crate::fit::search_settings(&self.fit.case);
        Posterior { base: &self.fit.case, applier, priors, evidence: &self.fit.evidence, settings }
    }

    /// Ensemble size: `uncertainty.walkers`, else max(4·d, 24) rounded up to even.
    pub fn walkers(&self, dim: usize) -> usize {
        self.spec.walkers.unwrap_or_else(|| {
            let w = (4 * dim).max(24);
            w + w % 2
        })
    }

    /// Fit, sample and report. `progress` receives a snapshot after every ensemble step (after
    /// every round with several ensembles, [`Shards`]) and the fit's snapshots; setting `cancel`
    /// (or `progress` returning `Break`) stops the run, which then reports what it has.
    pub fn run(
        &self,
        progress: &mut (dyn FnMut(&UncertaintySnapshot) -> ControlFlow<()> + Send),
        cancel: &AtomicBool,
    ) -> Result<UncertaintyReport, UncertaintyError> {
        self.run_until(progress, cancel, None)
    }

    /// [`Self::run`] that also stops at `deadline` (a job runner's wall-clock limit), whichever
    /// of it and `uncertainty.time_limit_s` comes first; a run stopped by either reports
    /// `stopped: time_limit`.
    pub fn run_until(
        &self,
        progress: &mut (dyn FnMut(&UncertaintySnapshot) -> ControlFlow<()> + Send),
        cancel: &AtomicBool,
        deadline: Option<Instant>,
    ) -> Result<UncertaintyReport, UncertaintyError> {
        self.run_sharded(progress, cancel, deadline, &mut InProcess)
    }

    /// [`Self::run_until`] with the rounds of a run with several ensembles
    /// (`uncertainty.ensembles` > 1) advanced by `shards` (in this process: [`InProcess`]; a
    /// service: chunk tasks any worker claims). The result does not depend on where the rounds
    /// run. A run with one ensemble never calls `shards`.
    pub fn run_sharded(
        &self,
        progress: &mut (dyn FnMut(&UncertaintySnapshot) -> ControlFlow<()> + Send),
        cancel: &AtomicBool,
        deadline: Option<Instant>,
        shards: &mut dyn Shards,
    ) -> Result<UncertaintyReport, UncertaintyError> {
        let started = Instant::now();
        let time_limit_s = deadline.map_or(self.spec.time_limit_s, |d| {
            self.spec.time_limit_s.min(d.saturating_duration_since(started).as_secs_f64())
        });
        let seed = self.seed();
        // 1. The fit, on a share of the limits, over the fit.vary parameters and the inputs it can
        // vary.
        let (start_fit, fitted) = self.start_fit();
        let mut settings = start_fit.settings();
        settings.seed = seed;
        settings.time_limit_s = settings.time_limit_s.min(FIT_SHARE * time_limit_s);
        settings.max_evaluations =
            settings.max_evaluations.min((FIT_SHARE * self.spec.max_evaluations as f64) as u64).max(10);
        let forward = |s: &Snapshot| {
            if cancel.load(Ordering::Relaxed) {
                return ControlFlow::Break(());
            }
            progress(&UncertaintySnapshot {
                phase: Phase::Fit,
                evaluations: s.evaluations,
                steps: 0,
                acceptance_rate: 0.0,
                elapsed_s: started.elapsed().as_secs_f64(),
                fit: Some(s.clone()),
                max_rhat: None,
                smallest_ess: None,
            })
        };
        let best = start_fit.run_with(&settings, &mut FitPhase { forward, cancel })?;
        // Once cancelled, no phase below evaluates another point: each returns what it has, and
        // the sampling loop stops before its first step.
        let cancelled = || cancel.load(Ordering::Relaxed);
        let fit_evaluations = best.evaluations;

        // 2. Starting points: the best point and the basins of comparable density.
        let posterior = self.posterior();
        let dim = posterior.dim();
        let walkers = self.walkers(dim);
        let ensembles = self.spec.ensembles.max(1);
        // Every walker of every ensemble starts as walker k of one population would.
        let all_walkers = walkers * ensembles;
        // A point of the starting fit (the fit.vary values, then the fitted inputs) as a point of
        // the posterior: the inputs not fitted at their prior's centre.
        let fit_dim = self.fit.space.dim();
        let to_theta = |values: &[f64]| -> Vec<f64> {
            let mut fitted_values = values[fit_dim..].iter();
            let inputs = self.inputs.iter().zip(&fitted).map(|(input, &is_fitted)| {
                if is_fitted {
                    fitted_values.next().copied().unwrap_or_else(|| input.prior.centre())
                } else {
                    input.prior.centre()
                }
            });
            values[..fit_dim].iter().copied().chain(inputs).collect()
        };
        let best_values: Vec<f64> = best.params.iter().map(|p| p.value).collect();
        let best_theta = to_theta(&best_values);
        let best_log_density = posterior.log_density(&best_theta);
        // The report's residuals at the best point (simulated as the case asks), computed before
        // sampling rather than after it. The run ends with the rest poses of up to MAX_REST_DRAWS
        // draws (simulated as the sampler does), timed here on the best point: sampling stops
        // early enough that those draws and the report fit in the time limit.
        let (own_poses, best_residuals) = match posterior.rest_poses_and_residuals(&best_theta, &self.fit.case.settings)
        {
            Some((poses, residuals)) => (Some(poses), residuals),
            None => (None, Vec::new()),
        };
        let tolerance_m = match posterior.settings.integrator {
            Integrator::Adaptive { tolerance_m } => tolerance_m,
            Integrator::Rk4 => 0.0,
        };
        let (draw_s, runout_check) = if cancelled() {
            (0.0, RunoutCheck::compare(tolerance_m, None, None))
        } else {
            let timer = Instant::now();
            let sampled = posterior.rest_poses(&best_theta, &posterior.settings);
            let draw_s = timer.elapsed().as_secs_f64();
            (draw_s, RunoutCheck::compare(tolerance_m, sampled.as_deref(), own_poses.as_deref()))
        };
        let rounds = report::MAX_REST_DRAWS.div_ceil(rayon::current_num_threads().max(1));
        let epilogue_s = EPILOGUE_MARGIN * rounds as f64 * draw_s + REPORT_ALLOWANCE_S;
        let mut anchors = vec![best_theta.clone()];
        for basin in best.near_optimal.basins.iter().skip(1) {
            let theta = to_theta(&basin.values);
            let lp = posterior.log_density(&theta);
            if lp.is_finite() && lp >= best_log_density - BASIN_LOG_DENSITY_MARGIN {
                anchors.push(theta);
            }
        }
        let widths: Vec<f64> = self
            .fit
            .space
            .params
            .iter()
            .map(|p| p.max - p.min)
            .chain(self.inputs.iter().map(|i| i.prior.spread()))
            .collect();
        let density = |x: &[f64]| posterior.log_density(x);
        let (steps, scan_evaluations) = start_scales(&density, &best_theta, best_log_density, &widths, &cancelled);
        let (laplace, laplace_evaluations) =
            laplace_factor(&density, &best_theta, best_log_density, &steps, &widths, &cancelled);
        let scales: Vec<f64> = (0..dim).map(|i| laplace.row(i).norm()).collect();
        let draw = |k: usize, round: u64, shrink: f64| -> Vec<f64> {
            let anchor = &anchors[k % anchors.len()];
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(stream_rng(
                seed,
                ensemble::SAMPLER_STREAM,
                u64::MAX - round,
                k as u64,
            ));
            let z = nalgebra::DVector::from_fn(dim, |_, _| prior::standard_normal(&mut rng));
            let offset = &laplace * z;
            anchor
                .iter()
                .zip(offset.iter())
                .zip(&posterior.priors)
                .map(|((&a, &o), p)| reflect(a + shrink * o, p.lo, p.hi))
                .collect()
        };
        let mut start: Vec<Vec<f64>> = (0..all_walkers).map(|k| draw(k, 0, 1.0)).collect();
        // `None`: not evaluated, because the run was cancelled.
        let evaluate = |x: &[f64]| (!cancelled()).then(|| posterior.log_density(x));
        let first: Vec<Option<f64>> = {
            use rayon::prelude::*;
            start.par_iter().map(|x| evaluate(x)).collect()
        };
        let mut start_evaluations = first.iter().flatten().count() as u64;
        let mut start_density: Vec<f64> = first.into_iter().map(|lp| lp.unwrap_or(f64::NEG_INFINITY)).collect();
        // A start the posterior excludes (not at rest, separating) is redrawn closer to its anchor,
        // and at last put on the anchor itself.
        for round in 1..=START_REDRAWS {
            let shrink = 0.5f64.powi(round as i32);
            let redraw: Vec<usize> = (0..all_walkers).filter(|&k| !start_density[k].is_finite()).collect();
            if redraw.is_empty() || cancelled() {
                break;
            }
            let fresh: Vec<(Vec<f64>, Option<f64>)> = {
                use rayon::prelude::*;
                redraw
                    .par_iter()
                    .map(|&k| {
                        let x = if round == START_REDRAWS {
                            anchors[k % anchors.len()].clone()
                        } else {
                            draw(k, round, shrink)
                        };
                        let lp = evaluate(&x);
                        (x, lp)
                    })
                    .collect()
            };
            start_evaluations += fresh.iter().filter(|(_, lp)| lp.is_some()).count() as u64;
            for (&k, (x, lp)) in redraw.iter().zip(fresh) {
                start[k] = x;
                start_density[k] = lp.unwrap_or(f64::NEG_INFINITY);
            }
        }
        let mut evaluations =
            fit_evaluations + anchors.len() as u64 + start_evaluations + scan_evaluations + laplace_evaluations;

        // 3. Sample until converged or a limit is reached.
        let (chains, diagnostics, stopped) = if ensembles == 1 {
            let mut ensemble = Ensemble::new(start, start_density, &scales, seed);
            let log_density = |x: &[f64], threshold: f64| posterior.log_density_above(x, threshold);
            let mut watch = Watch::new(started);
            let stopped = loop {
                if cancel.load(Ordering::Relaxed) {
                    break SamplingStopped::Cancelled;
                }
                if watch.out_of_time(epilogue_s, time_limit_s) {
                    break SamplingStopped::TimeLimit;
                }
                if evaluations + walkers as u64 > self.spec.max_evaluations {
                    break SamplingStopped::EvaluationLimit;
                }
                let step_started = Instant::now();
                evaluations += ensemble.step(&log_density);
                if let Some(stop) = watch.after(&ensemble.chains, evaluations, step_started, progress) {
                    break stop;
                }
            };
            let diagnostics = watch.diagnostics;
            (ensemble.chains, diagnostics, stopped)
        } else {
            let limits =
                SamplingLimits { started, time_limit_s, epilogue_s, max_evaluations: self.spec.max_evaluations };
            let sampled = sample_rounds(
                &posterior,
                RoundsStart { start, start_density, scales: &scales, seed, ensembles, evaluations },
                &limits,
                progress,
                cancel,
                shards,
            )?;
            evaluations = sampled.evaluations;
            (sampled.chains, sampled.diagnostics, sampled.stopped)
        };
        let diagnostics = match diagnostics {
            Some(d) if stopped == SamplingStopped::Converged => d,
            _ => report::diagnose(&chains),
        };
        let elapsed_s = started.elapsed().as_secs_f64();
        let unexplained = best_residuals.into_iter().filter(|r| r.z > 3.0).collect();
        let mut report = report::build(report::Parts {
            problem: self,
            posterior: &posterior,
            chains: &chains,
            diagnostics,
            best,
            unexplained,
            stopped,
            seed,
            walkers: all_walkers,
            evaluations,
            fit_evaluations,
            elapsed_s,
            runout_check,
        });
        if !cancelled() {
            report.rest_draws = report::rest_draws(&posterior, &report.samples, &posterior.settings);
        }
        let _ = progress(&UncertaintySnapshot {
            phase: Phase::Done,
            evaluations,
            steps: chains.steps().saturating_sub(1),
            acceptance_rate: chains.acceptance_rate(),
            elapsed_s,
            fit: None,
            max_rhat: Some(report.diagnostics.max_rhat),
            smallest_ess: Some(report.diagnostics.smallest_ess),
        });
        Ok(report)
    }
}

/// Per coordinate, the step from the best point along that axis after which the ln posterior has
/// fallen by ½ on the worse side (a conditional standard deviation), found by doubling from
/// [`START_BALL`] of its width for at most [`SCAN_DOUBLINGS`]; and the evaluations spent. These are
/// the finite-difference steps of the Laplace covariance ([`laplace_factor`]).
/// Once `cancelled()` holds, no further point is evaluated and the steps reached are returned.
fn start_scales(
    log_density: &(impl Fn(&[f64]) -> f64 + Sync),
    best: &[f64],
    best_log_density: f64,
    widths: &[f64],
    cancelled: &(impl Fn() -> bool + Sync),
) -> (Vec<f64>, u64) {
    use rayon::prelude::*;
    let scans: Vec<(f64, u64)> = (0..best.len())
        .into_par_iter()
        .map(|i| {
            let mut h = START_BALL * widths[i];
            let mut evaluations = 0;
            if !best_log_density.is_finite() {
                return (h, evaluations);
            }
            for _ in 0..SCAN_DOUBLINGS {
                if cancelled() {
                    break;
                }
                let drop = [-1.0, 1.0]
                    .iter()
                    .map(|side| {
                        let mut x = best.to_vec();
                        x[i] += side * 2.0 * h;
                        evaluations += 1;
                        best_log_density - log_density(&x)
                    })
                    .fold(f64::NEG_INFINITY, f64::max);
                if drop.is_nan() || drop >= 0.5 {
                    break;
                }
                h *= 2.0;
            }
            (h, evaluations)
        })
        .collect();
    (scans.iter().map(|s| s.0).collect(), scans.iter().map(|s| s.1).sum())
}

/// `x` reflected into [lo, hi] (once from each side, then clamped).
fn reflect(x: f64, lo: f64, hi: f64) -> f64 {
    let x = if x < lo { 2.0 * lo - x } else { x };
    let x = if x > hi { 2.0 * hi - x } else { x };
    x.clamp(lo, hi)
}

/// A factor L (Σ = L·Lᵀ) of the Laplace covariance at the best point: the inverse of the
/// finite-difference Hessian of −ln p, with steps `steps` along each coordinate (the scan's, at
/// which ln p has fallen by about ½) and the mixed terms from the four corners (i ± hᵢ, j ± hⱼ).
/// A second difference the posterior cannot evaluate (a corner outside a prior or not at rest)
/// counts as uncorrelated; in the coordinates scaled by the steps, negative eigenvalues (the best
/// point of the least-squares fit is not the posterior's mode) are taken by magnitude, and every
/// eigenvalue is floored at [`LAPLACE_EIGEN_FLOOR`] of the largest and at the curvature of a
/// standard deviation of a quarter of the coordinate's width. Returns L and the evaluations spent
/// (2·d²). Once `cancelled()` holds no further point is evaluated (and the factor is of no use).
fn laplace_factor(
    log_density: &(impl Fn(&[f64]) -> f64 + Sync),
    best: &[f64],
    best_log_density: f64,
    steps: &[f64],
    widths: &[f64],
    cancelled: &(impl Fn() -> bool + Sync),
) -> (nalgebra::DMatrix<f64>, u64) {
    use nalgebra::{DMatrix, SymmetricEigen};
    use rayon::prelude::*;
    let d = best.len();
    let fallback = DMatrix::from_fn(d, d, |i, j| if i == j { steps[i] } else { 0.0 });
    if d == 0 || !best_log_density.is_finite() {
        return (fallback, 0);
    }
    // Points: the 2d axis points, then the 4 corners of every pair i < j, in a fixed order.
    let mut points: Vec<Vec<(usize, f64)>> = Vec::new();
    for (i, &h) in steps.iter().enumerate() {
        for side in [1.0, -1.0] {
            points.push(vec![(i, side * h)]);
        }
    }
    for i in 0..d {
        for j in i + 1..d {
            for (si, sj) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                points.push(vec![(i, si * steps[i]), (j, sj * steps[j])]);
            }
        }
    }
    let evaluated: Vec<Option<f64>> = points
        .par_iter()
        .map(|moves| {
            (!cancelled()).then(|| {
                let mut x = best.to_vec();
                for &(i, h) in moves {
                    x[i] += h;
                }
                log_density(&x)
            })
        })
        .collect();
    let evaluations = evaluated.iter().flatten().count() as u64;
    // A point left out by a cancel counts as one the posterior cannot evaluate.
    let values: Vec<f64> = evaluated.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect();
    // Hessian of −ln p in scaled coordinates u_i = θ_i / h_i.
    let mut h = DMatrix::<f64>::zeros(d, d);
    for i in 0..d {
        let (plus, minus) = (values[2 * i], values[2 * i + 1]);
        let second = -(plus - 2.0 * best_log_density + minus);
        h[(i, i)] = if second.is_finite() && second > 0.0 { second } else { 1.0 };
    }
    let mut at = 2 * d;
    for i in 0..d {
        for j in i + 1..d {
            let c = &values[at..at + 4];
            at += 4;
            let mixed = -(c[0] - c[1] - c[2] + c[3]) / 4.0;
            if mixed.is_finite() {
                h[(i, j)] = mixed;
                h[(j, i)] = mixed;
            }
        }
    }
    let eigen = SymmetricEigen::new(h);
    let largest = eigen.eigenvalues.iter().fold(0.0f64, |a, &b| a.max(b.abs()));
    if !(largest.is_finite() && largest > 0.0) {
        return (fallback, evaluations);
    }
    // A standard deviation of a quarter of the narrowest width (in scaled units) bounds the floor.
    let widest_sd = (0..d).map(|i| 0.25 * widths[i] / steps[i]).fold(f64::INFINITY, f64::min);
    let floor = (LAPLACE_EIGEN_FLOOR * largest).max(1.0 / (widest_sd * widest_sd));
    let inv_sqrt = eigen.eigenvalues.map(|l| 1.0 / l.abs().max(floor).sqrt());
    let scaled = &eigen.eigenvectors * DMatrix::from_diagonal(&inv_sqrt);
    let factor = DMatrix::from_fn(d, d, |i, j| steps[i] * scaled[(i, j)]);
    if factor.iter().all(|v| v.is_finite()) {
        (factor, evaluations)
    } else {
        (fallback, evaluations)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    /// A known covariance: standard deviations 2, 0.5 and 1 with correlations 0.8, −0.3 and 0.2.
    fn known_covariance() -> DMatrix<f64> {
        let sd = [2.0, 0.5, 1.0];
        let rho = DMatrix::from_row_slice(3, 3, &[1.0, 0.8, -0.3, 0.8, 1.0, 0.2, -0.3, 0.2, 1.0]);
        DMatrix::from_fn(3, 3, |i, j| rho[(i, j)] * sd[i] * sd[j])
    }

    #[test]
    fn laplace_covariance_of_an_exact_gaussian_is_its_covariance() {
        // ln p = −½ (x − μ)ᵀ Σ⁻¹ (x − μ): its second differences are exact at any step, so the
        // Laplace covariance L·Lᵀ must be Σ to rounding (1e-9 of each σᵢσⱼ), and so must its
        // correlations, wherever the floors do not bite (widths 1000 σ here).
        let sigma = known_covariance();
        let precision = sigma.clone().try_inverse().expect("positive definite");
        let mu = DVector::from_row_slice(&[20.0, 0.3, -5.0]);
        let density = |x: &[f64]| {
            let d = DVector::from_row_slice(x) - &mu;
            -0.5 * (d.transpose() * &precision * &d)[(0, 0)]
        };
        let best: Vec<f64> = mu.iter().copied().collect();
        let sd: Vec<f64> = (0..3).map(|i| sigma[(i, i)].sqrt()).collect();
        let never = || false;

        // The scan's steps: ln p falls by ½ at one conditional σᵢ = (Σ⁻¹)ᵢᵢ^−½ from the mode, and
        // the scan doubles from 1e-3 of the width until a step of 2h falls by ½ or more, so
        // h ∈ [σᵢ/2, σᵢ).
        let scan_widths: Vec<f64> = sd.iter().map(|s| 10.0 * s).collect();
        let (steps, scanned) = start_scales(&density, &best, 0.0, &scan_widths, &never);
        assert!(scanned > 0);
        for (i, h) in steps.iter().enumerate() {
            let conditional = 1.0 / precision[(i, i)].sqrt();
            assert!((0.5 * conditional..conditional).contains(h), "step {i}: {h} vs conditional sd {conditional}");
        }

        let widths: Vec<f64> = sd.iter().map(|s| 1000.0 * s).collect();
        let (factor, evaluations) = laplace_factor(&density, &best, 0.0, &steps, &widths, &never);
        assert_eq!(evaluations, 2 * 3 * 3);
        let covariance = &factor * factor.transpose();
        for i in 0..3 {
            for j in 0..3 {
                let scale = sd[i] * sd[j];
                let error = (covariance[(i, j)] - sigma[(i, j)]).abs() / scale;
                assert!(
                    error < 1e-9,
                    "Σ[{i},{j}] = {} vs {} (error {error:e} of σᵢσⱼ)",
                    covariance[(i, j)],
                    sigma[(i, j)]
                );
                let rho = covariance[(i, j)] / (covariance[(i, i)] * covariance[(j, j)]).sqrt();
                let truth = sigma[(i, j)] / scale;
                assert!((rho - truth).abs() < 1e-9, "ρ[{i},{j}] = {rho} vs {truth}");
            }
        }
    }

    #[test]
    fn laplace_floor_caps_a_flat_direction_at_a_quarter_of_its_width() {
        // A density nearly flat in its second coordinate (sd 1000 within a width of 8, a parameter
        // the evidence hardly sees): the floor caps it at the curvature of an sd of a quarter of
        // its width, so its Laplace sd is 0.25·8 = 2 (to 1e-9), while the first coordinate, well
        // above the floor, keeps its own sd of 0.5 and no correlation appears.
        let density = |x: &[f64]| -0.5 * ((x[0] / 0.5).powi(2) + (x[1] / 1000.0).powi(2));
        let steps = [0.4, 1.0];
        let widths = [100.0, 8.0];
        let (factor, _) = laplace_factor(&density, &[0.0, 0.0], 0.0, &steps, &widths, &|| false);
        let covariance = &factor * factor.transpose();
        assert!((covariance[(0, 0)].sqrt() - 0.5).abs() < 1e-9, "{covariance}");
        assert!((covariance[(1, 1)].sqrt() - 2.0).abs() < 1e-9, "{covariance}");
        assert!(covariance[(0, 1)].abs() < 1e-9, "{covariance}");
    }

    #[test]
    fn a_cancelled_start_phase_evaluates_nothing_more() {
        let sigma = known_covariance();
        let evaluated = std::sync::atomic::AtomicU64::new(0);
        let density = |x: &[f64]| {
            evaluated.fetch_add(1, Ordering::Relaxed);
            -0.5 * x.iter().zip(0..3).map(|(v, i)| v * v / sigma[(i, i)]).sum::<f64>()
        };
        let best = [0.0; 3];
        let widths = [20.0, 5.0, 10.0];
        let always = || true;
        let (_, scanned) = start_scales(&density, &best, 0.0, &widths, &always);
        let (_, _) = laplace_factor(&density, &best, 0.0, &[1.0; 3], &widths, &always);
        assert_eq!((scanned, evaluated.load(Ordering::Relaxed)), (0, 0));
    }
}
