//! Requests and responses of the analysis endpoints (`crashfit.analysis/1`).
//!
//! Every quantity is SI with the unit in the key. Where reconstructionists think in US units a
//! second, explicit key is accepted (`_ft`, `_mph`, `_lb`, `_lbfts2`); exactly one of the two keys
//! of a quantity may be given, and nothing is ever inferred from magnitudes. Responses carry SI
//! values plus `_ft`, `_mph`, `_kmh`, `_lb` and `_ftlb` copies.

use serde::{Deserialize, Serialize};

use crate::vehicle::Wheel;

/// The analysis document format identifier.
pub const ANALYSIS_FORMAT: &str = "crashfit.analysis/1";
/// The analysis result format identifier.
pub const ANALYSIS_RESULT_FORMAT: &str = "crashfit.analysis_result/1";

/// One tyre of a segment.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct TireInput {
    /// Which wheel (reported back only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wheel: Option<Wheel>,
    /// Distance Δd_k the tyre travelled over the segment, m (or `distance_ft`). Required for
    /// Eq. (3) and (5).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance_m: Option<f64>,
    /// The same in feet.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance_ft: Option<f64>,
    /// Static load W_k on the tyre, N (or `load_lb`, pound-force). Required; > 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub load_n: Option<f64>,
    /// The same in pound-force.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub load_lb: Option<f64>,
    /// Slip angle α, degrees, for Eq. (1) with `road_friction`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slip_angle_deg: Option<f64>,
    /// Braking level f_long ∈ [0, µ0] for Eq. (1) with `road_friction` (µ0 when locked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub braking_level: Option<f64>,
}

/// One segment's start and end conditions for Eq. (3)–(5) (`POST /v1/analysis/drag-factor`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct DragFactorRequest {
    /// Vehicle mass, kg (or `weight_lb`). Required; > 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mass_kg: Option<f64>,
    /// Vehicle weight, lb (pound-force; the mass in pounds at standard gravity).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weight_lb: Option<f64>,
    /// Yaw moment of inertia I, kg·m² (or `yaw_inertia_lbfts2`). Required; > 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw_inertia_kgm2: Option<f64>,
    /// The same in lb·ft·s².
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw_inertia_lbfts2: Option<f64>,
    /// CG travel Δd_cg over the segment, m (or `cg_distance_ft`). Required; > 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cg_distance_m: Option<f64>,
    /// The same in feet.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cg_distance_ft: Option<f64>,
    /// µ_tire of every tyre (e.g. the road µ for locked wheels). Give this or `road_friction`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub friction: Option<f64>,
    /// Road friction µ0 for Eq. (1); then every tyre carries `slip_angle_deg` and `braking_level`,
    /// or the request carries one pair for the whole vehicle.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub road_friction: Option<f64>,
    /// Vehicle slip angle for Eq. (1) applied to the vehicle as a whole, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slip_angle_deg: Option<f64>,
    /// Vehicle braking level for Eq. (1) applied to the vehicle as a whole, [0, µ0].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub braking_level: Option<f64>,
    /// The tyres: distance and load each. Required; 1 to 16.
    #[serde(default)]
    pub tires: Vec<TireInput>,
    /// CG speed at the segment's start v_i, m/s (or `start_speed_mph`). Optional: without it the
    /// start speed is solved from Eq. (3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_speed_mps: Option<f64>,
    /// The same in mph.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_speed_mph: Option<f64>,
    /// Yaw rate at the start ω_i, deg/s. Required.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_yaw_rate_dps: Option<f64>,
    /// CG speed at the end v_{i−1}, m/s (or `end_speed_mph`). Default 0: the segment ends at rest.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_speed_mps: Option<f64>,
    /// The same in mph.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_speed_mph: Option<f64>,
    /// Yaw rate at the end ω_{i−1}, deg/s. Default 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_yaw_rate_dps: Option<f64>,
}

