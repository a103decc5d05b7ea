//! Fit a case to its evidence (physics.md §9): vary the `fit.vary` parameters inside their
//! bounds until the simulated collision and run-outs reproduce the evidence, and report how well
//! and how uniquely (`crashfit.fit/1`).
//!
//! The search ([`search()`]) is a seeded differential evolution over the normalised box, Nelder–Mead
//! polish from the best distinct candidates and automatic restarts. It is deterministic for a
//! given seed whatever the thread count, honours a wall-clock limit, an evaluation limit and
//! cancellation through [`Progress`], and archives every evaluation so that
//! [`NearOptimal`] can show which parameters trade against each other.

pub mod de;
pub mod objective;
pub mod progress;
pub mod search;
pub mod space;

use serde::Serialize;

use crate::case::{simulate_case, validate_spec_with, Case, CaseResult};
use crate::document::CaseSpec;
use crate::evidence::{Evidence, Residual};
use crate::motion::{Integrator, RunoutSettings};
use crate::validate::{Bounds, Problems};

pub use crate::document::fit::{DEFAULT_MAX_EVALUATIONS, DEFAULT_TIME_LIMIT_S};
pub use crate::document::{FitSpec, ParamKind, VarySpec};
pub use objective::Objective;
pub use progress::{ChannelProgress, Progress, Snapshot, Stage};
pub use search::{search, Evaluated, SearchOutcome, SearchSettings, StageSummary, Stopped};
pub use space::ParameterSpace;
pub use space::MAX_VARY;

/// The fit report format identifier.
pub const FIT_FORMAT: &str = "crashfit.fit/1";
/// Seed used when `fit.seed` is absent.
pub const DEFAULT_SEED: u64 = 1;
/// Largest `fit.time_limit_s` accepted, s.
pub const MAX_TIME_LIMIT_S: f64 = 3600.0;
/// Valid `fit.time_limit_s`, s.
pub const TIME_LIMIT_S: Bounds = Bounds::above(0.0, MAX_TIME_LIMIT_S);
/// Smallest `fit.max_evaluations` accepted.
pub const MIN_MAX_EVALUATIONS: u64 = 10;
/// Largest `fit.max_evaluations` accepted.
pub const MAX_MAX_EVALUATIONS: u64 = 10_000_000;

/// Local position error bound of the search's adaptive run-outs, m.
pub const SEARCH_TOLERANCE_M: f64 = 1e-4;

/// How the search simulates: the case's settings with the adaptive integrator at
/// [`SEARCH_TOLERANCE_M`] (or at the case's own adaptive tolerance when that is looser), recording
/// wheel paths only for tyre-mark evidence ([`Case::scoring_settings`]). The best
/// point is re-simulated with the case's own settings for the report; on the shipped cases the
/// search's rest positions lie within a few millimetres of RK4's (docs/physics.md §9.3).
pub fn search_settings(case: &Case) -> RunoutSettings {
    RunoutSettings {
        integrator: Integrator::Adaptive { tolerance_m: search_tolerance_m(case) },
        ..case.scoring_settings()
    }
}

/// The search's adaptive tolerance, m: [`SEARCH_TOLERANCE_M`], or the case's own adaptive
/// tolerance when that is looser.
pub fn search_tolerance_m(case: &Case) -> f64 {
    match case.settings.integrator {
        Integrator::Adaptive { tolerance_m } => tolerance_m.max(SEARCH_TOLERANCE_M),
        Integrator::Rk4 => SEARCH_TOLERANCE_M,
    }
}

/// Check a case document's `fit` block against the rest of the document; `base` is its pointer
/// (`/fit`).
pub fn validate_fit(fit: &FitSpec, spec: &CaseSpec, base: &str, problems: &mut Problems) -> Option<ParameterSpace> {
    problems.within(&format!("{base}/time_limit_s"), fit.time_limit_s, TIME_LIMIT_S, "s");
    if !(MIN_MAX_EVALUATIONS..=MAX_MAX_EVALUATIONS).contains(&fit.max_evaluations) {
        problems.push(
            format!("{base}/max_evaluations"),
            format!("must lie in [{MIN_MAX_EVALUATIONS}, {MAX_MAX_EVALUATIONS}]"),
        );
    }
    problems.above(&format!("{base}/near_optimal_within_percent"), fit.near_optimal_within_percent, 0.0, 100.0, "%");
    let space = ParameterSpace::new(&fit.vary, spec, &format!("{base}/vary"), problems)?;
    for (i, start) in fit.starts.iter().enumerate() {
        if start.len() != space.dim() {
            problems.push(format!("{base}/starts/{i}"), format!("needs {} values, one per vary entry", space.dim()));
            continue;
        }
        for (j, (v, p)) in start.iter().zip(&space.params).enumerate() {
            problems.range(&format!("{base}/starts/{i}/{j}"), *v, p.min, p.max, "");
        }
    }
    Some(space)
}

