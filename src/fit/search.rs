//! The search driver (physics.md §9.3): differential evolution over the unit box, Nelder–Mead
//! polish from the best distinct candidates in parallel, then restarts at the incumbent until a
//! restart no longer improves. Every evaluation is archived for the near-optimal report.
//!
//! Determinism: all randomness derives from the seed through [`stream_rng`], a generation's
//! candidates and the independent simplex runs are evaluated in parallel and merged in index
//! order, and each evaluation is sequential arithmetic. Only a wall-clock limit can make two runs
//! differ, and the report then says `time_limit`.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use argmin::core::{CostFunction, Error, Executor};
use argmin::solver::neldermead::NelderMead;
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use rayon::prelude::*;
use serde::Serialize;

use crate::fit::de::{DeSettings, DifferentialEvolution};
use crate::fit::objective::Objective;
use crate::fit::progress::{Progress, Snapshot, Stage};
use crate::fit::{DEFAULT_MAX_EVALUATIONS, DEFAULT_TIME_LIMIT_S};

/// Why the search stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Stopped {
    /// Restarts stopped improving.
    Converged,
    /// `fit.time_limit_s` ran out.
    TimeLimit,
    /// `fit.max_evaluations` was reached.
    EvaluationLimit,
    /// The progress receiver asked to stop.
    Cancelled,
}

/// Search settings.
#[derive(Clone, Debug, PartialEq)]
pub struct SearchSettings {
    /// Seed of every random stream.
    pub seed: u64,
    /// Wall-clock limit, s.
    pub time_limit_s: f64,
    /// Evaluation limit over all stages.
    pub max_evaluations: u64,
    /// Global stage settings.
    pub de: DeSettings,
    /// Number of distinct archived points polished.
    pub polish_starts: usize,
    /// Minimum normalised distance between polished starts.
    pub polish_separation: f64,
    /// Initial simplex edge of the polish, normalised.
    pub polish_edge: f64,
    /// Initial simplex edge of a restart, normalised.
    pub restart_edge: f64,
    /// A restart "improves" when it lowers the error by at least this, pp.
    pub restart_improvement: f64,
    /// Restarts at most.
    pub max_restarts: usize,
    /// Extra Nelder–Mead-only starts, normalised.
    pub extra_starts: Vec<Vec<f64>>,
    /// Margin of the near-optimal set above the best error, pp: the global stage scores every
    /// trial that could fall inside it in full.
    pub near_optimal_margin: f64,
}

impl SearchSettings {
    /// physics.md §9.3 defaults for a d-dimensional problem.
    pub fn for_dim(d: usize, seed: u64) -> Self {
        Self {
            seed,
            time_limit_s: DEFAULT_TIME_LIMIT_S,
            max_evaluations: DEFAULT_MAX_EVALUATIONS,
            de: DeSettings::for_dim(d),
            polish_starts: 4,
            polish_separation: 0.2,
            polish_edge: 0.05,
            restart_edge: 0.02,
            restart_improvement: 0.05,
            max_restarts: 10,
            extra_starts: Vec::new(),
            near_optimal_margin: 0.5,
        }
    }
}

/// One archived evaluation: normalised point and error %.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluated {
    /// Normalised coordinates, clipped to [0, 1].
    pub x: Vec<f64>,
    /// Error %, penalties included.
    pub error_percent: f64,
}

/// Per-stage summary of a fit.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StageSummary {
    /// The stage.
    pub stage: Stage,
    /// Evaluations it spent.
    pub evaluations: u64,
    /// Best error after it, percent.
    pub best_error_percent: f64,
}

/// What the search found.
#[derive(Clone, Debug, PartialEq)]
pub struct SearchOutcome {
    /// The best point, normalised.
    pub best_x: Vec<f64>,
    /// Its error %.
    pub best_error_percent: f64,
    /// Every evaluation, in deterministic order.
    pub archive: Vec<Evaluated>,
    /// Why it stopped.
    pub stopped: Stopped,
    /// Stage by stage.
    pub stages: Vec<StageSummary>,
}