/// One segment of a chained speed calculation.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct SegmentInput {
    /// CG travel Δd over the segment, m (or `distance_ft`). Required; ≥ 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance_m: Option<f64>,
    /// The same in feet.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance_ft: Option<f64>,
    /// Effective friction µ of the vehicle over the segment. Give this or `road_friction`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub friction: Option<f64>,
    /// Road friction µ0 for Eq. (1) (see [`DragFactorRequest::road_friction`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub road_friction: Option<f64>,
    /// Vehicle slip angle for Eq. (1), degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slip_angle_deg: Option<f64>,
    /// Vehicle braking level for Eq. (1), [0, µ0].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub braking_level: Option<f64>,
    /// Tyres, for Eq. (1) per tyre (loads weight the mean) and, when they carry distances, for the
    /// Eq. (3) chain.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub tires: Vec<TireInput>,
    /// Yaw rate at the segment's start, deg/s. Required with tyre distances.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_yaw_rate_dps: Option<f64>,
    /// Yaw rate at the segment's end, deg/s. Required with tyre distances.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_yaw_rate_dps: Option<f64>,
}

/// Consecutive segments, in the order the vehicle travelled them, chained backwards from the speed
/// at the end of the last one (`POST /v1/analysis/segment-speeds`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct SegmentSpeedsRequest {
    /// Speed at the end of the last segment, m/s (or `end_speed_mph`). Default 0 (rest).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_speed_mps: Option<f64>,
    /// The same in mph.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_speed_mph: Option<f64>,
    /// Mass, kg (or `weight_lb`); needed for the Eq. (3) chain only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mass_kg: Option<f64>,
    /// Weight, lb.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weight_lb: Option<f64>,
    /// Yaw inertia, kg·m² (or `yaw_inertia_lbfts2`); needed for the Eq. (3) chain only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw_inertia_kgm2: Option<f64>,
    /// The same in lb·ft·s².
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw_inertia_lbfts2: Option<f64>,
    /// The segments, first travelled first. 1 to 1000.
    #[serde(default)]
    pub segments: Vec<SegmentInput>,
}

/// A `crashfit.analysis/1` document: exactly one of the two requests.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct AnalysisRequest {
    /// Must be `crashfit.analysis/1`.
    pub format: String,
    /// Eq. (3)–(5) for one segment.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drag_factor: Option<DragFactorRequest>,
    /// Eq. (2) (and Eq. (3) where possible) chained over segments.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub segment_speeds: Option<SegmentSpeedsRequest>,
}

/// How the friction of a segment was obtained.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum FrictionMethod {
    /// µ given directly.
    Given,
    /// Eq. (1) per tyre, load-weighted.
    CrashPerTire,
    /// Eq. (1) for the vehicle as a whole.
    CrashVehicle,
}

/// The friction used, Eq. (1).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct FrictionOut {
    /// Vehicle value µ (load-weighted mean of the tyres' values).
    pub vehicle: f64,
    /// How it was obtained.
    pub method: FrictionMethod,
    /// Per tyre, in request order (empty without tyres).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub tires: Vec<f64>,
}

/// One tyre's part of the tyre work.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TireWorkOut {
    /// Wheel name, when given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wheel: Option<Wheel>,
    /// Distance travelled, m.
    pub distance_m: f64,
    /// The same in feet.
    pub distance_ft: f64,
    /// Load, N.
    pub load_n: f64,
    /// The same in pound-force.
    pub load_lb: f64,
    /// The tyre's friction.
    pub friction: f64,
    /// µ_k W_k Δd_k, J.
    pub work_j: f64,
    /// The same in ft·lb.
    pub work_ftlb: f64,
}

/// Kinetic energy lost over the segment, the left side of Eq. (3).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct KineticEnergyChangeOut {
    /// ½m(v_i² − v_{i−1}²), J.
    pub translational_j: f64,
    /// ½I(ω_i² − ω_{i−1}²), J.
    pub rotational_j: f64,
    /// Sum, J.
    pub total_j: f64,
    /// Translational, ft·lb.
    pub translational_ftlb: f64,
    /// Rotational, ft·lb.
    pub rotational_ftlb: f64,
    /// Sum, ft·lb.
    pub total_ftlb: f64,
    /// Rotational share of the start kinetic energy, ½Iω_i² / (½mv_i² + ½Iω_i²).
    pub start_rotational_share: f64,
}

