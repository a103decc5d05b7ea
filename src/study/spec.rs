//! The `crashfit.study/1` document as submitted.

use serde::{Deserialize, Serialize};
use strum::{EnumString, IntoStaticStr, VariantArray};

use crate::document::{CaseSpec, ParamKind};
use crate::vehicle::Wheel;

/// The study document format identifier.
pub const STUDY_FORMAT: &str = "crashfit.study/1";

/// A parameter a study can set: any fit parameter (a `fit.vary` name, set exactly as a fit sets
/// it), or one of the case's own quantities that a fit does not vary. In JSON it is its name
/// (`speed_mps`, …, `friction`, then `mass_kg`, `yaw_inertia_kgm2`, `cg_height_m`); see
/// [`StudyParam::name`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum StudyParam {
    /// A fit parameter, in its unit (see [`ParamKind`]).
    Fit(ParamKind),
    /// A vehicle's mass, kg (static loads follow; the yaw inertia does not).
    MassKg,
    /// A vehicle's yaw inertia, kg·m².
    YawInertiaKgm2,
    /// A vehicle's CG height, m (matters only with `simulation.load_transfer`).
    CgHeightM,
}

/// One grid axis: a parameter and the values it takes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct GridAxisSpec {
    /// The parameter.
    pub param: StudyParam,
    /// Vehicle id, for per-vehicle parameters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<String>,
    /// Wheel, for `brake_factor`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wheel: Option<Wheel>,
    /// The values, in the parameter's unit. At least one.
    pub values: Vec<f64>,
}

/// The distribution of a Monte Carlo draw.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum DistributionKind {
    /// Uniform on [`min`, `max`].
    Uniform,
    /// Normal with `mean` and `sd`; draws outside the parameter's valid range are clamped to it
    /// (and counted in the result's `clamped`).
    Normal,
    /// Normal with `mean` and `sd`, restricted to [`min`, `max`] by rejection.
    TruncatedNormal,
}

/// One Monte Carlo draw: `{"param", "vehicle"?, "wheel"?, "distribution", "min"/"max" or
/// "mean"/"sd" (truncated_normal: all four)}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct DrawSpec {
    /// The parameter.
    pub param: StudyParam,
    /// Vehicle id, for per-vehicle parameters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<String>,
    /// Wheel, for `brake_factor`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wheel: Option<Wheel>,
    /// The distribution.
    pub distribution: DistributionKind,
    /// Lower bound (uniform, truncated_normal).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<f64>,
    /// Upper bound (uniform, truncated_normal).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<f64>,
    /// Mean (normal, truncated_normal).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean: Option<f64>,
    /// Standard deviation, > 0 (normal, truncated_normal).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sd: Option<f64>,
}

fn default_seed() -> u64 {
    1
}

/// Monte Carlo: `runs` independent draws, run i's random stream derived from (`seed`, i).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct MonteCarloSpec {
    /// Number of runs, at least 1 and at most the configured maximum.
    pub runs: u64,
    /// Seed. Default 1.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// The draws. At least one.
    pub draws: Vec<DrawSpec>,
}

/// How evidence is perturbed in an evidence-uncertainty study.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum PerturbationKind {
    /// Each coordinate (and heading) uniform within ± its tolerance.
    #[default]
    Uniform,
    /// Each coordinate normal with σ = tolerance/2, truncated at ± the tolerance (the tolerance
    /// read as a 95 % bound that is never exceeded).
    Normal,
}

/// Refit the case N times against evidence perturbed within stated tolerances.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct EvidenceUncertaintySpec {
    /// Number of refits, at least 1 and at most the configured maximum.
    pub refits: u64,
    /// Seed of the perturbations and of each refit's search. Default 1.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Perturbation distribution. Default uniform.
    #[serde(default)]
    pub distribution: PerturbationKind,
    /// Tolerance on each rest-position coordinate, m. Default 0; valid [0, 100].
    #[serde(default)]
    pub rest_position_m: f64,
    /// Tolerance on each rest heading, degrees. Default 0; valid [0, 180].
    #[serde(default)]
    pub rest_heading_deg: f64,
    /// Tolerance on each intermediate-position coordinate, m. Default 0; valid [0, 100].
    #[serde(default)]
    pub intermediate_position_m: f64,
    /// Tolerance on each intermediate heading, degrees. Default 0; valid [0, 180].
    #[serde(default)]
    pub intermediate_heading_deg: f64,
    /// Evaluation budget of each refit. Default: the case's `fit.max_evaluations`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_evaluations: Option<u64>,
    /// Wall-clock limit of each refit, s. Default: the case's `fit.time_limit_s`. A refit that hits
    /// it is no longer reproducible.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_limit_s: Option<f64>,
}

