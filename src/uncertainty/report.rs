//! The `crashfit.uncertainty/1` report: per-parameter posterior summaries, the diagnostics, the
//! fit's best point, the evidence it cannot explain, and a thinned sample table (CSV with
//! `crashfit uncertainty --csv`); and its text summary.

use std::fmt::Write as _;

use serde::Serialize;

use crate::evidence::StandardResidual;
use crate::fit::FitReport;
use crate::motion::RunoutSettings;
use crate::study::spec::StudyParam;
use crate::uncertainty::diagnostics::{effective_sample_size, quantile, split_rhat};
use crate::uncertainty::posterior::RestPose;
use crate::uncertainty::{
    Chains, Posterior, SamplingStopped, UncertaintyProblem, MAX_SAMPLE_ROWS, MIN_ACCEPTANCE, MIN_ESS, RHAT_LIMIT,
};
use crate::vehicle::Wheel;

/// The report format identifier.
pub const UNCERTAINTY_FORMAT: &str = "crashfit.uncertainty/1";

/// One sampled parameter's posterior.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ParamSummary {
    /// Parameter name (a `fit.vary` name or an uncertain input's).
    pub param: &'static str,
    /// Vehicle id, for per-vehicle parameters.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<String>,
    /// Wheel, for brake factors.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wheel: Option<Wheel>,
    /// `fit` for a `fit.vary` entry, `input` for an uncertain input.
    pub source: &'static str,
    /// Posterior median, in the parameter's unit.
    pub median: f64,
    /// Posterior mean.
    pub mean: f64,
    /// Posterior standard deviation.
    pub sd: f64,
    /// Lower end of the central `credible_percent` interval.
    pub low: f64,
    /// Upper end of the central `credible_percent` interval.
    pub high: f64,
    /// Split R̂ of the parameter; `null` when it cannot be computed (fewer than 4 kept draws per
    /// walker) or is unbounded (walkers that never moved, at different values).
    #[cfg_attr(feature = "openapi", schema(value_type = Option<f64>))]
    pub rhat: f64,
    /// Effective sample size of the parameter; `null` when it cannot be computed (too few kept
    /// draws).
    #[cfg_attr(feature = "openapi", schema(value_type = Option<f64>))]
    pub ess: f64,
}

/// Convergence diagnostics over the kept (second) half of the run.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Diagnostics {
    /// True when every parameter's R̂ ≤ `rhat_limit`, ESS ≥ `min_ess` and the acceptance rate
    /// ≥ `min_acceptance`. When false the intervals are not to be relied on.
    pub met: bool,
    /// Largest split R̂ accepted.
    pub rhat_limit: f64,
    /// Smallest ESS accepted per parameter.
    pub min_ess: f64,
    /// Smallest acceptance rate accepted.
    pub min_acceptance: f64,
    /// The largest split R̂ over the parameters; `null` when one cannot be computed or is
    /// unbounded (see `params[].rhat`).
    #[cfg_attr(feature = "openapi", schema(value_type = Option<f64>))]
    pub max_rhat: f64,
    /// The smallest ESS over the parameters; `null` when one cannot be computed.
    #[cfg_attr(feature = "openapi", schema(value_type = Option<f64>))]
    pub smallest_ess: f64,
    /// Share of proposals accepted over the whole run.
    pub acceptance_rate: f64,
    /// Steps discarded as burn-in (the first half).
    pub burn_in_steps: usize,
    /// Steps kept.
    pub kept_steps: usize,
    /// What is not met, in words; empty when `met`.
    pub unmet: Vec<String>,
    /// Per parameter R̂, sampled-parameter order.
    #[serde(skip)]
    pub rhat: Vec<f64>,
    /// Per parameter ESS.
    #[serde(skip)]
    pub ess: Vec<f64>,
}

/// The thinned sample table: one row per kept draw (every `thin`-th step of every walker).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SampleTable {
    /// Column names: `param[:vehicle[:wheel]]` per sampled parameter, then `log_posterior`.
    pub columns: Vec<String>,
    /// Steps between kept rows of each walker.
    pub thin: usize,
    /// The rows, in the columns' order. A `log_posterior` is `null` where the draw's density was
    /// never evaluated (a run cancelled while its walkers were starting).
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<Vec<Option<f64>>>))]
    pub rows: Vec<Vec<f64>>,
}

impl SampleTable {
    /// The table as CSV (header line, then one line per row; an empty field where the JSON has
    /// `null`).
    pub fn to_csv(&self) -> String {
        let mut out = self.columns.join(",");
        out.push('\n');
        for row in &self.rows {
            let line: Vec<String> =
                row.iter().map(|v| if v.is_finite() { format!("{v}") } else { String::new() }).collect();
            out.push_str(&line.join(","));
            out.push('\n');
        }
        out
    }
}