/// The `fit` and `uncertainty` blocks' checks, where [`crate::case::validate_spec_with`] places
/// them.
fn check_fit_block(spec: &CaseSpec, problems: &mut Problems) {
    if let Some(fit) = &spec.fit {
        validate_fit(fit, spec, "/fit", problems);
    }
    if let Some(u) = &spec.uncertainty {
        crate::uncertainty::validate_uncertainty(u, spec, "/uncertainty", problems);
    }
}

/// Every value check of a whole case document, its `fit` block included (`crashfit check`);
/// problems are appended with their JSON pointers.
pub fn validate_document(spec: &CaseSpec, problems: &mut Problems) {
    validate_spec_with(spec, problems, check_fit_block);
}

/// A case from its whole document: every block is checked, the `fit` block included (the fit is
/// the layer that knows what that block means, so the conversion lives here rather than in
/// [`crate::case`]).
impl TryFrom<CaseSpec> for Case {
    type Error = Problems;

    fn try_from(spec: CaseSpec) -> Result<Self, Problems> {
        Case::new(spec, check_fit_block)
    }
}

/// One fitted parameter.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ParamValue {
    /// Parameter name.
    pub param: &'static str,
    /// Vehicle id, for per-vehicle parameters.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<String>,
    /// Wheel, for brake factors.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wheel: Option<crate::vehicle::Wheel>,
    /// Best value, in the parameter's unit.
    pub value: f64,
    /// Search bounds.
    pub min: f64,
    /// Search bounds.
    pub max: f64,
    /// True when the best value sits within 1 % of the range from a bound (widen the bounds).
    pub at_bound: bool,
}

/// A parameter's range over the near-optimal set.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ParamRange {
    /// Parameter name.
    pub param: &'static str,
    /// Vehicle id.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<String>,
    /// Wheel.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wheel: Option<crate::vehicle::Wheel>,
    /// Smallest value among near-optimal evaluations.
    pub min: f64,
    /// Largest value among near-optimal evaluations.
    pub max: f64,
}

/// A distinct basin of near-optimal solutions.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Basin {
    /// Best error in the basin, percent.
    pub error_percent: f64,
    /// Its parameters, physical units, `vary` order.
    pub values: Vec<f64>,
    /// Near-optimal evaluations assigned to it.
    pub evaluations: usize,
}

/// Everything within `within_percent` of the best error: what the evidence does not pin down.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct NearOptimal {
    /// The margin above the best error, percentage points.
    pub within_percent: f64,
    /// Number of evaluations inside the margin.
    pub evaluations: usize,
    /// Per-parameter [min, max] over those evaluations.
    pub ranges: Vec<ParamRange>,
    /// Distinct basins (greedy clustering at normalised radius 0.1), best first, at most 5.
    pub basins: Vec<Basin>,
}

/// Basin clustering radius in normalised coordinates.
pub const BASIN_RADIUS: f64 = 0.1;
/// Basins reported at most.
pub const MAX_BASINS: usize = 5;

/// The fit report (`crashfit.fit/1`).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct FitReport {
    /// Always `crashfit.fit/1`.
    pub format: &'static str,
    /// Error of the best parameters simulated with the case's own settings, percent (penalties
    /// included; a value ≥ 100 means an unphysical best).
    pub error_percent: f64,
    /// The same error as the search saw it (adaptive run-outs at `search_tolerance_m`), percent.
    pub search_error_percent: f64,
    /// Local position error bound of the search's adaptive run-outs, m.
    pub search_tolerance_m: f64,
    /// Best parameters.
    pub params: Vec<ParamValue>,
    /// The submitted case with the best values filled in.
    pub case: CaseSpec,
    /// `crashfit.result/1` of that case.
    pub result: CaseResult,
    /// Per-target residuals of the best case.
    pub residuals: Vec<Residual>,
    /// The near-optimal set.
    pub near_optimal: NearOptimal,
    /// Stage summaries.
    pub stages: Vec<StageSummary>,
    /// Simulations evaluated.
    pub evaluations: u64,
    /// Wall time, s (the only field that differs between identical runs).
    pub elapsed_s: f64,
    /// The seed used.
    pub seed: u64,
    /// Why the search stopped.
    pub stopped: Stopped,
}

/// Why a fit could not run.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    /// The case or its fit block is invalid.
    #[error("invalid fit:\n{0}")]
    Invalid(Problems),
    /// The best case could not be simulated for the report.
    #[error("the best case could not be simulated: {0}")]
    Simulation(#[from] crate::case::CaseError),
}

/// A case prepared for fitting: validated case, parameter space and evidence.
#[derive(Clone, Debug)]
pub struct FitProblem {
    /// The case.
    pub case: Case,
    /// The fit block.
    pub fit: FitSpec,
    /// The parameters.
    pub space: ParameterSpace,
    /// The evidence.
    pub evidence: Evidence,
}