/// A 64-bit seed for stream (seed, stage, generation, index) (SplitMix64 finaliser chain).
pub fn stream_rng(seed: u64, stage: u64, generation: u64, index: u64) -> u64 {
    let mut z = seed;
    for part in [stage, generation, index] {
        z = splitmix(z ^ splitmix(part.wrapping_add(0x9E37_79B9_7F4A_7C15)));
    }
    z
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Longest gap between two progress reports while a stage runs: besides the reports at the end
/// of each generation and stage, evaluations send a snapshot once this much time has passed, so
/// the receiver hears from every stage (and can stop it) however long its steps take.
pub const REPORT_EVERY: Duration = Duration::from_millis(100);

/// Shared limits, cancellation, the archive of batch (DE) evaluations and progress reporting.
pub struct SearchControl<'p> {
    started: Instant,
    time_limit_s: f64,
    evaluations: AtomicU64,
    /// A hard stop (time limit or cancellation): every stage ends at its next evaluation.
    stop: Mutex<Option<Stopped>>,
    stopping: AtomicBool,
    /// The evaluation limit shortened a stage; the search goes on with what is left.
    limit_noted: AtomicBool,
    /// Milliseconds since `started` of the last progress report.
    last_report_ms: AtomicU64,
    progress: Mutex<&'p mut dyn Progress>,
    archive: Mutex<Vec<Evaluated>>,
    best: Mutex<(f64, Vec<f64>)>,
    to_physical: &'p (dyn Fn(&[f64]) -> Vec<f64> + Sync),
    stage: Mutex<Stage>,
}

impl<'p> SearchControl<'p> {
    fn new(
        settings: &SearchSettings,
        progress: &'p mut dyn Progress,
        to_physical: &'p (dyn Fn(&[f64]) -> Vec<f64> + Sync),
    ) -> Self {
        Self {
            started: Instant::now(),
            time_limit_s: settings.time_limit_s,
            evaluations: AtomicU64::new(0),
            stop: Mutex::new(None),
            stopping: AtomicBool::new(false),
            limit_noted: AtomicBool::new(false),
            last_report_ms: AtomicU64::new(0),
            progress: Mutex::new(progress),
            archive: Mutex::new(Vec::new()),
            best: Mutex::new((f64::INFINITY, Vec::new())),
            to_physical,
            stage: Mutex::new(Stage::Global),
        }
    }

    fn request_stop(&self, reason: Stopped) {
        let mut stop = self.stop.lock().expect("stop lock");
        stop.get_or_insert(reason);
        self.stopping.store(true, Ordering::SeqCst);
    }

    /// Record that the evaluation limit shortened a stage (the search goes on with what is left).
    fn note_limit(&self) {
        self.limit_noted.store(true, Ordering::SeqCst);
    }

    /// Why the search stopped: a hard stop (time limit, cancellation) wins over a shortened stage,
    /// which wins over convergence.
    fn stopped(&self) -> Stopped {
        match *self.stop.lock().expect("stop lock") {
            Some(reason) => reason,
            None if self.limit_noted.load(Ordering::SeqCst) => Stopped::EvaluationLimit,
            None => Stopped::Converged,
        }
    }

    /// True once a limit or a cancellation has been hit; checked before every evaluation.
    pub fn should_stop(&self) -> bool {
        if self.stopping.load(Ordering::Relaxed) {
            return true;
        }
        // The evaluation limit is enforced through per-stage budgets fixed before each stage, so
        // that parallel runs stop at the same evaluation whatever the thread count.
        if self.started.elapsed().as_secs_f64() >= self.time_limit_s {
            self.request_stop(Stopped::TimeLimit);
        } else if self.progress.lock().expect("progress lock").cancel_requested() {
            self.request_stop(Stopped::Cancelled);
        }
        self.stopping.load(Ordering::Relaxed)
    }

    fn count(&self) {
        self.evaluations.fetch_add(1, Ordering::Relaxed);
    }

    /// Count an evaluation made inside a stage and, when [`REPORT_EVERY`] has passed since the
    /// last report, send a snapshot of the running stage (from whichever thread gets there first).
    fn count_and_tick(&self) {
        self.count();
        let now_ms = self.started.elapsed().as_millis() as u64;
        let last = self.last_report_ms.load(Ordering::Relaxed);
        if now_ms.saturating_sub(last) >= REPORT_EVERY.as_millis() as u64
            && self.last_report_ms.compare_exchange(last, now_ms, Ordering::Relaxed, Ordering::Relaxed).is_ok()
        {
            let stage = *self.stage.lock().expect("stage lock");
            self.report(stage);
        }
    }

    /// Name the running stage for the reports sent between evaluations.
    fn set_stage(&self, stage: Stage) {
        *self.stage.lock().expect("stage lock") = stage;
    }

    fn note_best(&self, x: &[f64], error: f64) {
        let mut best = self.best.lock().expect("best lock");
        if error < best.0 {
            *best = (error, x.to_vec());
        }
    }