/// Most draws whose rest poses a report carries.
pub const MAX_REST_DRAWS: usize = 60;

/// The rest poses of one draw of the sample table.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RestDraw {
    /// Index of the draw's row in `samples.rows`.
    pub row: usize,
    /// Each vehicle's rest pose, in vehicle order.
    pub vehicles: Vec<RestPose>,
}

/// The rest poses of up to [`MAX_REST_DRAWS`] rows of `samples`, evenly spaced, simulated with
/// `settings` (in parallel; the order is the rows'). Rows that cannot be simulated are left out.
pub fn rest_draws(posterior: &Posterior<'_>, samples: &SampleTable, settings: &RunoutSettings) -> Vec<RestDraw> {
    use rayon::prelude::*;
    let n = samples.rows.len();
    let every = n.div_ceil(MAX_REST_DRAWS).max(1);
    let dim = posterior.dim();
    (0..n)
        .step_by(every)
        .collect::<Vec<_>>()
        .into_par_iter()
        .filter_map(|row| {
            let vehicles = posterior.rest_poses(&samples.rows[row][..dim], settings)?;
            Some(RestDraw { row, vehicles })
        })
        .collect()
}

/// The uncertainty report (`crashfit.uncertainty/1`).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct UncertaintyReport {
    /// Always `crashfit.uncertainty/1`.
    pub format: &'static str,
    /// Width of the reported central intervals, percent.
    pub credible_percent: f64,
    /// One entry per `fit.vary` parameter, then per uncertain input.
    pub params: Vec<ParamSummary>,
    /// Convergence diagnostics; when `met` is false the intervals are not to be relied on.
    pub diagnostics: Diagnostics,
    /// Evidence items whose residual at the best point exceeds 3σ: the model does not explain
    /// them within their stated measurement error.
    pub unexplained: Vec<StandardResidual>,
    /// The fit's report at the best point (`crashfit.fit/1`).
    pub best: FitReport,
    /// The thinned draws.
    pub samples: SampleTable,
    /// The simulated rest poses of up to [`MAX_REST_DRAWS`] draws spread evenly over the sample
    /// table: the posterior's spread of where the vehicles come to rest (empty for a cancelled
    /// run).
    pub rest_draws: Vec<RestDraw>,
    /// Walkers in all (`uncertainty.ensembles` × the walkers of each ensemble).
    pub walkers: usize,
    /// Ensemble steps taken.
    pub steps: usize,
    /// Simulations evaluated by the sampler (starting points included).
    pub sampler_evaluations: u64,
    /// Simulations evaluated, fit and sampler.
    pub evaluations: u64,
    /// Sampler evaluations per second of its wall time.
    pub evaluations_per_second: f64,
    /// Wall time, s.
    pub elapsed_s: f64,
    /// The seed used.
    pub seed: u64,
    /// Why sampling stopped.
    pub stopped: SamplingStopped,
    /// The sampler's run-outs against the case's own at the best point.
    pub runout_check: RunoutCheck,
}

/// How closely the sampler's run-outs (adaptive, for speed) reproduce the case's own (its
/// `simulation` block) at the best point. The posterior is of the sampler's run-outs: where these
/// distances approach the evidence's σ, it is not the posterior of the case as submitted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RunoutCheck {
    /// The local position error bound of the sampler's adaptive run-outs, m.
    pub tolerance_m: f64,
    /// The largest distance between a vehicle's rest position simulated as the sampler does and
    /// as the case asks, m; `null` when either could not be simulated.
    #[cfg_attr(feature = "openapi", schema(value_type = Option<f64>))]
    pub rest_distance_m: f64,
    /// The largest difference of a vehicle's rest heading between the two, degrees; `null` when
    /// either could not be simulated.
    #[cfg_attr(feature = "openapi", schema(value_type = Option<f64>))]
    pub rest_heading_deg: f64,
}

impl RunoutCheck {
    /// The check from the rest poses at one point simulated as the sampler does (`sampled`) and
    /// as the case asks (`case`); NaN distances (serialised `null`) when either is missing.
    pub fn compare(tolerance_m: f64, sampled: Option<&[RestPose]>, case: Option<&[RestPose]>) -> Self {
        let (mut distance, mut heading) = (f64::NAN, f64::NAN);
        if let (Some(a), Some(b)) = (sampled, case) {
            (distance, heading) = (0.0, 0.0);
            for (p, q) in a.iter().zip(b) {
                distance = distance.max((p.position_m[0] - q.position_m[0]).hypot(p.position_m[1] - q.position_m[1]));
                heading = heading.max((p.heading_deg - q.heading_deg).abs());
            }
        }
        Self { tolerance_m, rest_distance_m: distance, rest_heading_deg: heading }
    }
}

