//! Scripted sensitivity studies (`crashfit.study/1`): a base case plus a cartesian `grid` over
//! named parameters, `monte_carlo` draws from stated distributions, or an `evidence_uncertainty`
//! refit study; per-run outputs as a table (`crashfit.study_result/1`, CSV) and an SVG plot.
//!
//! Runs execute in parallel with rayon. Each run depends only on its index (grid position, or the
//! random stream derived from (seed, index)), and rows are gathered in index order, so the table
//! is identical at any thread count. Progress and cancellation use the fit's [`Progress`] trait:
//! a [`Snapshot`] after every batch of runs (about every [`REPORT_INTERVAL_S`]), with `evaluations` counting
//! finished runs, `best_error_percent` the lowest evidence error so far (NaN, `null` in JSON, when
//! the case has no evidence) and `best_params` that run's parameter values; breaking stops the
//! study after the running batch, keeping the finished rows.
//!
//! ## Example
//!
//! ```
//! use crashfit::study::{run_study_json, StudyLimits};
//!
//! let case = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/straight_skid.json")).unwrap();
//! let study = format!(r#"{{"format": "crashfit.study/1", "case": {case},
//!     "grid": [{{"param": "friction", "values": [0.5, 0.75]}}],
//!     "outputs": ["travel_m", "drag_factor"]}}"#);
//! let result = run_study_json(&study, &StudyLimits::default(), &mut ()).unwrap();
//! let csv = result.to_csv();
//! assert!(csv.starts_with("friction,travel_m:car,drag_factor:car\n"));
//! assert_eq!(result.rows.len(), 2);
//! ```

pub mod evidence;
pub mod params;
pub mod plot;
pub mod result;
pub mod sample;
pub mod spec;

use std::ops::Range;
use std::time::Instant;

use rayon::prelude::*;

use crate::case::Case;
use crate::fit::progress::{Progress, Snapshot, Stage};
use crate::motion::{RunoutSummary, VehicleModel};
use crate::pipeline::{simulate_trial, with_thread_scratch, TrialError, TrialScratch};
use crate::validate::{parse_json, prefixed, Problems};

pub use params::{Applier, ResolvedParam};
pub use plot::{render_svg, PlotError};
pub use result::{
    ClampCount, Column, ColumnRole, ColumnSummary, NominalFit, NominalValue, RunFailure, StudyKind, StudyResult,
    StudyStopped, TrendResult, STUDY_RESULT_FORMAT,
};
pub use spec::{
    DistributionKind, DrawSpec, EvidenceUncertaintySpec, GridAxisSpec, LegendPosition, MonteCarloSpec, OutputName,
    PerturbationKind, PlotMode, PlotSpec, StudyParam, StudySpec, TrendSpec, STUDY_FORMAT,
};

/// Default [`StudyLimits::max_runs`].
pub const DEFAULT_MAX_RUNS: u64 = 100_000;
/// Default [`StudyLimits::max_refits`].
pub const DEFAULT_MAX_REFITS: u64 = 1_000;
/// Target wall time between progress reports, s (sets the batch size).
pub const REPORT_INTERVAL_S: f64 = 0.25;
/// Random-stream tag of Monte Carlo draws (keeps them apart from the fit's streams).
pub const MONTE_CARLO_STREAM: u64 = 0x4D43;

/// Limits a deployment puts on studies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StudyLimits {
    /// Most runs of a grid or Monte Carlo study.
    pub max_runs: u64,
    /// Most refits of an evidence-uncertainty study.
    pub max_refits: u64,
}

impl Default for StudyLimits {
    fn default() -> Self {
        Self { max_runs: DEFAULT_MAX_RUNS, max_refits: DEFAULT_MAX_REFITS }
    }
}

/// A validated Monte Carlo distribution.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Distribution {
    Uniform { min: f64, max: f64 },
    Normal { mean: f64, sd: f64 },
    Truncated { mean: f64, sd: f64, min: f64, max: f64 },
}