    /// Archive a batch of evaluations in index order (the DE stage).
    pub fn archive_batch(&self, points: &[Vec<f64>], costs: &[f64]) {
        let mut archive = self.archive.lock().expect("archive lock");
        for (x, &c) in points.iter().zip(costs) {
            archive.push(Evaluated { x: x.clone(), error_percent: c });
            self.note_best(x, c);
        }
    }

    fn archive_runs(&self, runs: Vec<Vec<Evaluated>>) {
        let mut archive = self.archive.lock().expect("archive lock");
        for run in runs {
            for e in run {
                self.note_best(&e.x, e.error_percent);
                archive.push(e);
            }
        }
    }

    /// Send a snapshot to the progress receiver; a `Break` cancels the fit.
    pub fn report(&self, stage: Stage) {
        *self.stage.lock().expect("stage lock") = stage;
        self.last_report_ms.fetch_max(self.started.elapsed().as_millis() as u64, Ordering::Relaxed);
        let (best_error, best_x) = self.best.lock().expect("best lock").clone();
        let snapshot = Snapshot {
            stage,
            evaluations: self.evaluations.load(Ordering::Relaxed),
            best_error_percent: best_error,
            best_params: if best_x.is_empty() { Vec::new() } else { (self.to_physical)(&best_x) },
            elapsed_s: self.started.elapsed().as_secs_f64(),
        };
        if self.progress.lock().expect("progress lock").report(&snapshot).is_break() {
            self.request_stop(Stopped::Cancelled);
        }
    }

    fn evaluations(&self) -> u64 {
        self.evaluations.load(Ordering::Relaxed)
    }

    fn best_error(&self) -> f64 {
        self.best.lock().expect("best lock").0
    }
}

/// The error signalled through argmin when the search must stop.
#[derive(Debug, thiserror::Error)]
#[error("search stopped")]
struct StopSearch;

/// The DE stage's cost function: counts, honours the stop flag.
struct BatchCost<'a, 'o, 'c> {
    objective: &'a Objective<'o>,
    control: &'a SearchControl<'c>,
}

impl CostFunction for BatchCost<'_, '_, '_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, x: &Vec<f64>) -> Result<f64, Error> {
        self.cost_above(x, f64::INFINITY)
    }
}

/// A cost that may stop early once it is known to exceed a threshold, returning a lower bound
/// above it (see [`Objective::error_percent_above`]).
pub trait ThresholdCost {
    /// The cost of `x`, or a lower bound on it that exceeds `threshold`.
    fn cost_above(&self, x: &[f64], threshold: f64) -> Result<f64, Error>;
}

impl ThresholdCost for BatchCost<'_, '_, '_> {
    fn cost_above(&self, x: &[f64], threshold: f64) -> Result<f64, Error> {
        if self.control.should_stop() {
            return Err(StopSearch.into());
        }
        self.control.count_and_tick();
        Ok(finite_or_penalty(self.objective.error_percent_above(x, threshold)))
    }
}

/// NaN never enters the search: an unscorable evaluation counts as the numeric penalty.
fn finite_or_penalty(e: f64) -> f64 {
    if e.is_finite() {
        e
    } else {
        crate::evidence::PENALTY_INVALID_NUMERIC
    }
}

/// One simplex run's cost function: archives its own evaluations (sequentially, so in order),
/// clips to the box, and stops on the run's evaluation budget or the global stop flag.
struct SimplexCost<'a, 'o, 'c> {
    objective: &'a Objective<'o>,
    control: &'a SearchControl<'c>,
    budget: u64,
    log: Mutex<Vec<Evaluated>>,
    /// argmin evaluates the initial simplex without error handling; those calls must succeed.
    init_calls: usize,
    stop_noted: AtomicBool,
}

impl CostFunction for SimplexCost<'_, '_, '_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, x: &Vec<f64>) -> Result<f64, Error> {
        let mut log = self.log.lock().expect("log lock");
        let in_init = log.len() < self.init_calls;
        if self.stop_noted.load(Ordering::Relaxed) || self.control.should_stop() || log.len() as u64 >= self.budget {
            self.stop_noted.store(true, Ordering::Relaxed);
            // A huge cost keeps the untouchable init phase moving; afterwards the run ends.
            return if in_init { Ok(f64::MAX) } else { Err(StopSearch.into()) };
        }
        self.control.count_and_tick();
        let clipped: Vec<f64> = x.iter().map(|v| v.clamp(0.0, 1.0)).collect();
        let e = finite_or_penalty(self.objective.error_percent(&clipped));
        log.push(Evaluated { x: clipped, error_percent: e });
        Ok(e)
    }
}