impl FitProblem {
    /// Validate a case for fitting: it needs a `fit` block and non-empty evidence.
    pub fn new(case: Case) -> Result<Self, Problems> {
        let mut problems = Problems::default();
        let Some(fit) = case.spec.fit.clone() else {
            problems.push("/fit", "a fit needs a fit block with vary entries");
            return Err(problems);
        };
        let space = validate_fit(&fit, &case.spec, "/fit", &mut problems);
        let evidence = case.evidence.clone();
        match (&evidence, space) {
            (Some(e), Some(space)) if !e.is_empty() && problems.is_empty() => {
                Ok(Self { case, fit, space, evidence: e.clone() })
            }
            (e, _) => {
                if e.as_ref().is_none_or(|e| e.is_empty()) {
                    problems.push("/evidence", "a fit needs evidence to match");
                }
                Err(problems)
            }
        }
    }

    /// Search settings from the fit block, physics.md §9.3 defaults otherwise.
    pub fn settings(&self) -> SearchSettings {
        let mut s = SearchSettings::for_dim(self.space.dim(), self.fit.seed.unwrap_or(DEFAULT_SEED));
        s.time_limit_s = self.fit.time_limit_s;
        s.near_optimal_margin = self.fit.near_optimal_within_percent;
        s.max_evaluations = self.fit.max_evaluations;
        s.extra_starts = self
            .fit
            .starts
            .iter()
            .map(|values| values.iter().zip(&self.space.params).map(|(v, p)| p.normalise(*v)).collect())
            .collect();
        s
    }

    /// Run the fit and build its report.
    pub fn run(&self, progress: &mut dyn Progress) -> Result<FitReport, FitError> {
        self.run_with(&self.settings(), progress)
    }

    /// Run with explicit settings.
    pub fn run_with(&self, settings: &SearchSettings, progress: &mut dyn Progress) -> Result<FitReport, FitError> {
        let started = std::time::Instant::now();
        let objective = Objective {
            base: &self.case,
            space: &self.space,
            evidence: &self.evidence,
            search: search_settings(&self.case),
        };
        let to_physical = |x: &[f64]| self.space.values(x);
        let outcome = search(&objective, settings, progress, &to_physical);
        let values = self.space.values(&outcome.best_x);
        let applied = self.space.apply(&self.case, &values);
        let result = simulate_case(&applied)?;
        let (error_percent, residuals) = objective.score_with_case_settings(&values);
        let params = self
            .space
            .params
            .iter()
            .zip(&values)
            .map(|(p, &v)| ParamValue {
                param: p.kind.name(),
                vehicle: p.vehicle.map(|i| self.case.spec.vehicles[i].id.clone()),
                wheel: p.wheel,
                value: v,
                min: p.min,
                max: p.max,
                at_bound: (v - p.min).min(p.max - v) < 0.01 * (p.max - p.min),
            })
            .collect();
        let near_optimal = self.near_optimal(&outcome);
        Ok(FitReport {
            format: FIT_FORMAT,
            error_percent,
            search_error_percent: outcome.best_error_percent,
            search_tolerance_m: search_tolerance_m(&self.case),
            params,
            case: self.space.write_back(&self.case.spec, &applied, &values),
            result,
            residuals,
            near_optimal,
            stages: outcome.stages,
            evaluations: outcome.archive.len() as u64,
            elapsed_s: started.elapsed().as_secs_f64(),
            seed: settings.seed,
            stopped: outcome.stopped,
        })
    }

    fn near_optimal(&self, outcome: &SearchOutcome) -> NearOptimal {
        let within = self.fit.near_optimal_within_percent;
        let limit = outcome.best_error_percent + within;
        let mut near: Vec<&Evaluated> = outcome.archive.iter().filter(|e| e.error_percent <= limit).collect();
        near.sort_by(|a, b| a.error_percent.total_cmp(&b.error_percent));
        let ranges = self
            .space
            .params
            .iter()
            .enumerate()
            .map(|(j, p)| {
                let (lo, hi) = near.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), e| {
                    let v = p.value(e.x[j]);
                    (lo.min(v), hi.max(v))
                });
                ParamRange {
                    param: p.kind.name(),
                    vehicle: p.vehicle.map(|i| self.case.spec.vehicles[i].id.clone()),
                    wheel: p.wheel,
                    min: lo,
                    max: hi,
                }
            })
            .collect();
        // Greedy clustering: each point joins the first basin centre within the radius.
        let mut centres: Vec<(&Evaluated, usize)> = Vec::new();
        for e in &near {
            match centres.iter_mut().find(|(c, _)| search::distance(&c.x, &e.x) <= BASIN_RADIUS) {
                Some((_, n)) => *n += 1,
                None => centres.push((e, 1)),
            }
        }
        let basins = centres
            .into_iter()
            .take(MAX_BASINS)
            .map(|(c, n)| Basin { error_percent: c.error_percent, values: self.space.values(&c.x), evaluations: n })
            .collect();
        NearOptimal { within_percent: within, evaluations: near.len(), ranges, basins }
    }
}
