//! Requests and responses of the analysis endpoints (`crashfit.analysis/1`).
//!
//! Every quantity is SI with the unit in the key. Where reconstructionists think in US units a
//! second, explicit key is accepted (`_ft`, `_mph`, `_lb`, `_lbfts2`); exactly one of the two keys
//! of a quantity may be given, and nothing is ever inferred from magnitudes. Responses carry SI
//! values plus `_ft`, `_mph`, `_kmh`, `_lb` and `_ftlb` copies.

use serde::{Deserialize, Serialize};

use crate::analysis::equations::{
    chain_start_speeds, crash_tire_friction, drag_factor_from_speeds, drag_factor_terms, energy_balance,
    energy_balance_start_speed, load_weighted_friction, segment_start_speed, SegmentMotion, TireTravel,
};
use crate::units::{
    mps_to_kmh, mps_to_mph, G, J_PER_FTLBF, KGM2_PER_LBFFTS2, KG_PER_LB, MPS_PER_MPH, M_PER_FT, N_PER_LBF,
};
use crate::validate::{prefixed, Problems};
use crate::vehicle::Wheel;

/// The analysis document format identifier.
pub const ANALYSIS_FORMAT: &str = "crashfit.analysis/1";
/// The analysis result format identifier.
pub const ANALYSIS_RESULT_FORMAT: &str = "crashfit.analysis_result/1";
/// Most tyres accepted per request (duals on heavy vehicles included).
pub const MAX_TIRES: usize = 16;
/// Most segments accepted per request.
pub const MAX_SEGMENTS: usize = 1000;
/// Largest accepted distance, m.
pub const MAX_DISTANCE_M: f64 = 10_000.0;
/// Largest accepted |yaw rate|, deg/s.
pub const MAX_YAW_RATE_DPS: f64 = 3600.0;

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

/// Friction inputs shared by a drag-factor request and a segment: either `friction` (µ_tire of
/// every tyre) or `road_friction` µ0 with Eq. (1) inputs, per tyre or for the whole vehicle.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct FrictionInputs {
    friction: Option<f64>,
    road_friction: Option<f64>,
    slip_angle_deg: Option<f64>,
    braking_level: Option<f64>,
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

// ---------------------------------------------------------------------------------------------
// Validation helpers
// ---------------------------------------------------------------------------------------------

/// Bounds on a quantity, checked on its SI value.
#[derive(Clone, Copy)]
struct Bounds {
    min: f64,
    /// True: strictly above `min`.
    open_min: bool,
    max: f64,
    unit: &'static str,
}

const POSITIVE_MASS: Bounds = Bounds { min: 0.0, open_min: true, max: 1.0e6, unit: "kg" };
const POSITIVE_INERTIA: Bounds = Bounds { min: 0.0, open_min: true, max: 1.0e7, unit: "kg·m²" };
const DISTANCE: Bounds = Bounds { min: 0.0, open_min: false, max: MAX_DISTANCE_M, unit: "m" };
const POSITIVE_DISTANCE: Bounds = Bounds { min: 0.0, open_min: true, max: MAX_DISTANCE_M, unit: "m" };
const LOAD: Bounds = Bounds { min: 0.0, open_min: true, max: 1.0e7, unit: "N" };
const SPEED: Bounds = Bounds { min: 0.0, open_min: false, max: 150.0, unit: "m/s" };

/// The SI value of a quantity given by exactly one of an SI key and a US key (`factor` converts
/// US to SI). Problems name the key that was given (or the SI key when neither was).
#[allow(clippy::too_many_arguments)]
fn quantity(
    problems: &mut Problems,
    base: &str,
    si: (&str, Option<f64>),
    us: (&str, Option<f64>),
    factor: f64,
    required: bool,
    bounds: Bounds,
) -> Option<f64> {
    let (key, value) = match (si.1, us.1) {
        (Some(_), Some(_)) => {
            problems.push(format!("{base}/{}", us.0), format!("give exactly one of {} and {}", si.0, us.0));
            return None;
        }
        (Some(v), None) => (si.0, v),
        (None, Some(v)) => (us.0, v * factor),
        (None, None) => {
            if required {
                problems.push(format!("{base}/{}", si.0), format!("required: give {} or {}", si.0, us.0));
            }
            return None;
        }
    };
    let pointer = format!("{base}/{key}");
    let low = if bounds.open_min { value <= bounds.min } else { value < bounds.min };
    if !value.is_finite() {
        problems.push(pointer, "must be a finite number");
        None
    } else if low || value > bounds.max {
        let open = if bounds.open_min { "(" } else { "[" };
        problems.push(
            pointer,
            format!(
                "{value} {u} is outside the valid range {open}{}, {}] {u}",
                bounds.min,
                bounds.max,
                u = bounds.unit
            ),
        );
        None
    } else {
        Some(value)
    }
}