/// Restarts run in rounds of this many, from the same incumbent, in parallel.
const RESTARTS_PER_ROUND: usize = 2;

/// A simplex stops once the spread (standard deviation) of its vertices' errors is below this,
/// pp: a ten-thousandth of a percentage point, far below what evidence can distinguish.
const SIMPLEX_SD_TOLERANCE: f64 = 1e-4;

/// Run Nelder–Mead from `vertices` (d + 1 points); returns its archived evaluations.
fn simplex_run(
    objective: &Objective<'_>,
    control: &SearchControl<'_>,
    vertices: Vec<Vec<f64>>,
    budget: u64,
) -> Vec<Evaluated> {
    // A start reached after a stop (time limit, cancellation) is skipped outright.
    if control.should_stop() {
        return Vec::new();
    }
    let cost = SimplexCost {
        objective,
        control,
        budget,
        log: Mutex::new(Vec::new()),
        init_calls: vertices.len(),
        stop_noted: AtomicBool::new(false),
    };
    let solver = NelderMead::new(vertices).with_sd_tolerance(SIMPLEX_SD_TOLERANCE).expect("valid tolerance");
    // Diameter stop: argmin stops on the cost spread; the budget bounds the rest.
    let _ = Executor::new(&cost, solver).configure(|s| s.max_iters(budget)).run();
    cost.log.into_inner().expect("log lock")
}

impl CostFunction for &SimplexCost<'_, '_, '_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, x: &Vec<f64>) -> Result<f64, Error> {
        (**self).cost(x)
    }
}

/// An axis-aligned simplex of edge `edge` at `x0`, stepping inwards where a step would leave the box.
fn axis_simplex(x0: &[f64], edge: f64) -> Vec<Vec<f64>> {
    let mut vertices = vec![x0.to_vec()];
    for j in 0..x0.len() {
        let mut v = x0.to_vec();
        v[j] = if x0[j] + edge <= 1.0 { x0[j] + edge } else { x0[j] - edge };
        vertices.push(v);
    }
    vertices
}

/// A randomly oriented regular-ish simplex of edge `edge` at `x0` (orthonormal frame from the
/// seeded generator by Gram–Schmidt), clipped to the box.
fn rotated_simplex(x0: &[f64], edge: f64, rng: &mut Xoshiro256PlusPlus) -> Vec<Vec<f64>> {
    let d = x0.len();
    let mut frame: Vec<Vec<f64>> = Vec::with_capacity(d);
    while frame.len() < d {
        let mut v: Vec<f64> = (0..d).map(|_| rng.random::<f64>() - 0.5).collect();
        for u in &frame {
            let dot: f64 = v.iter().zip(u).map(|(a, b)| a * b).sum();
            v.iter_mut().zip(u).for_each(|(a, b)| *a -= dot * b);
        }
        let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt();
        if norm > 1e-6 {
            v.iter_mut().for_each(|a| *a /= norm);
            frame.push(v);
        }
    }
    let mut vertices = vec![x0.to_vec()];
    for u in frame {
        vertices.push(x0.iter().zip(&u).map(|(a, b)| (a + edge * b).clamp(0.0, 1.0)).collect());
    }
    vertices
}

/// The best `polish_starts` archived points that lie at least `polish_separation` apart (best
/// first, archive order on ties: deterministic).
fn distinct_best(archive: &[Evaluated], settings: &SearchSettings) -> Vec<Vec<f64>> {
    let mut order: Vec<usize> = (0..archive.len()).collect();
    order.sort_by(|&a, &b| archive[a].error_percent.total_cmp(&archive[b].error_percent).then(a.cmp(&b)));
    let mut starts: Vec<Vec<f64>> = Vec::new();
    for i in order {
        if starts.len() >= settings.polish_starts {
            break;
        }
        let x = &archive[i].x;
        if starts.iter().all(|s| distance(s, x) >= settings.polish_separation) {
            starts.push(x.clone());
        }
    }
    starts
}

/// Euclidean distance in normalised coordinates.
pub fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt()
}