impl Distribution {
    fn draw(&self, rng: &mut impl rand::Rng) -> f64 {
        match *self {
            Distribution::Uniform { min, max } => min + sample::unit(rng) * (max - min),
            Distribution::Normal { mean, sd } => mean + sd * sample::standard_normal(rng),
            Distribution::Truncated { mean, sd, min, max } => sample::truncated_normal(rng, mean, sd, min, max),
        }
    }
}

/// What a study runs.
#[derive(Clone, Debug)]
enum Plan {
    Grid { values: Vec<Vec<f64>> },
    MonteCarlo { runs: usize, seed: u64, draws: Vec<Distribution> },
    Evidence(Box<evidence::EvidencePlan>),
}

/// A validated study, ready to run.
#[derive(Clone, Debug)]
pub struct Study {
    /// The document as submitted.
    pub spec: StudySpec,
    case: Case,
    plan: Plan,
    applier: Applier,
    outputs: Vec<OutputName>,
    columns: Vec<Column>,
}

/// Parse a study from JSON text; schema errors (an unknown parameter or key among them) name the
/// JSON pointer of the bad field.
pub fn parse_study(text: &str) -> Result<StudySpec, Problems> {
    parse_json(text)
}

/// Parse, validate and run a study given as JSON text.
pub fn run_study_json(text: &str, limits: &StudyLimits, progress: &mut dyn Progress) -> Result<StudyResult, Problems> {
    Ok(Study::new(parse_study(text)?, limits)?.run(progress))
}

impl Study {
    /// Validate a study. Every problem names the JSON pointer of its field in the study document
    /// (the base case's under `/case`).
    pub fn new(spec: StudySpec, limits: &StudyLimits) -> Result<Self, Problems> {
        let mut p = Problems::default();
        if spec.format != STUDY_FORMAT {
            p.push("/format", format!("must be \"{STUDY_FORMAT}\""));
        }
        let given = [
            ("/grid", spec.grid.is_some()),
            ("/monte_carlo", spec.monte_carlo.is_some()),
            ("/evidence_uncertainty", spec.evidence_uncertainty.is_some()),
        ];
        match given.iter().filter(|g| g.1).count() {
            0 => p.push("/grid", "a study needs one of grid, monte_carlo and evidence_uncertainty"),
            1 => {}
            _ => {
                let second = given.iter().filter(|g| g.1).nth(1).expect("two given").0;
                p.push(second, "give only one of grid, monte_carlo and evidence_uncertainty");
            }
        }
        let case = match Case::try_from(spec.case.clone()) {
            Ok(c) => c,
            Err(e) => {
                p.0.extend(prefixed(e, "/case").0);
                return Err(p);
            }
        };
        if !p.is_empty() {
            return Err(p);
        }
        let mut resolved = Vec::new();
        let mut pointers = Vec::new();
        let plan = if let Some(grid) = &spec.grid {
            grid_plan(grid, &case, limits, &mut resolved, &mut pointers, &mut p)
        } else if let Some(mc) = &spec.monte_carlo {
            monte_carlo_plan(mc, &case, limits, &mut resolved, &mut pointers, &mut p)
        } else {
            let e = spec.evidence_uncertainty.as_ref().expect("one kind given");
            evidence::EvidencePlan::new(e, &case, limits, &mut p).map(|plan| Plan::Evidence(Box::new(plan)))
        };
        let applier = Applier::new(resolved, &pointers, &mut p);

        let has_evidence = case.evidence.as_ref().is_some_and(|e| !e.is_empty());
        let outputs = requested_outputs(spec.outputs.as_deref(), has_evidence, &mut p);
        let Some(plan) = plan else { return Err(p) };
        let columns = match &plan {
            Plan::Evidence(e) => e.columns(),
            _ => table_columns(&applier, &outputs, &case, has_evidence),
        };
        check_column_references(&spec, &columns, &mut p);
        if !p.is_empty() {
            return Err(p);
        }
        Ok(Self { spec, case, plan, applier, outputs, columns })
    }

    /// The number of runs (refits for an evidence-uncertainty study).
    pub fn run_count(&self) -> usize {
        match &self.plan {
            Plan::Grid { values } => values.iter().map(Vec::len).product(),
            Plan::MonteCarlo { runs, .. } => *runs,
            Plan::Evidence(e) => e.refits,
        }
    }