fn yaw_rate(problems: &mut Problems, pointer: String, value: Option<f64>, required: bool) -> Option<f64> {
    match value {
        None if required => {
            problems.push(pointer, "required (deg/s)");
            None
        }
        None => Some(0.0),
        Some(v) => {
            problems.range(&pointer, v, -MAX_YAW_RATE_DPS, MAX_YAW_RATE_DPS, "deg/s");
            v.is_finite().then(|| v.to_radians())
        }
    }
}

/// A tyre after validation, SI.
struct Tire {
    wheel: Option<Wheel>,
    distance_m: Option<f64>,
    load_n: f64,
}

fn tires(problems: &mut Problems, base: &str, input: &[TireInput], need_distance: bool) -> Option<Vec<Tire>> {
    let before = problems.0.len();
    if input.len() > MAX_TIRES {
        problems.push(format!("{base}/tires"), format!("at most {MAX_TIRES} tyres"));
        return None;
    }
    let mut out = Vec::with_capacity(input.len());
    for (k, t) in input.iter().enumerate() {
        let b = format!("{base}/tires/{k}");
        let distance = quantity(
            problems,
            &b,
            ("distance_m", t.distance_m),
            ("distance_ft", t.distance_ft),
            M_PER_FT,
            need_distance,
            DISTANCE,
        );
        let load = quantity(problems, &b, ("load_n", t.load_n), ("load_lb", t.load_lb), N_PER_LBF, true, LOAD);
        out.push(Tire { wheel: t.wheel, distance_m: distance, load_n: load.unwrap_or(0.0) });
    }
    (problems.0.len() == before).then_some(out)
}