/// Run the whole search.
pub fn search(
    objective: &Objective<'_>,
    settings: &SearchSettings,
    progress: &mut dyn Progress,
    to_physical: &(dyn Fn(&[f64]) -> Vec<f64> + Sync),
) -> SearchOutcome {
    let d = objective.space.dim();
    let control = SearchControl::new(settings, progress, to_physical);
    let mut stages = Vec::new();

    // 1. Global: differential evolution.
    let mut de_settings = settings.de;
    // The global stage may use two thirds of the evaluation limit; polish and restarts get the rest.
    de_settings.max_evaluations = de_settings.max_evaluations.min(settings.max_evaluations * 2 / 3);
    let de = DifferentialEvolution::new(de_settings, d, settings.seed, &control, settings.near_optimal_margin);
    // A stop request ends the stage with an error; what it evaluated is archived either way.
    let _ = Executor::new(BatchCost { objective, control: &control }, de).run();
    if control.best_error().is_infinite() {
        // Stopped before the first generation was scored: the report still needs a best point,
        // so score the centre of the box (one evaluation, whatever the limits say).
        let centre = vec![0.5; d];
        control.count();
        let error = finite_or_penalty(objective.error_percent(&centre));
        control.archive_batch(&[centre], &[error]);
    }
    stages.push(StageSummary {
        stage: Stage::Global,
        evaluations: control.evaluations(),
        best_error_percent: control.best_error(),
    });

    // 2. Polish: Nelder–Mead from the best distinct points of everything evaluated so far (a
    // converged population sits in one basin; the archive still remembers the others), plus the
    // user's extra starts.
    let mut starts = distinct_best(&control.archive.lock().expect("archive lock"), settings);
    starts.extend(settings.extra_starts.iter().cloned());
    let run_budget = 200 * d as u64;
    let remaining = |control: &SearchControl<'_>| settings.max_evaluations.saturating_sub(control.evaluations());
    let budget = run_budget.min(remaining(&control) / starts.len().max(1) as u64);
    if budget < run_budget {
        control.note_limit();
    }
    let before = control.evaluations();
    if budget > d as u64 && !control.should_stop() {
        control.report(Stage::Polish);
        let runs: Vec<Vec<Evaluated>> = starts
            .par_iter()
            .map(|x0| simplex_run(objective, &control, axis_simplex(x0, settings.polish_edge), budget))
            .collect();
        control.archive_runs(runs);
        control.report(Stage::Polish);
    }
    stages.push(StageSummary {
        stage: Stage::Polish,
        evaluations: control.evaluations() - before,
        best_error_percent: control.best_error(),
    });

    // 3. Restarts at the incumbent until two consecutive ones improve by less than the threshold.
    // They run in pairs from the same incumbent, in parallel (the pair is the same whatever the
    // thread count), and are judged in index order as if the second had followed the first.
    let before = control.evaluations();
    control.set_stage(Stage::Restart);
    let mut small_improvements = 0;
    let mut restart = 0;
    while restart < settings.max_restarts && small_improvements < 2 && !control.should_stop() {
        let (incumbent_error, incumbent) = control.best.lock().expect("best lock").clone();
        if incumbent.is_empty() {
            break;
        }
        let width = RESTARTS_PER_ROUND.min(settings.max_restarts - restart);
        let budget = run_budget.min(remaining(&control) / width as u64);
        if budget < run_budget {
            control.note_limit();
            if budget <= d as u64 {
                break;
            }
        }
        let runs: Vec<Vec<Evaluated>> = (restart..restart + width)
            .into_par_iter()
            .map(|index| {
                let mut rng = Xoshiro256PlusPlus::seed_from_u64(stream_rng(settings.seed, 4, index as u64, 0));
                simplex_run(objective, &control, rotated_simplex(&incumbent, settings.restart_edge, &mut rng), budget)
            })
            .collect();
        let mut judged_from = incumbent_error;
        for run in &runs {
            let best = run.iter().map(|e| e.error_percent).fold(judged_from, f64::min);
            if judged_from - best < settings.restart_improvement {
                small_improvements += 1;
            } else {
                small_improvements = 0;
            }
            judged_from = best;
        }
        control.archive_runs(runs);
        control.report(Stage::Restart);
        restart += width;
    }
    stages.push(StageSummary {
        stage: Stage::Restart,
        evaluations: control.evaluations() - before,
        best_error_percent: control.best_error(),
    });

    let stopped = control.stopped();
    control.report(Stage::Done);
    let (best_error_percent, best_x) = control.best.into_inner().expect("best lock");
    SearchOutcome {
        best_x,
        best_error_percent,
        archive: control.archive.into_inner().expect("archive lock"),
        stopped,
        stages,
    }
}
