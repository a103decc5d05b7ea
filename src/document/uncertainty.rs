//! The `uncertainty` block of a case document (`crashfit uncertainty`): the uncertain inputs
//! sampled with the fitted parameters, and the sampler's limits. [`crate::uncertainty`] checks it
//! against its case.

use serde::{Deserialize, Serialize};

use crate::vehicle::Wheel;

fn default_credible_percent() -> f64 {
    90.0
}
fn default_time_limit() -> f64 {
    60.0
}
fn default_max_evaluations() -> u64 {
    200_000
}
fn default_ensembles() -> usize {
    1
}
fn is_one(n: &usize) -> bool {
    *n == 1
}

/// The `uncertainty` block of a case.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct UncertaintySpec {
    /// Uncertain inputs (nuisance parameters), sampled jointly with the `fit.vary` parameters and
    /// reported with them. Default none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub inputs: Vec<UncertainInputSpec>,
    /// Central credible interval reported per parameter, percent. Default 90; valid [50, 99.9].
    #[serde(default = "default_credible_percent")]
    pub credible_percent: f64,
    /// Seed of the fit and of every sampler stream. Default: `fit.seed`, else 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Wall-clock limit of the whole run (fit and sampling), s. Default 60; valid (0, 3600].
    #[serde(default = "default_time_limit")]
    pub time_limit_s: f64,
    /// Evaluation limit of the whole run (fit and sampling). Default 200,000; valid [1000, 10⁷].
    #[serde(default = "default_max_evaluations")]
    pub max_evaluations: u64,
    /// Ensemble size (walkers). Default max(4·d, 24) for d sampled parameters, rounded up to even;
    /// valid [2·d + 2, 512].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub walkers: Option<usize>,
    /// Independent ensembles G sampled side by side, each of `walkers` walkers (G·walkers in
    /// all), merged into one set of chains for the diagnostics and the report; a service runs
    /// them as tasks any worker may claim. Default 1; valid [1, 16].
    #[serde(default = "default_ensembles", skip_serializing_if = "is_one")]
    pub ensembles: usize,
}

impl Default for UncertaintySpec {
    fn default() -> Self {
        Self {
            inputs: Vec::new(),
            credible_percent: default_credible_percent(),
            seed: None,
            time_limit_s: default_time_limit(),
            max_evaluations: default_max_evaluations(),
            walkers: None,
            ensembles: default_ensembles(),
        }
    }
}

/// Which case quantity an uncertain input stands for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum InputParam {
    /// Road friction µ, dimensionless.
    Friction,
    /// A vehicle's mass, kg (static loads follow).
    MassKg,
    /// A vehicle's yaw inertia, kg·m².
    YawInertiaKgm2,
    /// A vehicle's CG height, m.
    CgHeightM,
    /// Brake factor of one wheel of a vehicle.
    BrakeFactor,
}

impl InputParam {
    /// The JSON name.
    pub fn name(self) -> &'static str {
        match self {
            InputParam::Friction => "friction",
            InputParam::MassKg => "mass_kg",
            InputParam::YawInertiaKgm2 => "yaw_inertia_kgm2",
            InputParam::CgHeightM => "cg_height_m",
            InputParam::BrakeFactor => "brake_factor",
        }
    }
}

/// A prior distribution.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum DistributionName {
    /// Uniform on [`min`, `max`].
    Uniform,
    /// Normal with `mean` and `sd` (values outside the quantity's valid range have no density).
    Normal,
    /// Normal with `mean` and `sd` truncated to [`min`, `max`].
    TruncatedNormal,
}

/// One uncertain input.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct UncertainInputSpec {
    /// The quantity.
    pub param: InputParam,
    /// Vehicle id, for `mass_kg`, `yaw_inertia_kgm2`, `cg_height_m` and `brake_factor`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<String>,
    /// Wheel, for `brake_factor`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wheel: Option<Wheel>,
    /// The prior.
    pub distribution: DistributionName,
    /// Lower bound (`uniform`, `truncated_normal`), in the quantity's unit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<f64>,
    /// Upper bound (`uniform`, `truncated_normal`), in the quantity's unit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<f64>,
    /// Mean (`normal`, `truncated_normal`), in the quantity's unit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean: Option<f64>,
    /// Standard deviation (`normal`, `truncated_normal`), in the quantity's unit; > 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sd: Option<f64>,
}