/// A per-run output of a study.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, IntoStaticStr, EnumString, VariantArray)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum OutputName {
    /// CG path length from impact to rest, m.
    TravelM,
    /// Signed heading change from impact to rest, degrees.
    RotationDeg,
    /// Eq. (4) drag factor over the run-out (path length).
    DragFactor,
    /// Rotational share of the post-impact kinetic energy.
    RotationalEnergyShare,
    /// Largest |yaw rate|, deg/s.
    PeakYawRateDps,
    /// Rest position x, m.
    #[strum(serialize = "rest_x_m")]
    RestXM,
    /// Rest position y, m.
    #[strum(serialize = "rest_y_m")]
    RestYM,
    /// Rest heading, degrees, unwrapped.
    RestHeadingDeg,
    /// Time of rest (or t_max), s.
    RestTimeS,
    /// Post-impact translational kinetic energy, J.
    TranslationalEnergyJ,
    /// Post-impact rotational kinetic energy, J.
    RotationalEnergyJ,
    /// The evidence error, percent (case-level; needs evidence).
    ErrorPercent,
}

impl OutputName {
    /// Every per-vehicle output, the default list.
    pub const PER_VEHICLE: [OutputName; 11] = [
        OutputName::TravelM,
        OutputName::RotationDeg,
        OutputName::DragFactor,
        OutputName::RotationalEnergyShare,
        OutputName::PeakYawRateDps,
        OutputName::RestXM,
        OutputName::RestYM,
        OutputName::RestHeadingDeg,
        OutputName::RestTimeS,
        OutputName::TranslationalEnergyJ,
        OutputName::RotationalEnergyJ,
    ];

    /// The JSON (and CSV column) name.
    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// How a plot draws its data.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum PlotMode {
    /// Lines through the points of each series, in x order.
    Line,
    /// Points only.
    Scatter,
}

/// Where a plot's legend sits.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum LegendPosition {
    /// Top left corner.
    UpperLeft,
    /// Top right corner (default).
    #[default]
    UpperRight,
    /// Bottom left corner.
    LowerLeft,
    /// Bottom right corner.
    LowerRight,
}

/// What `crashfit study --plot` and `GET /v1/studies/{id}/plot.svg` draw. Every field is optional;
/// the defaults are the first output against the first parameter, one series per value of the
/// second grid parameter (grid: lines; otherwise a scatter).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct PlotSpec {
    /// Title. Default: the study's name.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub title: Option<String>,
    /// Column on the x axis (a CSV column name, e.g. `speed_mps:car`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x: Option<String>,
    /// Column on the y axis.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub y: Option<String>,
    /// Column whose distinct values split the points into series.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub series: Option<String>,
    /// Line or scatter.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<PlotMode>,
    /// Display unit of the x axis (`mph`, `kmh`, `ft`, `ftlb`), converted from the column's SI unit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x_unit: Option<String>,
    /// Display unit of the y axis.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub y_unit: Option<String>,
    /// Display unit of the series values.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub series_unit: Option<String>,
    /// Axis label override (the unit is appended).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x_label: Option<String>,
    /// Axis label override (the unit is appended).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub y_label: Option<String>,
    /// Legend corner. Default upper right.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub legend: Option<LegendPosition>,
}

/// A least-squares polynomial trend y(x) over the completed runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct TrendSpec {
    /// Column of the independent variable.
    pub x: String,
    /// Column of the dependent variable.
    pub y: String,
    /// Polynomial degree, 1 to 5 (2: the paper's quadratic).
    pub degree: usize,
}

/// A whole study as submitted (`crashfit.study/1`): a base case and exactly one of `grid`,
/// `monte_carlo` and `evidence_uncertainty`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct StudySpec {
    /// Must be `crashfit.study/1`.
    pub format: String,
    /// Free-text name.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The base case (`crashfit.case/1`, inline).
    pub case: CaseSpec,
    /// A cartesian product of parameter values; the first axis varies slowest.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid: Option<Vec<GridAxisSpec>>,
    /// Random draws from stated distributions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub monte_carlo: Option<MonteCarloSpec>,
    /// Refits against perturbed evidence (the case needs `evidence` and `fit`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evidence_uncertainty: Option<EvidenceUncertaintySpec>,
    /// Per-run outputs, each reported per vehicle. Default: all of them; `error_percent` is added
    /// whenever the case has evidence. Not used by an evidence-uncertainty study.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outputs: Option<Vec<OutputName>>,
    /// The plot.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plot: Option<PlotSpec>,
    /// A polynomial trend to fit and report (and draw when it matches the plot's axes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trend: Option<TrendSpec>,
}

#[cfg(test)]
mod name_tests {
    use strum::VariantArray;

    use super::OutputName;
    use crate::document::{EdrQuantity, ParamKind};
    use crate::vehicle::Wheel;

    /// Each variant's strum name (used for columns, messages and lookups) against the serde name
    /// (what JSON carries), so the two spellings cannot drift apart.
    fn assert_names_match_serde<T>(name: impl Fn(T) -> &'static str)
    where
        T: VariantArray + Copy + serde::Serialize + std::str::FromStr + PartialEq + std::fmt::Debug,
    {
        for &v in T::VARIANTS {
            let json = serde_json::to_value(v).unwrap();
            assert_eq!(json.as_str(), Some(name(v)), "{v:?}");
            assert_eq!(name(v).parse::<T>().ok(), Some(v), "{v:?}");
        }
    }

    #[test]
    fn json_names_are_the_serde_names() {
        assert_names_match_serde(OutputName::name);
        assert_names_match_serde(ParamKind::name);
        assert_names_match_serde(EdrQuantity::name);
        assert_names_match_serde(Wheel::name);
    }
}