    /// The columns of the result table.
    pub fn columns(&self) -> &[Column] {
        &self.columns
    }

    /// Parameter values of run `index` (grid and Monte Carlo), in parameter order, and for each
    /// parameter whether a normal draw had to be clamped into its valid range.
    pub fn run_values(&self, index: usize) -> (Vec<f64>, Vec<bool>) {
        match &self.plan {
            Plan::Grid { values } => {
                let mut rest = index;
                let mut out = vec![0.0; values.len()];
                // First axis slowest: peel the fastest (last) axis off first.
                for (j, axis) in values.iter().enumerate().rev() {
                    out[j] = axis[rest % axis.len()];
                    rest /= axis.len();
                }
                (out, vec![false; values.len()])
            }
            Plan::MonteCarlo { seed, draws, .. } => {
                let mut rng = sample::run_rng(*seed, MONTE_CARLO_STREAM, index as u64);
                draws
                    .iter()
                    .zip(&self.applier.params)
                    .map(|(d, p)| {
                        let v = d.draw(&mut rng);
                        let c = p.clamp(v);
                        (c, c != v)
                    })
                    .unzip()
            }
            Plan::Evidence(_) => (Vec::new(), Vec::new()),
        }
    }

    /// The base case with run `index`'s parameter values set.
    pub fn run_case(&self, index: usize) -> Case {
        self.applier.apply(&self.case, &self.run_values(index).0)
    }

    /// Run the study. Never fails as a whole: a run that cannot be simulated leaves empty cells and
    /// an entry in `failures`.
    pub fn run(&self, progress: &mut dyn Progress) -> StudyResult {
        let started = Instant::now();
        if let Plan::Evidence(plan) = &self.plan {
            let mut r = plan.run(progress, started);
            r.name = self.spec.name.clone();
            r.plot = self.spec.plot.clone();
            r.trend = self.trend(&r);
            return r;
        }
        let chunk = self.run_chunk(0..self.run_count(), progress);
        self.merge_chunks(std::slice::from_ref(&chunk), started.elapsed().as_secs_f64())
            .expect("one chunk of every run merges")
    }

    /// Whether the study can be split into chunks of runs ([`Study::run_chunk`]): grid and Monte
    /// Carlo studies, whose runs depend only on their index. An evidence-uncertainty study runs as
    /// one piece (its refits need the nominal fit first).
    pub fn is_shardable(&self) -> bool {
        !matches!(self.plan, Plan::Evidence(_))
    }

    /// The study's runs cut into consecutive ranges of at most `runs_per_chunk` runs, in order.
    pub fn chunk_ranges(&self, runs_per_chunk: usize) -> Vec<Range<usize>> {
        let total = self.run_count();
        let size = runs_per_chunk.max(1);
        (0..total.div_ceil(size)).map(|k| k * size..((k + 1) * size).min(total)).collect()
    }

