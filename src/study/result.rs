//! The study result (`crashfit.study_result/1`), its CSV form and the per-column summary.

use serde::Serialize;

use crate::study::spec::PlotSpec;

/// The study result format identifier.
pub const STUDY_RESULT_FORMAT: &str = "crashfit.study_result/1";

/// Which kind of study ran.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum StudyKind {
    /// A cartesian grid.
    Grid,
    /// Monte Carlo draws.
    MonteCarlo,
    /// Refits against perturbed evidence.
    EvidenceUncertainty,
}

/// What a column holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum ColumnRole {
    /// A parameter the study set (or, in an evidence-uncertainty study, a fitted parameter).
    Parameter,
    /// A per-vehicle output.
    Output,
    /// The evidence error, percent.
    ErrorPercent,
}

/// One column of the result table.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Column {
    /// The CSV header: `param`, `param:vehicle`, `brake_factor:vehicle:wheel`, `output:vehicle`
    /// or `error_percent`.
    pub name: String,
    /// What it holds.
    pub role: ColumnRole,
    /// Its unit (`m/s`, `deg`, …; empty for dimensionless).
    pub unit: &'static str,
}

/// Why the study stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum StudyStopped {
    /// Every run finished.
    Completed,
    /// The progress receiver asked to stop; `rows` holds the runs finished before.
    Cancelled,
    /// A time limit set by whoever ran the study (the service's cap on study time) ran out;
    /// `rows` holds the runs finished before. The study itself never sets this.
    TimeLimit,
}

/// A run that could not be simulated (its output cells are empty).
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RunFailure {
    /// Run index (row).
    pub run: usize,
    /// What went wrong.
    pub message: String,
}

/// Statistics of one column over the completed runs that have a value in it. Percentiles
/// interpolate linearly between order statistics (Hyndman–Fan type 7).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ColumnSummary {
    /// Column name.
    pub column: String,
    /// Number of values.
    pub count: usize,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (0 for one value).
    pub sd: f64,
    /// 5th percentile.
    pub p5: f64,
    /// Median.
    pub p50: f64,
    /// 95th percentile.
    pub p95: f64,
}

/// How many draws of a normal distribution were clamped into the parameter's valid range.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ClampCount {
    /// Column of the parameter.
    pub column: String,
    /// Draws clamped.
    pub count: usize,
}

/// A least-squares polynomial y = Σ c_k x^k over the completed runs.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TrendResult {
    /// x column.
    pub x: String,
    /// y column.
    pub y: String,
    /// Degree.
    pub degree: usize,
    /// Coefficients c_0 … c_degree (ascending powers).
    pub coefficients: Vec<f64>,
    /// Coefficient of determination 1 − SS_res/SS_tot.
    pub r_squared: f64,
    /// Points used.
    pub points: usize,
}

/// One fitted parameter of the unperturbed fit (evidence-uncertainty studies).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct NominalValue {
    /// Column of the parameter.
    pub column: String,
    /// Best value.
    pub value: f64,
}

/// The fit against the unperturbed evidence, with the refits' budget.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct NominalFit {
    /// Its error, percent.
    pub error_percent: f64,
    /// Its parameters.
    pub params: Vec<NominalValue>,
}

/// The result of a study (`crashfit.study_result/1`).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StudyResult {
    /// Always `crashfit.study_result/1`.
    pub format: &'static str,
    /// The study's name.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Which kind of study.
    pub kind: StudyKind,
    /// The seed (Monte Carlo and evidence-uncertainty studies).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Runs planned.
    pub runs: usize,
    /// Runs finished (rows 0 … completed − 1).
    pub completed: usize,
    /// Why it stopped.
    pub stopped: StudyStopped,
    /// The columns of `rows`, in CSV order.
    pub columns: Vec<Column>,
    /// One row per finished run, in run order; `null` where a run failed.
    pub rows: Vec<Vec<Option<f64>>>,
    /// Runs that could not be simulated.
    pub failures: Vec<RunFailure>,
    /// Per-column statistics.
    pub summary: Vec<ColumnSummary>,
    /// Normal draws clamped into range, per parameter (absent when none were).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub clamped: Vec<ClampCount>,
    /// The requested trend.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trend: Option<TrendResult>,
    /// The unperturbed fit (evidence-uncertainty studies).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nominal: Option<NominalFit>,
    /// The plot request, kept so the result alone can be drawn.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plot: Option<PlotSpec>,
    /// Wall time, s (the only field that differs between identical runs, with `runs_per_s`).
    pub elapsed_s: f64,
    /// Finished runs per second of wall time.
    pub runs_per_s: f64,
}