/// Eq. (5)'s two terms.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct DragFactorTermsOut {
    /// Σ W_k Δd_k / (W Δd_cg).
    pub tire_distance_ratio: f64,
    /// µ-weighted first term Σ µ_k W_k Δd_k / (W Δd_cg).
    pub tire_distance_term: f64,
    /// I(ω_i² − ω_{i−1}²)/(2mgΔd_cg).
    pub rotational_term: f64,
    /// First term − second term.
    pub drag_factor: f64,
}

/// Where a start speed came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum SpeedSource {
    /// Given in the request.
    Given,
    /// Solved from Eq. (3).
    EnergyBalance,
}

/// The answer to a [`DragFactorRequest`].
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct DragFactorResponse {
    /// The friction used (Eq. 1).
    pub friction: FrictionOut,
    /// Per-tyre work.
    pub tires: Vec<TireWorkOut>,
    /// Eq. (3) right-hand side Σ µ_k W_k Δd_k, J.
    pub tire_work_j: f64,
    /// The same in ft·lb.
    pub tire_work_ftlb: f64,
    /// Eq. (3) left-hand side.
    pub kinetic_energy_change: KineticEnergyChangeOut,
    /// µ_eff = ΔKE / Σ W_k Δd_k: the friction that balances Eq. (3) with these speeds.
    pub implied_friction: f64,
    /// ΔKE − tyre work, J (0 when the start speed was solved from Eq. 3).
    pub energy_balance_residual_j: f64,
    /// Start speed v_i, m/s.
    pub start_speed_mps: f64,
    /// The same in mph.
    pub start_speed_mph: f64,
    /// The same in km/h.
    pub start_speed_kmh: f64,
    /// Whether it was given or solved.
    pub start_speed_source: SpeedSource,
    /// End speed v_{i−1}, m/s.
    pub end_speed_mps: f64,
    /// The same in mph.
    pub end_speed_mph: f64,
    /// Eq. (4) drag factor from the start and end speeds.
    pub drag_factor: f64,
    /// Eq. (5) and its terms.
    pub drag_factor_terms: DragFactorTermsOut,
    /// Eq. (2) start speed from the CG distance and the vehicle µ, ignoring rotation, m/s.
    pub naive_start_speed_mps: f64,
    /// The same in mph.
    pub naive_start_speed_mph: f64,
    /// Plausibility notes (`loads_differ_from_weight`).
    pub warnings: Vec<String>,
}

/// One segment of a [`SegmentSpeedsResponse`].
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SegmentOut {
    /// CG distance, m.
    pub distance_m: f64,
    /// The same in feet.
    pub distance_ft: f64,
    /// The friction used.
    pub friction: FrictionOut,
    /// Eq. (2) chain: speed at the segment's start, m/s.
    pub start_speed_mps: f64,
    /// The same in mph.
    pub start_speed_mph: f64,
    /// The same in km/h.
    pub start_speed_kmh: f64,
    /// Eq. (2) chain: speed at the segment's end, m/s.
    pub end_speed_mps: f64,
    /// The same in mph.
    pub end_speed_mph: f64,
    /// Eq. (3) chain: speed at the segment's start, m/s (when every segment has Eq. 3 inputs).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub energy_balance_start_speed_mps: Option<f64>,
    /// The same in mph.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub energy_balance_start_speed_mph: Option<f64>,
}

/// The answer to a [`SegmentSpeedsRequest`].
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SegmentSpeedsResponse {
    /// Per segment, in travel order.
    pub segments: Vec<SegmentOut>,
    /// Eq. (2) speed at the start of the first segment, m/s.
    pub start_speed_mps: f64,
    /// The same in mph.
    pub start_speed_mph: f64,
    /// The same in km/h.
    pub start_speed_kmh: f64,
    /// Eq. (3) speed at the start of the first segment, m/s (when every segment has tyre distances
    /// and yaw rates, and mass and inertia are given).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub energy_balance_start_speed_mps: Option<f64>,
    /// The same in mph.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub energy_balance_start_speed_mph: Option<f64>,
    /// Why the Eq. (3) chain is absent, when it is.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub energy_balance_note: Option<String>,
}

/// A `crashfit.analysis_result/1` document.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct AnalysisResponse {
    /// Always `crashfit.analysis_result/1`.
    pub format: &'static str,
    /// The drag-factor answer.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub drag_factor: Option<DragFactorResponse>,
    /// The segment-speeds answer.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub segment_speeds: Option<SegmentSpeedsResponse>,
}