    /// Run the runs `runs` of a grid or Monte Carlo study (any process may run any chunk; each run
    /// depends only on its index). Progress snapshots count this chunk's finished runs; breaking
    /// keeps the finished prefix of the range. An evidence-uncertainty study gives an empty,
    /// cancelled chunk: it is not shardable ([`Study::is_shardable`]).
    pub fn run_chunk(&self, runs: Range<usize>, progress: &mut dyn Progress) -> StudyChunk {
        let started = Instant::now();
        let runs = runs.start.min(self.run_count())..runs.end.min(self.run_count());
        let total = runs.len();
        if !self.is_shardable() {
            return self.chunk_of(runs.start, Vec::new(), StudyStopped::Cancelled);
        }
        let threads = rayon::current_num_threads().max(1);
        let mut records: Vec<RunRecord> = Vec::with_capacity(total);
        let mut batch = 4 * threads;
        let mut stopped = StudyStopped::Completed;
        let mut best: Option<(f64, usize)> = None;
        while records.len() < total {
            let start = runs.start + records.len();
            let end = (start + batch).min(runs.end);
            let t0 = Instant::now();
            // A cancel or deadline seen before a run starts skips it and the rest of the batch:
            // only the finished prefix is kept, so rows stay runs start … start + completed − 1.
            let asked = std::sync::Mutex::new(&mut *progress);
            let stop = || asked.lock().is_ok_and(|p| p.cancel_requested());
            let done: Vec<Option<RunRecord>> =
                (start..end).into_par_iter().map(|i| (!stop()).then(|| self.run_one(i))).collect();
            let done: Vec<RunRecord> = done.into_iter().map_while(|r| r).collect();
            let cut_short = done.len() < end - start;
            for (k, r) in done.iter().enumerate() {
                if let Some(e) = r.error_percent {
                    if best.is_none_or(|(b, _)| e < b) {
                        best = Some((e, records.len() + k));
                    }
                }
            }
            records.extend(done);
            // Size the next batch for about one report per interval (per_run is wall time, the
            // threads already shared); results do not depend on it.
            let per_run = t0.elapsed().as_secs_f64() / (end - start) as f64;
            batch = ((REPORT_INTERVAL_S / per_run.max(1e-7)) as usize).clamp(4 * threads, 4096);
            let snapshot = Snapshot {
                stage: if records.len() == total { Stage::Done } else { Stage::Global },
                evaluations: records.len() as u64,
                best_error_percent: best.map_or(f64::NAN, |b| b.0),
                best_params: best.map(|(_, i)| records[i].values.clone()).unwrap_or_default(),
                elapsed_s: started.elapsed().as_secs_f64(),
            };
            let flow = progress.report(&snapshot);
            if (cut_short || flow.is_break()) && records.len() < total {
                stopped = StudyStopped::Cancelled;
                break;
            }
        }
        self.chunk_of(runs.start, records, stopped)
    }

    /// The table cells of finished runs, as a chunk starting at run `start`.
    fn chunk_of(&self, start: usize, records: Vec<RunRecord>, stopped: StudyStopped) -> StudyChunk {
        let mut clamped = vec![0usize; self.applier.params.len()];
        let mut failures = Vec::new();
        let n_out = self.columns.len() - self.applier.params.len();
        let rows = records
            .into_iter()
            .enumerate()
            .map(|(i, r)| {
                for (c, &was) in clamped.iter_mut().zip(&r.clamped) {
                    *c += usize::from(was);
                }
                let mut row: Vec<Option<f64>> = r.values.iter().map(|&v| Some(v)).collect();
                match r.outcome {
                    Ok(values) => {
                        row.extend(values.into_iter().map(|v| v.is_finite().then_some(v)));
                        if let Some(e) = r.error_percent {
                            row.push(e.is_finite().then_some(e));
                        }
                    }
                    Err(message) => {
                        failures.push(RunFailure { run: start + i, message });
                        row.extend(std::iter::repeat_n(None, n_out));
                    }
                }
                row
            })
            .collect();
        StudyChunk { start, rows, failures, clamped, stopped }
    }