impl StudyResult {
    /// The table as CSV (RFC 4180): a header of column names, then one line per finished run in run
    /// order. Numbers use Rust's shortest round-trip form; a failed run's cells are empty. The text
    /// depends only on the values, so equal studies give byte-identical CSV at any thread count.
    pub fn to_csv(&self) -> String {
        let mut out = String::with_capacity(32 * (self.rows.len() + 1) * self.columns.len().max(1));
        let header: Vec<String> = self.columns.iter().map(|c| csv_field(&c.name)).collect();
        out.push_str(&header.join(","));
        out.push('\n');
        for row in &self.rows {
            for (j, cell) in row.iter().enumerate() {
                if j > 0 {
                    out.push(',');
                }
                if let Some(v) = cell {
                    out.push_str(&v.to_string());
                }
            }
            out.push('\n');
        }
        out
    }

    /// Index of the column called `name`.
    pub fn column_index(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c.name == name)
    }

    /// The (x, y) pairs of two columns over the rows where both have values.
    pub fn pairs(&self, x: usize, y: usize) -> Vec<(f64, f64)> {
        self.rows.iter().filter_map(|r| Some((r[x]?, r[y]?))).collect()
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The unit of a column from its name's unit suffix (`speed_mps:car` → `m/s`).
pub fn unit_of(column: &str) -> &'static str {
    let base = column.split(':').next().unwrap_or(column);
    const SUFFIXES: [(&str, &str); 9] = [
        ("_mps", "m/s"),
        ("_dps", "deg/s"),
        ("_deg", "deg"),
        ("_kgm2", "kg·m²"),
        ("_kg", "kg"),
        ("_m", "m"),
        ("_s", "s"),
        ("_j", "J"),
        ("_percent", "%"),
    ];
    SUFFIXES.iter().find(|(s, _)| base.ends_with(s)).map_or("", |(_, u)| u)
}

/// Percentile `q` ∈ [0, 1] of sorted values (type 7: linear between order statistics).
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        1 => sorted[0],
        n => {
            let h = q.clamp(0.0, 1.0) * (n - 1) as f64;
            let lo = h.floor() as usize;
            let hi = (lo + 1).min(n - 1);
            sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
        }
    }
}