/// Resolve the friction of every tyre (Eq. 1 where asked); `tire_inputs` and `tires` align.
fn friction(
    problems: &mut Problems,
    base: &str,
    f: FrictionInputs,
    tire_inputs: &[TireInput],
    tires: &[Tire],
) -> Option<FrictionOut> {
    let per_tire_given = tire_inputs.iter().any(|t| t.slip_angle_deg.is_some() || t.braking_level.is_some());
    let vehicle_given = f.slip_angle_deg.is_some() || f.braking_level.is_some();
    match (f.friction, f.road_friction) {
        (Some(_), Some(_)) => {
            problems.push(format!("{base}/road_friction"), "give exactly one of friction and road_friction");
            None
        }
        (None, None) => {
            problems.push(
                format!("{base}/friction"),
                "required: give friction (µ), or road_friction with slip_angle_deg and braking_level for Eq. (1)",
            );
            None
        }
        (Some(mu), None) => {
            problems.above(&format!("{base}/friction"), mu, 0.0, 2.0, "");
            if vehicle_given {
                let key = if f.slip_angle_deg.is_some() { "slip_angle_deg" } else { "braking_level" };
                problems.push(format!("{base}/{key}"), "Eq. (1) inputs need road_friction instead of friction");
            }
            if let Some(k) = tire_inputs.iter().position(|t| t.slip_angle_deg.is_some() || t.braking_level.is_some()) {
                problems.push(format!("{base}/tires/{k}"), "Eq. (1) inputs need road_friction instead of friction");
            }
            Some(FrictionOut { vehicle: mu, method: FrictionMethod::Given, tires: vec![mu; tires.len()] })
        }
        (None, Some(mu0)) => {
            let before = problems.0.len();
            problems.above(&format!("{base}/road_friction"), mu0, 0.0, 2.0, "");
            if problems.0.len() > before {
                return None;
            }
            let check = |problems: &mut Problems, b: &str, slip: Option<f64>, braking: Option<f64>| -> Option<f64> {
                let slip = match slip {
                    Some(s) => {
                        problems.range(&format!("{b}/slip_angle_deg"), s, -180.0, 180.0, "deg");
                        s
                    }
                    None => {
                        problems.push(format!("{b}/slip_angle_deg"), "required with road_friction (Eq. 1)");
                        f64::NAN
                    }
                };
                let braking = match braking {
                    Some(v) => {
                        problems.range(&format!("{b}/braking_level"), v, 0.0, mu0, "");
                        v
                    }
                    None => {
                        problems.push(format!("{b}/braking_level"), "required with road_friction (Eq. 1)");
                        f64::NAN
                    }
                };
                (slip.is_finite() && braking.is_finite()).then(|| crash_tire_friction(mu0, slip.to_radians(), braking))
            };
            if per_tire_given && vehicle_given {
                problems.push(
                    format!("{base}/slip_angle_deg"),
                    "give Eq. (1) inputs either per tyre or for the whole vehicle, not both",
                );
                None
            } else if per_tire_given {
                let before = problems.0.len();
                let mus: Vec<f64> = tire_inputs
                    .iter()
                    .enumerate()
                    .map(|(k, t)| check(problems, &format!("{base}/tires/{k}"), t.slip_angle_deg, t.braking_level))
                    .map(|m| m.unwrap_or(f64::NAN))
                    .collect();
                if problems.0.len() > before {
                    return None;
                }
                let weighted: Vec<(f64, f64)> = tires.iter().zip(&mus).map(|(t, &m)| (t.load_n, m)).collect();
                Some(FrictionOut {
                    vehicle: load_weighted_friction(&weighted),
                    method: FrictionMethod::CrashPerTire,
                    tires: mus,
                })
            } else {
                let mu = check(problems, base, f.slip_angle_deg, f.braking_level)?;
                Some(FrictionOut { vehicle: mu, method: FrictionMethod::CrashVehicle, tires: vec![mu; tires.len()] })
            }
        }
    }
}

fn travels(tires: &[Tire], mus: &[f64]) -> Vec<TireTravel> {
    tires
        .iter()
        .zip(mus)
        .map(|(t, &mu)| TireTravel { distance_m: t.distance_m.unwrap_or(0.0), load_n: t.load_n, friction: mu })
        .collect()
}

/// The share of the gap between Σ W_k and m·g above which a warning is raised.
pub const LOAD_SUM_TOLERANCE: f64 = 0.01;

// ---------------------------------------------------------------------------------------------
// Endpoints
// ---------------------------------------------------------------------------------------------