    /// The study's result from its chunks, as [`Study::run`] would give it in one process for the
    /// same seed: `chunks` in any order, covering runs 0, 1, … without gaps or overlaps (each
    /// checked against this study's table). A chunk cut short ends the table there: the rows stay
    /// runs 0 … completed − 1, and the result is `cancelled` unless every run finished.
    /// `elapsed_s` is the wall time to report.
    pub fn merge_chunks(&self, chunks: &[StudyChunk], elapsed_s: f64) -> Result<StudyResult, ChunkMergeError> {
        let mut order: Vec<&StudyChunk> = chunks.iter().collect();
        order.sort_by_key(|c| c.start);
        let width = self.columns.len();
        let mut rows = Vec::with_capacity(self.run_count());
        let mut failures = Vec::new();
        let mut clamped = vec![0usize; self.applier.params.len()];
        for chunk in order {
            if chunk.start != rows.len() {
                return Err(ChunkMergeError::NotContiguous { expected: rows.len(), found: chunk.start });
            }
            if chunk.rows.iter().any(|r| r.len() != width) || chunk.clamped.len() != clamped.len() {
                return Err(ChunkMergeError::WrongShape { start: chunk.start });
            }
            if chunk.start + chunk.rows.len() > self.run_count() {
                return Err(ChunkMergeError::TooManyRuns { start: chunk.start });
            }
            rows.extend(chunk.rows.iter().cloned());
            failures.extend(chunk.failures.iter().cloned());
            for (c, n) in clamped.iter_mut().zip(&chunk.clamped) {
                *c += n;
            }
            if chunk.stopped != StudyStopped::Completed {
                break;
            }
        }
        let stopped = if rows.len() == self.run_count() { StudyStopped::Completed } else { StudyStopped::Cancelled };
        let mut result = StudyResult {
            format: STUDY_RESULT_FORMAT,
            name: self.spec.name.clone(),
            kind: match self.plan {
                Plan::Grid { .. } => StudyKind::Grid,
                Plan::MonteCarlo { .. } => StudyKind::MonteCarlo,
                Plan::Evidence(_) => StudyKind::EvidenceUncertainty,
            },
            seed: match self.plan {
                Plan::MonteCarlo { seed, .. } => Some(seed),
                _ => None,
            },
            runs: self.run_count(),
            completed: rows.len(),
            stopped,
            summary: result::summarise(&self.columns, &rows),
            columns: self.columns.clone(),
            runs_per_s: if elapsed_s > 0.0 { rows.len() as f64 / elapsed_s } else { 0.0 },
            rows,
            failures,
            clamped: self
                .applier
                .params
                .iter()
                .zip(clamped)
                .filter(|(_, n)| *n > 0)
                .map(|(p, count)| ClampCount { column: p.column.clone(), count })
                .collect(),
            trend: None,
            nominal: None,
            plot: self.spec.plot.clone(),
            elapsed_s,
        };
        result.trend = self.trend(&result);
        Ok(result)
    }

    fn trend(&self, result: &StudyResult) -> Option<TrendResult> {
        let t = self.spec.trend.as_ref()?;
        let (x, y) = (result.column_index(&t.x)?, result.column_index(&t.y)?);
        let pts = result.pairs(x, y);
        let (coefficients, r_squared) = result::fit_polynomial(&pts, t.degree)?;
        Some(TrendResult {
            x: t.x.clone(),
            y: t.y.clone(),
            degree: t.degree,
            coefficients,
            r_squared,
            points: pts.len(),
        })
    }

    fn run_one(&self, index: usize) -> RunRecord {
        let (values, clamped) = self.run_values(index);
        let case = self.applier.apply(&self.case, &values);
        let (outcome, error_percent) =
            with_thread_scratch(|scratch| match simulate_outputs(&case, &self.outputs, scratch) {
                Ok((v, e)) => (Ok(v), e),
                Err(m) => (Err(m), None),
            });
        RunRecord { values, clamped, outcome, error_percent }
    }
}

/// One finished run.
struct RunRecord {
    values: Vec<f64>,
    clamped: Vec<bool>,
    /// Output values (output-major, then vehicle), or why the run failed.
    outcome: Result<Vec<f64>, String>,
    error_percent: Option<f64>,
}

/// A shard of a grid or Monte Carlo study's table: the rows of runs `start … start + rows.len() − 1`
/// as [`Study::run_chunk`] computed them, for [`Study::merge_chunks`]. It round-trips through JSON
/// exactly (serde_json's `float_roundtrip`), so a chunk can be run in another process.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StudyChunk {
    /// Index of the chunk's first run.
    pub start: usize,
    /// The finished runs' table rows, in run order (empty cells are `null`).
    pub rows: Vec<Vec<Option<f64>>>,
    /// The runs that could not be simulated, by run index in the whole study.
    pub failures: Vec<RunFailure>,
    /// Per study parameter, how many of the chunk's normal draws were clamped into range.
    pub clamped: Vec<usize>,
    /// `completed` when every run of the range finished; `cancelled` when it was cut short.
    pub stopped: StudyStopped,
}