/// Split R̂ and ESS of every coordinate over the second half of the chains.
pub fn diagnose(chains: &Chains) -> Diagnostics {
    let steps = chains.steps();
    let burn_in = steps / 2;
    let traces: Vec<Vec<Vec<f64>>> =
        (0..chains.dim).map(|i| (0..chains.walkers).map(|k| chains.trace(k, i, burn_in, steps)).collect()).collect();
    let mut rhat = Vec::with_capacity(chains.dim);
    let mut ess = Vec::with_capacity(chains.dim);
    for t in &traces {
        let refs: Vec<&[f64]> = t.iter().map(Vec::as_slice).collect();
        rhat.push(split_rhat(&refs));
        ess.push(effective_sample_size(&refs));
    }
    let max_rhat =
        rhat.iter().copied().fold(f64::NEG_INFINITY, |a, b| if b.is_nan() { f64::INFINITY } else { a.max(b) });
    let smallest_ess = ess.iter().copied().fold(f64::INFINITY, f64::min);
    let acceptance_rate = chains.acceptance_rate();
    let mut unmet = Vec::new();
    if max_rhat.is_nan() || max_rhat > RHAT_LIMIT {
        unmet.push(format!("split R-hat {max_rhat:.3} exceeds {RHAT_LIMIT}: the walkers disagree"));
    }
    if smallest_ess.is_nan() || smallest_ess < MIN_ESS {
        unmet.push(format!("effective sample size {smallest_ess:.0} is below {MIN_ESS}"));
    }
    if acceptance_rate < MIN_ACCEPTANCE {
        unmet.push(format!("acceptance rate {acceptance_rate:.3} is below {MIN_ACCEPTANCE}: the ensemble is stuck"));
    }
    Diagnostics {
        met: unmet.is_empty(),
        rhat_limit: RHAT_LIMIT,
        min_ess: MIN_ESS,
        min_acceptance: MIN_ACCEPTANCE,
        max_rhat,
        smallest_ess,
        acceptance_rate,
        burn_in_steps: burn_in,
        kept_steps: steps - burn_in,
        unmet,
        rhat,
        ess,
    }
}

/// What [`build`] assembles.
pub(super) struct Parts<'a> {
    pub problem: &'a UncertaintyProblem,
    pub posterior: &'a Posterior<'a>,
    pub chains: &'a Chains,
    pub diagnostics: Diagnostics,
    pub best: FitReport,
    pub unexplained: Vec<StandardResidual>,
    pub stopped: SamplingStopped,
    pub seed: u64,
    pub walkers: usize,
    pub evaluations: u64,
    pub fit_evaluations: u64,
    pub elapsed_s: f64,
    pub runout_check: RunoutCheck,
}

pub(super) fn build(parts: Parts<'_>) -> UncertaintyReport {
    let Parts { problem, posterior, chains, diagnostics, best, unexplained, stopped, seed, walkers, .. } = parts;
    let credible = problem.spec.credible_percent;
    let steps = chains.steps();
    let burn_in = diagnostics.burn_in_steps;
    let spec = &problem.fit.case.spec;
    let fit_count = problem.fit.space.dim();
    let params = posterior
        .applier
        .params
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mut values: Vec<f64> = (burn_in..steps)
                .flat_map(|t| (0..chains.walkers).map(move |k| (t, k)))
                .map(|(t, k)| chains.at(t, k, i))
                .collect();
            let n = values.len().max(1) as f64;
            let mean = values.iter().sum::<f64>() / n;
            let sd = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
            values.sort_by(f64::total_cmp);
            let tail = 0.5 * (1.0 - credible / 100.0);
            ParamSummary {
                param: p.param.name(),
                vehicle: p.vehicle.map(|v| spec.vehicles[v].id.clone()),
                wheel: p.wheel,
                source: if i < fit_count { "fit" } else { "input" },
                median: quantile(&values, 0.5),
                mean,
                sd,
                low: quantile(&values, tail),
                high: quantile(&values, 1.0 - tail),
                rhat: diagnostics.rhat[i],
                ess: diagnostics.ess[i],
            }
        })
        .collect();
    let kept = steps - burn_in;
    let thin = (kept * chains.walkers).div_ceil(MAX_SAMPLE_ROWS).max(1);
    let mut columns: Vec<String> = posterior.applier.params.iter().map(|p| p.column.clone()).collect();
    columns.push("log_posterior".into());
    let rows = (burn_in..steps)
        .step_by(thin)
        .flat_map(|t| (0..chains.walkers).map(move |k| (t, k)))
        .map(|(t, k)| {
            let mut row: Vec<f64> = (0..chains.dim).map(|i| chains.at(t, k, i)).collect();
            row.push(chains.log_density[t * chains.walkers + k]);
            row
        })
        .collect();
    let sampler_evaluations = parts.evaluations - parts.fit_evaluations;
    let sampling_s = (parts.elapsed_s - best.elapsed_s).max(1e-9);
    UncertaintyReport {
        format: UNCERTAINTY_FORMAT,
        credible_percent: credible,
        params,
        diagnostics,
        unexplained,
        best,
        samples: SampleTable { columns, thin, rows },
        rest_draws: Vec::new(),
        walkers,
        steps: steps.saturating_sub(1),
        sampler_evaluations,
        evaluations: parts.evaluations,
        evaluations_per_second: sampler_evaluations as f64 / sampling_s,
        elapsed_s: parts.elapsed_s,
        seed,
        stopped,
        runout_check: parts.runout_check,
    }
}