/// Eq. (1), (3), (4) and (5) for one segment. Problems name pointers relative to the request.
pub fn drag_factor(req: &DragFactorRequest) -> Result<DragFactorResponse, Problems> {
    let mut p = Problems::default();
    let mass =
        quantity(&mut p, "", ("mass_kg", req.mass_kg), ("weight_lb", req.weight_lb), KG_PER_LB, true, POSITIVE_MASS);
    let inertia = quantity(
        &mut p,
        "",
        ("yaw_inertia_kgm2", req.yaw_inertia_kgm2),
        ("yaw_inertia_lbfts2", req.yaw_inertia_lbfts2),
        KGM2_PER_LBFFTS2,
        true,
        POSITIVE_INERTIA,
    );
    let cg = quantity(
        &mut p,
        "",
        ("cg_distance_m", req.cg_distance_m),
        ("cg_distance_ft", req.cg_distance_ft),
        M_PER_FT,
        true,
        POSITIVE_DISTANCE,
    );
    let start = quantity(
        &mut p,
        "",
        ("start_speed_mps", req.start_speed_mps),
        ("start_speed_mph", req.start_speed_mph),
        MPS_PER_MPH,
        false,
        SPEED,
    );
    let end = quantity(
        &mut p,
        "",
        ("end_speed_mps", req.end_speed_mps),
        ("end_speed_mph", req.end_speed_mph),
        MPS_PER_MPH,
        false,
        SPEED,
    )
    .unwrap_or(0.0);
    let w_start = yaw_rate(&mut p, "/start_yaw_rate_dps".into(), req.start_yaw_rate_dps, true);
    let w_end = yaw_rate(&mut p, "/end_yaw_rate_dps".into(), req.end_yaw_rate_dps, false);
    if req.tires.is_empty() {
        p.push("/tires", "required: at least one tyre with distance and load");
    }
    let tires = tires(&mut p, "", &req.tires, true);
    let fr = FrictionInputs {
        friction: req.friction,
        road_friction: req.road_friction,
        slip_angle_deg: req.slip_angle_deg,
        braking_level: req.braking_level,
    };
    let friction = tires.as_ref().and_then(|t| friction(&mut p, "", fr, &req.tires, t));
    let (Some(mass), Some(inertia), Some(cg), Some(w_start), Some(w_end), Some(tires), Some(friction)) =
        (mass, inertia, cg, w_start, w_end, tires, friction)
    else {
        return Err(p);
    };
    if !p.is_empty() {
        return Err(p);
    }
    let travel = travels(&tires, &friction.tires);
    let mut motion = SegmentMotion {
        mass_kg: mass,
        yaw_inertia_kgm2: inertia,
        start_speed_mps: start.unwrap_or(0.0),
        start_yaw_rate_rps: w_start,
        end_speed_mps: end,
        end_yaw_rate_rps: w_end,
    };
    let source = match start {
        Some(_) => SpeedSource::Given,
        None => {
            let Some(v) = energy_balance_start_speed(&motion, &travel) else {
                p.push(
                    "/start_yaw_rate_dps",
                    "the tyre work is smaller than the rotational energy lost: no start speed balances Eq. (3)",
                );
                return Err(p);
            };
            motion.start_speed_mps = v;
            SpeedSource::EnergyBalance
        }
    };
    let balance = energy_balance(&motion, &travel);
    let terms = drag_factor_terms(&motion, cg, &travel);
    let load_sum: f64 = tires.iter().map(|t| t.load_n).sum();
    let mut warnings = Vec::new();
    if (load_sum - mass * G).abs() > LOAD_SUM_TOLERANCE * mass * G {
        warnings.push(format!(
            "loads_differ_from_weight: the tyre loads sum to {load_sum:.0} N but m·g is {:.0} N; Eq. (5) uses W = m·g",
            mass * G
        ));
    }
    let ke_start = 0.5 * mass * motion.start_speed_mps.powi(2) + 0.5 * inertia * w_start.powi(2);
    let ftlb = |j: f64| j / J_PER_FTLBF;
    let naive = segment_start_speed(end, friction.vehicle, cg);
    Ok(DragFactorResponse {
        tires: tires
            .iter()
            .zip(&travel)
            .map(|(t, tr)| {
                let work = tr.friction * tr.load_n * tr.distance_m;
                TireWorkOut {
                    wheel: t.wheel,
                    distance_m: tr.distance_m,
                    distance_ft: tr.distance_m / M_PER_FT,
                    load_n: tr.load_n,
                    load_lb: tr.load_n / N_PER_LBF,
                    friction: tr.friction,
                    work_j: work,
                    work_ftlb: ftlb(work),
                }
            })
            .collect(),
        friction,
        tire_work_j: balance.tire_work_j,
        tire_work_ftlb: ftlb(balance.tire_work_j),
        kinetic_energy_change: KineticEnergyChangeOut {
            translational_j: balance.translational_change_j,
            rotational_j: balance.rotational_change_j,
            total_j: balance.kinetic_energy_change_j,
            translational_ftlb: ftlb(balance.translational_change_j),
            rotational_ftlb: ftlb(balance.rotational_change_j),
            total_ftlb: ftlb(balance.kinetic_energy_change_j),
            start_rotational_share: if ke_start > 0.0 { 0.5 * inertia * w_start.powi(2) / ke_start } else { 0.0 },
        },
        implied_friction: balance.implied_friction,
        energy_balance_residual_j: match source {
            SpeedSource::Given => balance.kinetic_energy_change_j - balance.tire_work_j,
            SpeedSource::EnergyBalance => 0.0,
        },
        start_speed_mps: motion.start_speed_mps,
        start_speed_mph: mps_to_mph(motion.start_speed_mps),
        start_speed_kmh: mps_to_kmh(motion.start_speed_mps),
        start_speed_source: source,
        end_speed_mps: end,
        end_speed_mph: mps_to_mph(end),
        drag_factor: drag_factor_from_speeds(motion.start_speed_mps, end, cg),
        drag_factor_terms: DragFactorTermsOut {
            tire_distance_ratio: terms.tire_distance_ratio,
            tire_distance_term: terms.tire_distance_term,
            rotational_term: terms.rotational_term,
            drag_factor: terms.drag_factor,
        },
        naive_start_speed_mps: naive,
        naive_start_speed_mph: mps_to_mph(naive),
        warnings,
    })
}