/// Why chunks do not merge into their study's table.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ChunkMergeError {
    /// A gap or an overlap between chunks.
    #[error("the chunks leave runs out or repeat them: run {expected} was next, a chunk starts at {found}")]
    NotContiguous {
        /// The next run the table needed.
        expected: usize,
        /// Where the next chunk starts.
        found: usize,
    },
    /// A chunk's rows or clamp counts do not fit this study's columns or parameters.
    #[error("the chunk starting at run {start} does not have this study's columns")]
    WrongShape {
        /// Its first run.
        start: usize,
    },
    /// A chunk reaches past the study's last run.
    #[error("the chunk starting at run {start} goes past the study's last run")]
    TooManyRuns {
        /// Its first run.
        start: usize,
    },
}

/// Simulate a run through the pipeline and read the outputs (and the evidence error when the
/// case has evidence) straight off the run-out summaries, without assembling a full
/// `crashfit.result/1`.
fn simulate_outputs(
    case: &Case,
    outputs: &[OutputName],
    scratch: &mut TrialScratch,
) -> Result<(Vec<f64>, Option<f64>), String> {
    let trial = simulate_trial(case, &case.scoring_settings(), &mut scratch.trial).map_err(|e| match e {
        TrialError::Collision(e) => format!("collision: {e}"),
        TrialError::Runout { vehicle, source } => format!("vehicle {}: {source}", case.spec.vehicles[vehicle].id),
    })?;
    let mut values = Vec::with_capacity(outputs.len() * case.motions.len());
    for &o in outputs {
        for (m, s) in case.motions.iter().zip(&trial.runouts) {
            values.push(output_value(o, &m.model, s));
        }
    }
    let error = case.evidence.as_ref().filter(|e| !e.is_empty()).map(|ev| {
        let sims = trial.simulated_vehicles(case, &scratch.trial);
        ev.error_percent(&sims, &mut scratch.evidence)
    });
    Ok((values, error))
}

/// One output of one vehicle, with the same definitions as `crashfit.result/1`.
fn output_value(o: OutputName, model: &VehicleModel, s: &RunoutSummary) -> f64 {
    match o {
        OutputName::TravelM => s.end.travel_m,
        OutputName::RotationDeg => s.rotation_rad().to_degrees(),
        OutputName::DragFactor => s.drag_factor(),
        OutputName::RotationalEnergyShare => s.energy_balance(model).rotational_share(),
        OutputName::PeakYawRateDps => s.peak_yaw_rate_rps.to_degrees(),
        OutputName::RestXM => s.end.position_m.x,
        OutputName::RestYM => s.end.position_m.y,
        OutputName::RestHeadingDeg => s.end.heading_rad.to_degrees(),
        OutputName::RestTimeS => s.end_time_s,
        OutputName::TranslationalEnergyJ => s.start.translational_energy_j(model),
        OutputName::RotationalEnergyJ => s.start.rotational_energy_j(model),
        OutputName::ErrorPercent => f64::NAN,
    }
}

/// The outputs a study records: all per-vehicle outputs when `outputs` is left out, else the
/// listed ones (each once; `error_percent` only with evidence).
fn requested_outputs(requested: Option<&[OutputName]>, has_evidence: bool, p: &mut Problems) -> Vec<OutputName> {
    let mut outputs = Vec::new();
    match requested {
        None => outputs.extend(OutputName::PER_VEHICLE),
        Some([]) => p.push("/outputs", "list at least one output (or leave outputs out for all)"),
        Some(list) => {
            for (k, o) in list.iter().enumerate() {
                if *o == OutputName::ErrorPercent {
                    if !has_evidence {
                        p.push(format!("/outputs/{k}"), "error_percent needs evidence in the case");
                    }
                } else if outputs.contains(o) {
                    p.push(format!("/outputs/{k}"), format!("{} is listed twice", o.name()));
                } else {
                    outputs.push(*o);
                }
            }
        }
    }
    outputs
}