/// A short text summary of a report: every parameter's median and interval (speeds also in mph
/// and km/h), the diagnostics, and the evidence the model cannot explain. When the diagnostics are
/// not met, the intervals are withheld and the reasons given instead.
pub fn summary_text(report: &UncertaintyReport) -> String {
    let mut out = String::new();
    let d = &report.diagnostics;
    let _ = writeln!(
        out,
        "posterior: {} walkers x {} steps, {} evaluations ({:.0}/s), {:.1} s, stopped: {:?}",
        report.walkers,
        report.steps,
        report.evaluations,
        report.evaluations_per_second,
        report.elapsed_s,
        report.stopped
    );
    let _ = writeln!(
        out,
        "diagnostics: max split R-hat {:.3} (limit {}), smallest ESS {:.0} (at least {}), acceptance {:.2}",
        d.max_rhat, d.rhat_limit, d.smallest_ess, d.min_ess, d.acceptance_rate
    );
    if !d.met {
        let _ = writeln!(out, "NOT CONVERGED: the intervals below are withheld because {}.", d.unmet.join("; "));
    }
    let c = &report.runout_check;
    let _ = writeln!(
        out,
        "sampler run-outs (adaptive, {} m) against the case's own at the best point: rest poses {:.3} m and {:.2} deg apart",
        c.tolerance_m, c.rest_distance_m, c.rest_heading_deg
    );
    for p in &report.params {
        let mut name = p.param.to_string();
        if let Some(v) = &p.vehicle {
            name.push_str(&format!(" {v}"));
        }
        if let Some(w) = p.wheel {
            name.push_str(&format!(" {}", w.name()));
        }
        let speed = StudyParam::from_name(p.param) == Some(StudyParam::Fit(crate::document::ParamKind::SpeedMps));
        let interval = |lo: f64, hi: f64, f: &dyn Fn(f64) -> f64| format!("[{:.2}, {:.2}]", f(lo), f(hi));
        if d.met {
            let _ = write!(
                out,
                "  {name}: median {:.4}, {}% interval {}",
                p.median,
                report.credible_percent,
                interval(p.low, p.high, &|x| x)
            );
            if speed {
                let mph = crate::units::mps_to_mph;
                let kmh = crate::units::mps_to_kmh;
                let _ = write!(
                    out,
                    " m/s = {:.1} mph {} = {:.1} km/h {}",
                    mph(p.median),
                    interval(p.low, p.high, &mph),
                    kmh(p.median),
                    interval(p.low, p.high, &kmh)
                );
            }
        } else {
            let _ = write!(out, "  {name}: median {:.4} (interval withheld)", p.median);
            if speed {
                let _ = write!(out, " m/s = {:.1} mph", crate::units::mps_to_mph(p.median));
            }
        }
        let _ = writeln!(out, "  [R-hat {:.3}, ESS {:.0}]", p.rhat, p.ess);
    }
    if report.unexplained.is_empty() {
        let _ = writeln!(out, "every evidence item lies within 3 sigma at the best point");
    }
    for r in &report.unexplained {
        let _ = writeln!(
            out,
            "NOT EXPLAINED: {:?} {:?} #{} ({}) is {:.1} sigma from the best point (residual {:.3}, sigma {:.3})",
            r.kind,
            r.component,
            r.index,
            r.vehicle.as_deref().unwrap_or("unknown vehicle"),
            r.z,
            r.residual,
            r.sigma
        );
    }
    out
}