/// Statistics of every column over `rows`.
pub fn summarise(columns: &[Column], rows: &[Vec<Option<f64>>]) -> Vec<ColumnSummary> {
    columns
        .iter()
        .enumerate()
        .filter_map(|(j, c)| {
            let mut v: Vec<f64> = rows.iter().filter_map(|r| r[j]).collect();
            if v.is_empty() {
                return None;
            }
            v.sort_by(f64::total_cmp);
            let n = v.len();
            let mean = v.iter().sum::<f64>() / n as f64;
            let sd =
                if n > 1 { (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt() } else { 0.0 };
            Some(ColumnSummary {
                column: c.name.clone(),
                count: n,
                min: v[0],
                max: v[n - 1],
                mean,
                sd,
                p5: percentile(&v, 0.05),
                p50: percentile(&v, 0.5),
                p95: percentile(&v, 0.95),
            })
        })
        .collect()
}

/// Least-squares polynomial of `degree` through `points`; `None` with fewer points than
/// coefficients or a singular design.
pub fn fit_polynomial(points: &[(f64, f64)], degree: usize) -> Option<(Vec<f64>, f64)> {
    let n = points.len();
    let k = degree + 1;
    if n < k {
        return None;
    }
    // Centre and scale x so that the Vandermonde columns stay well conditioned, then map back.
    let (lo, hi) = points.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.0), hi.max(p.0)));
    let centre = 0.5 * (lo + hi);
    let scale = if hi > lo { 0.5 * (hi - lo) } else { 1.0 };
    let a = nalgebra::DMatrix::from_fn(n, k, |i, j| ((points[i].0 - centre) / scale).powi(j as i32));
    let b = nalgebra::DVector::from_iterator(n, points.iter().map(|p| p.1));
    let c = a.clone().svd(true, true).solve(&b, 1e-12).ok()?;
    let fitted = &a * &c;
    let mean = b.mean();
    let ss_tot: f64 = b.iter().map(|y| (y - mean).powi(2)).sum();
    let ss_res: f64 = b.iter().zip(fitted.iter()).map(|(y, f)| (y - f).powi(2)).sum();
    let r2 = if ss_tot > 0.0 { 1.0 - ss_res / ss_tot } else { 1.0 };
    // Expand Σ c_j ((x − centre)/scale)^j into ascending powers of x.
    let mut coeffs = vec![0.0; k];
    for (j, &cj) in c.iter().enumerate() {
        // ((x − m)/s)^j = s^−j Σ_i C(j, i) x^i (−m)^(j−i)
        let mut binom = 1.0;
        for (i, ci) in coeffs.iter_mut().enumerate().take(j + 1) {
            *ci += cj * binom * (-centre).powi((j - i) as i32) / scale.powi(j as i32);
            binom = binom * (j - i) as f64 / (i + 1) as f64;
        }
    }
    c.iter().all(|v| v.is_finite()).then_some((coeffs, r2))
}

/// Evaluate Σ c_k x^k.
pub fn eval_polynomial(coefficients: &[f64], x: f64) -> f64 {
    coefficients.iter().rev().fold(0.0, |acc, c| acc * x + c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quadratic_is_recovered_exactly() {
        let pts: Vec<(f64, f64)> =
            (0..20).map(|i| i as f64 * 0.05).map(|x| (x, 0.75 - 0.2 * x - 0.3 * x * x)).collect();
        let (c, r2) = fit_polynomial(&pts, 2).unwrap();
        assert!((c[0] - 0.75).abs() < 1e-10 && (c[1] + 0.2).abs() < 1e-10 && (c[2] + 0.3).abs() < 1e-10, "{c:?}");
        assert!((r2 - 1.0).abs() < 1e-12);
        // Far from the origin too (the centring must map back).
        let far: Vec<(f64, f64)> = (0..10).map(|i| 100.0 + i as f64).map(|x| (x, 2.0 + 0.5 * x)).collect();
        let (c, _) = fit_polynomial(&far, 1).unwrap();
        assert!((c[0] - 2.0).abs() < 1e-8 && (c[1] - 0.5).abs() < 1e-10, "{c:?}");
        assert!((eval_polynomial(&c, 110.0) - 57.0).abs() < 1e-8);
    }

    #[test]
    fn percentiles_interpolate() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(percentile(&v, 0.5), 3.0);
        assert!((percentile(&v, 0.05) - 1.2).abs() < 1e-12);
        assert!((percentile(&v, 0.95) - 4.8).abs() < 1e-12);
    }

    #[test]
    fn units_from_names() {
        assert_eq!(unit_of("speed_mps:car"), "m/s");
        assert_eq!(unit_of("yaw_inertia_kgm2:car"), "kg·m²");
        assert_eq!(unit_of("drag_factor:car"), "");
        assert_eq!(unit_of("rest_x_m:car"), "m");
        assert_eq!(unit_of("brake_factor:car:front_left"), "");
        assert_eq!(unit_of("error_percent"), "%");
    }
}