/// The table of a grid or Monte Carlo study: the parameters, each output per vehicle, and the
/// evidence error when the case has evidence.
fn table_columns(applier: &Applier, outputs: &[OutputName], case: &Case, has_evidence: bool) -> Vec<Column> {
    let mut columns: Vec<Column> = applier
        .params
        .iter()
        .map(|r| Column { name: r.column.clone(), role: ColumnRole::Parameter, unit: result::unit_of(&r.column) })
        .collect();
    for o in outputs {
        for v in &case.spec.vehicles {
            let name = format!("{}:{}", o.name(), v.id);
            columns.push(Column { unit: result::unit_of(&name), name, role: ColumnRole::Output });
        }
    }
    if has_evidence {
        columns.push(Column { name: "error_percent".into(), role: ColumnRole::ErrorPercent, unit: "%" });
    }
    columns
}

/// The plot and trend blocks may only name columns of the table, in units the plot can convert to.
fn check_column_references(spec: &StudySpec, columns: &[Column], p: &mut Problems) {
    let known = |name: &str| columns.iter().any(|c| c.name == name);
    if let Some(plot) = &spec.plot {
        for (key, value) in [("x", &plot.x), ("y", &plot.y), ("series", &plot.series)] {
            if let Some(name) = value {
                if !known(name) {
                    p.push(format!("/plot/{key}"), format!("no column \"{name}\" in this study's table"));
                }
            }
        }
        for (key, col, unit) in [
            ("x_unit", &plot.x, &plot.x_unit),
            ("y_unit", &plot.y, &plot.y_unit),
            ("series_unit", &plot.series, &plot.series_unit),
        ] {
            if let Some(u) = unit {
                let si = col.as_deref().map(result::unit_of);
                if plot::display_conversion(si.unwrap_or(""), u).is_none() {
                    p.push(
                        format!("/plot/{key}"),
                        format!(
                            "cannot show {} in \"{u}\" (known: mph and kmh for m/s, ft for m, ftlb for J)",
                            si.unwrap_or("this column")
                        ),
                    );
                }
            }
        }
    }
    if let Some(t) = &spec.trend {
        for (key, name) in [("x", &t.x), ("y", &t.y)] {
            if !known(name) {
                p.push(format!("/trend/{key}"), format!("no column \"{name}\" in this study's table"));
            }
        }
        if !(1..=5).contains(&t.degree) {
            p.push("/trend/degree", "must lie in [1, 5]");
        }
    }
}

fn check_count(count: u64, max: u64, pointer: &str, what: &str, p: &mut Problems) -> bool {
    if count == 0 {
        p.push(pointer, format!("a study needs at least one {what}"));
        false
    } else if count > max {
        p.push(pointer, format!("{count} {what}s exceed the configured maximum of {max}"));
        false
    } else {
        true
    }
}

fn grid_plan(
    grid: &[GridAxisSpec],
    case: &Case,
    limits: &StudyLimits,
    resolved: &mut Vec<ResolvedParam>,
    pointers: &mut Vec<String>,
    p: &mut Problems,
) -> Option<Plan> {
    let before = p.0.len();
    if grid.is_empty() {
        p.push("/grid", "an empty grid has no runs: give at least one axis");
        return None;
    }
    let mut runs: u64 = 1;
    let mut values = Vec::with_capacity(grid.len());
    for (i, axis) in grid.iter().enumerate() {
        let base = format!("/grid/{i}");
        let r = params::resolve(axis.param, axis.vehicle.as_deref(), axis.wheel, &case.spec, &base, p);
        if axis.values.is_empty() {
            p.push(format!("{base}/values"), "an axis needs at least one value");
        }
        if let Some(r) = r {
            for (j, &v) in axis.values.iter().enumerate() {
                p.range(&format!("{base}/values/{j}"), v, r.min, r.max, "");
            }
            resolved.push(r);
            pointers.push(base);
        }
        runs = runs.saturating_mul(axis.values.len() as u64);
        values.push(axis.values.clone());
    }
    if p.0.len() > before {
        return None;
    }
    check_count(runs, limits.max_runs, "/grid", "run", p).then_some(Plan::Grid { values })
}