/// Eq. (2) chained backwards over segments, and the Eq. (3) chain where every segment has tyre
/// distances and yaw rates. Problems name pointers relative to the request.
pub fn segment_speeds(req: &SegmentSpeedsRequest) -> Result<SegmentSpeedsResponse, Problems> {
    let mut p = Problems::default();
    let end = quantity(
        &mut p,
        "",
        ("end_speed_mps", req.end_speed_mps),
        ("end_speed_mph", req.end_speed_mph),
        MPS_PER_MPH,
        false,
        SPEED,
    )
    .unwrap_or(0.0);
    let mass =
        quantity(&mut p, "", ("mass_kg", req.mass_kg), ("weight_lb", req.weight_lb), KG_PER_LB, false, POSITIVE_MASS);
    let inertia = quantity(
        &mut p,
        "",
        ("yaw_inertia_kgm2", req.yaw_inertia_kgm2),
        ("yaw_inertia_lbfts2", req.yaw_inertia_lbfts2),
        KGM2_PER_LBFFTS2,
        false,
        POSITIVE_INERTIA,
    );
    if req.segments.is_empty() {
        p.push("/segments", "required: at least one segment");
    } else if req.segments.len() > MAX_SEGMENTS {
        p.push("/segments", format!("at most {MAX_SEGMENTS} segments"));
        return Err(p);
    }
    struct Resolved {
        distance_m: f64,
        friction: FrictionOut,
        /// Tyre travel and yaw rates (start, end), when the segment has Eq. (3) inputs.
        eq3: Option<(Vec<TireTravel>, f64, f64)>,
    }
    let mut resolved = Vec::with_capacity(req.segments.len());
    for (k, s) in req.segments.iter().enumerate() {
        let b = format!("/segments/{k}");
        let before = p.0.len();
        let distance = quantity(
            &mut p,
            &b,
            ("distance_m", s.distance_m),
            ("distance_ft", s.distance_ft),
            M_PER_FT,
            true,
            DISTANCE,
        );
        let has_distances = s.tires.iter().any(|t| t.distance_m.is_some() || t.distance_ft.is_some());
        let tires = tires(&mut p, &b, &s.tires, has_distances);
        let fr = FrictionInputs {
            friction: s.friction,
            road_friction: s.road_friction,
            slip_angle_deg: s.slip_angle_deg,
            braking_level: s.braking_level,
        };
        let friction = tires.as_ref().and_then(|t| friction(&mut p, &b, fr, &s.tires, t));
        let yaw = if has_distances {
            let ws = yaw_rate(&mut p, format!("{b}/start_yaw_rate_dps"), s.start_yaw_rate_dps, true);
            let we = yaw_rate(&mut p, format!("{b}/end_yaw_rate_dps"), s.end_yaw_rate_dps, true);
            ws.zip(we)
        } else {
            for (key, v) in [("start_yaw_rate_dps", s.start_yaw_rate_dps), ("end_yaw_rate_dps", s.end_yaw_rate_dps)] {
                if v.is_some() {
                    p.push(format!("{b}/{key}"), "yaw rates are used by Eq. (3) and need tyre distances");
                }
            }
            None
        };
        if p.0.len() > before {
            continue;
        }
        let (Some(distance), Some(tires), Some(friction)) = (distance, tires, friction) else { continue };
        let eq3 = yaw.map(|(ws, we)| (travels(&tires, &friction.tires), ws, we));
        resolved.push(Resolved { distance_m: distance, friction, eq3 });
    }
    if !p.is_empty() {
        return Err(p);
    }
    let pairs: Vec<(f64, f64)> = resolved.iter().map(|r| (r.friction.vehicle, r.distance_m)).collect();
    let starts = chain_start_speeds(end, &pairs);

    // The Eq. (3) chain: every segment needs tyre distances, and mass and inertia must be given.
    let mut note = None;
    let mut eq3_starts: Option<Vec<f64>> = None;
    if !resolved.iter().all(|r| r.eq3.is_some()) {
        note = Some("the Eq. (3) chain needs tyre distances and yaw rates on every segment".to_string());
    } else if let (Some(m), Some(i)) = (mass, inertia) {
        let mut v = end;
        let mut speeds = vec![0.0; resolved.len()];
        let mut ok = true;
        for (k, r) in resolved.iter().enumerate().rev() {
            let (travel, ws, we) = r.eq3.as_ref().expect("checked");
            let motion = SegmentMotion {
                mass_kg: m,
                yaw_inertia_kgm2: i,
                start_speed_mps: 0.0,
                start_yaw_rate_rps: *ws,
                end_speed_mps: v,
                end_yaw_rate_rps: *we,
            };
            match energy_balance_start_speed(&motion, travel) {
                Some(s) => {
                    v = s;
                    speeds[k] = s;
                }
                None => {
                    note = Some(format!(
                        "segment {k}: the tyre work is smaller than the rotational energy lost, so Eq. (3) has no solution"
                    ));
                    ok = false;
                    break;
                }
            }
        }
        if ok {
            eq3_starts = Some(speeds);
        }
    } else {
        p.push(
            if mass.is_none() { "/mass_kg" } else { "/yaw_inertia_kgm2" },
            "required for the Eq. (3) chain that the segments' tyre distances ask for",
        );
        return Err(p);
    }
    let n = resolved.len();
    let segments = resolved
        .into_iter()
        .enumerate()
        .map(|(k, r)| {
            let end_k = if k + 1 < n { starts[k + 1] } else { end };
            let e3 = eq3_starts.as_ref().map(|s| s[k]);
            SegmentOut {
                distance_m: r.distance_m,
                distance_ft: r.distance_m / M_PER_FT,
                friction: r.friction,
                start_speed_mps: starts[k],
                start_speed_mph: mps_to_mph(starts[k]),
                start_speed_kmh: mps_to_kmh(starts[k]),
                end_speed_mps: end_k,
                end_speed_mph: mps_to_mph(end_k),
                energy_balance_start_speed_mps: e3,
                energy_balance_start_speed_mph: e3.map(mps_to_mph),
            }
        })
        .collect();
    let first = starts[0];
    let first_eq3 = eq3_starts.as_ref().map(|s| s[0]);
    Ok(SegmentSpeedsResponse {
        segments,
        start_speed_mps: first,
        start_speed_mph: mps_to_mph(first),
        start_speed_kmh: mps_to_kmh(first),
        energy_balance_start_speed_mps: first_eq3,
        energy_balance_start_speed_mph: first_eq3.map(mps_to_mph),
        energy_balance_note: note,
    })
}

/// Answer a `crashfit.analysis/1` document; problems name pointers within the document.
pub fn analyze(req: &AnalysisRequest) -> Result<AnalysisResponse, Problems> {
    let mut p = Problems::default();
    if req.format != ANALYSIS_FORMAT {
        p.push("/format", format!("must be \"{ANALYSIS_FORMAT}\""));
    }
    match (&req.drag_factor, &req.segment_speeds) {
        (Some(_), Some(_)) => p.push("/segment_speeds", "give exactly one of drag_factor and segment_speeds"),
        (None, None) => p.push("/drag_factor", "required: give drag_factor or segment_speeds"),
        _ => {}
    }
    if !p.is_empty() {
        return Err(p);
    }
    let drag = req.drag_factor.as_ref().map(drag_factor).transpose().map_err(|e| prefixed(e, "/drag_factor"))?;
    let segments =
        req.segment_speeds.as_ref().map(segment_speeds).transpose().map_err(|e| prefixed(e, "/segment_speeds"))?;
    Ok(AnalysisResponse { format: ANALYSIS_RESULT_FORMAT, drag_factor: drag, segment_speeds: segments })
}