fn monte_carlo_plan(
    mc: &MonteCarloSpec,
    case: &Case,
    limits: &StudyLimits,
    resolved: &mut Vec<ResolvedParam>,
    pointers: &mut Vec<String>,
    p: &mut Problems,
) -> Option<Plan> {
    let before = p.0.len();
    check_count(mc.runs, limits.max_runs, "/monte_carlo/runs", "run", p);
    if mc.draws.is_empty() {
        p.push("/monte_carlo/draws", "a Monte Carlo study needs at least one draw");
    }
    let mut draws = Vec::with_capacity(mc.draws.len());
    for (i, d) in mc.draws.iter().enumerate() {
        let base = format!("/monte_carlo/draws/{i}");
        let Some(r) = params::resolve(d.param, d.vehicle.as_deref(), d.wheel, &case.spec, &base, p) else { continue };
        let need = |p: &mut Problems, key: &str, v: Option<f64>| -> Option<f64> {
            match v {
                Some(x) if x.is_finite() => Some(x),
                Some(_) => {
                    p.push(format!("{base}/{key}"), "must be a finite number");
                    None
                }
                None => {
                    p.push(
                        format!("{base}/{key}"),
                        format!("required for a {} distribution", kind_name(d.distribution)),
                    );
                    None
                }
            }
        };
        let forbid = |p: &mut Problems, key: &str, v: Option<f64>| {
            if v.is_some() {
                p.push(format!("{base}/{key}"), format!("not used by a {} distribution", kind_name(d.distribution)));
            }
        };
        let bounds = |p: &mut Problems| -> Option<(f64, f64)> {
            let (lo, hi) = (need(p, "min", d.min)?, need(p, "max", d.max)?);
            let before = p.0.len();
            p.range(&format!("{base}/min"), lo, r.min, r.max, "");
            p.range(&format!("{base}/max"), hi, r.min, r.max, "");
            if hi <= lo {
                p.push(format!("{base}/max"), format!("max {hi} must exceed min {lo}"));
            }
            (p.0.len() == before).then_some((lo, hi))
        };
        let moments = |p: &mut Problems| -> Option<(f64, f64)> {
            let (mean, sd) = (need(p, "mean", d.mean)?, need(p, "sd", d.sd)?);
            if sd <= 0.0 {
                p.push(format!("{base}/sd"), format!("the standard deviation must be positive, not {sd}"));
                return None;
            }
            Some((mean, sd))
        };
        let dist = match d.distribution {
            DistributionKind::Uniform => {
                forbid(p, "mean", d.mean);
                forbid(p, "sd", d.sd);
                bounds(p).map(|(min, max)| Distribution::Uniform { min, max })
            }
            DistributionKind::Normal => {
                forbid(p, "min", d.min);
                forbid(p, "max", d.max);
                moments(p).and_then(|(mean, sd)| {
                    let before = p.0.len();
                    p.range(&format!("{base}/mean"), mean, r.min, r.max, "");
                    (p.0.len() == before).then_some(Distribution::Normal { mean, sd })
                })
            }
            DistributionKind::TruncatedNormal => {
                let m = moments(p);
                let b = bounds(p);
                match (m, b) {
                    (Some((mean, sd)), Some((min, max))) => {
                        let mass = sample::normal_cdf((max - mean) / sd) - sample::normal_cdf((min - mean) / sd);
                        if mass < sample::MIN_TRUNCATED_MASS {
                            p.push(
                                format!("{base}/min"),
                                format!("[min, max] holds only {mass:.1e} of the normal's probability (at least 1e-3 needed)"),
                            );
                            None
                        } else {
                            Some(Distribution::Truncated { mean, sd, min, max })
                        }
                    }
                    _ => None,
                }
            }
        };
        resolved.push(r);
        pointers.push(base);
        if let Some(dist) = dist {
            draws.push(dist);
        }
    }
    (p.0.len() == before).then_some(Plan::MonteCarlo { runs: mc.runs as usize, seed: mc.seed, draws })
}

fn kind_name(k: DistributionKind) -> &'static str {
    match k {
        DistributionKind::Uniform => "uniform",
        DistributionKind::Normal => "normal",
        DistributionKind::TruncatedNormal => "truncated_normal",
    }
}
