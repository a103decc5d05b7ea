//! Collision inputs, outcome, regimes, warnings, errors, the §2.5 invariant checker and the
//! compliance-matrix math shared by both models (physics.md §2.2, §2.4, §2.5).

use enumset::{EnumSet, EnumSetType};
use nalgebra::Matrix2;
use serde::{Serialize, Serializer};
use strum::{Display, IntoStaticStr};

use crate::geom::{cross, perp, world_to_body, wrap_angle, Vec2};

// ---------------------------------------------------------------------------------------------
// Inputs
// ---------------------------------------------------------------------------------------------

/// One vehicle's rigid-body state at the instant of impact (SI, world frame, CCW positive).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Body {
    /// Mass m, kg (finite, > 0).
    pub mass_kg: f64,
    /// Yaw moment of inertia I about the CG, kg·m² (finite, > 0).
    pub yaw_inertia_kgm2: f64,
    /// CG position x, world frame, m.
    pub position_m: Vec2,
    /// Heading ψ, rad, CCW from +X (unwrapped allowed). Only used for vehicle-frame outputs.
    pub heading_rad: f64,
    /// CG velocity v, world frame, m/s.
    pub velocity_mps: Vec2,
    /// Yaw rate ω, rad/s, CCW positive.
    pub yaw_rate_rps: f64,
}

/// The impulse point and the contact normal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contact {
    /// Impulse point C (POI), world frame, m.
    pub point_m: Vec2,
    /// Unit normal n̂, world frame, pointing **from vehicle 1 into vehicle 2**. t̂ = perp(n̂).
    /// Must have length 1 within 1e-9.
    pub normal: Vec2,
}

/// How the Brach impulse ratio µ_B = J_t/J_n is prescribed (§2.3).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BrachRatio {
    /// µ_B given directly, signed in crashfit's contact frame (t̂ = perp(n̂)); finite.
    Signed(f64),
    /// µ_B = f·µ0 with f ∈ [0, 1]; f = 1 ("100 % of critical") leaves V_t′ = 0.
    FractionOfCritical(f64),
}

/// Collision model and its parameters (§2.3).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CollisionModel {
    /// Kudlich–Slibar (crashfit's default).
    KudlichSlibar {
        /// Restitution e ∈ [0, 1] (> 0.5 accepted with a warning).
        restitution: f64,
        /// Friction bound µ ≥ 0 on |J_t|/J_n (PC-Crash's "impulse ratio").
        impulse_ratio: f64,
    },
    /// Brach planar impact mechanics with a prescribed ratio µ_B = J_t/J_n.
    Brach {
        /// Restitution e ∈ [0, 1] (> 0.5 accepted with a warning).
        restitution: f64,
        /// The prescribed impulse ratio.
        ratio: BrachRatio,
    },
}

impl CollisionModel {
    /// Restitution e of either model.
    pub fn restitution(&self) -> f64 {
        match *self {
            CollisionModel::KudlichSlibar { restitution, .. } | CollisionModel::Brach { restitution, .. } => {
                restitution
            }
        }
    }

    /// Which model this is.
    pub fn kind(&self) -> ModelKind {
        match self {
            CollisionModel::KudlichSlibar { .. } => ModelKind::KudlichSlibar,
            CollisionModel::Brach { .. } => ModelKind::Brach,
        }
    }
}

/// Model name carried by an [`Outcome`]; serialises as `"kudlich_slibar"` or `"brach"`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// Kudlich–Slibar.
    KudlichSlibar,
    /// Brach.
    Brach,
}

impl ModelKind {
    /// The serialised name.
    pub fn as_str(self) -> &'static str {
        match self {
            ModelKind::KudlichSlibar => "kudlich_slibar",
            ModelKind::Brach => "brach",
        }
    }
}

/// Impact regime (§2.4). Serialises as `"full"`, `"sliding"`, `"sliding_clamped"`, `"separating"`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, serde::Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Regime {
    /// KS: sticking accepted, V′ = −eV. Brach: µ_B = 1.0·µ0, V_t′ = 0.
    Full,
    /// Friction on the cone edge (KS) or a prescribed ratio (Brach, f < 1 or signed).
    Sliding,
    /// KS sliding would reverse the slip; replaced by the impulse giving V′ = −eV_n n̂.
    SlidingClamped,
    /// V_n ≤ 0: not approaching, J = 0, post = pre.
    Separating,
}

// ---------------------------------------------------------------------------------------------
// Flag sets (bit sets, no heap)
// ---------------------------------------------------------------------------------------------

/// The snake-case names of a flag set's members, in declaration order, joined by ", ".
pub fn flag_names<T: EnumSetType + Into<&'static str>>(set: EnumSet<T>) -> String {
    set.iter().map(Into::<&'static str>::into).collect::<Vec<_>>().join(", ")
}

/// A non-fatal condition raised by a collision (§2.3, §2.4). Serialises as its snake-case name.
#[derive(Debug, Hash, EnumSetType, Serialize, serde::Deserialize, IntoStaticStr, Display)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
#[enumset(serialize_repr = "list")]
pub enum Warning {
    /// KS clamp: the realised ratio |J_t|/J_n = |µ0| exceeds the friction bound µ.
    ClampExceedsMu,
    /// Brach: µ_B ≠ 0 and sgn(µ_B) ≠ sgn(V_t); friction then feeds the slip.
    MuSignOpposesSlip,
    /// Brach: the tangential slip reverses (V_t′·V_t < 0), i.e. |µ_B| exceeds |µ0|.
    SlipReversal,
    /// e > 0.5: energy safety is only established for e ≤ 0.5 (§2.6).
    RestitutionAboveHalf,
}

impl Warning {
    /// Snake-case name (as serialised).
    pub fn as_str(self) -> &'static str {
        self.into()
    }
}

/// A set of [`Warning`]s (serialises as a list of snake-case names, in declaration order).
pub type Warnings = EnumSet<Warning>;

/// One §2.5 invariant (as named by [`check_invariants`]).
#[derive(Debug, Hash, EnumSetType, Serialize, serde::Deserialize, IntoStaticStr, Display)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
#[enumset(serialize_repr = "list")]
pub enum Invariant {
    /// 1. Σ m_i v_i unchanged.
    LinearMomentum,
    /// 2. Σ [I_i ω_i + m_i (x_i − O) × v_i] unchanged about a far fixed point O.
    AngularMomentum,
    /// 2. I_i ω_i + m_i (x_i − C) × v_i unchanged for each vehicle about C.
    AngularMomentumAboutContact,
    /// 3. V_n′ = −e V_n.
    NormalRestitution,
    /// 4. KS full: V_t′ = −e V_t; clamped or Brach at µ0: V_t′ = 0.
    TangentialVelocity,
    /// 4. KS sliding: V_t′·V_t ≥ 0.
    NoSlipReversal,
    /// 4. KS sliding: E_t ≥ 0.
    SlidingEnergy,
    /// 5. T′ ≤ T·(1 + 1e-9).
    EnergyGain,
    /// Separating: J = 0 and post = pre.
    SeparatingChanged,
    /// Every quantity (momenta, energies, post states) is finite; fails on overflow.
    FiniteResult,
}

impl Invariant {
    /// Snake-case name (as serialised).
    pub fn as_str(self) -> &'static str {
        self.into()
    }
}

/// A set of violated [`Invariant`]s.
pub type Violations = EnumSet<Invariant>;

// ---------------------------------------------------------------------------------------------
// Outcome
// ---------------------------------------------------------------------------------------------

fn ser_vec2<S: Serializer>(v: &Vec2, s: S) -> Result<S::Ok, S::Error> {
    [v.x, v.y].serialize(s)
}

/// Per-vehicle collision results (§2.4 outputs). Index 0 is vehicle 1, which receives −J.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct VehicleOutcome {
    /// Post-impact CG velocity v′, world frame, m/s.
    #[serde(serialize_with = "ser_vec2")]
    pub velocity_mps: Vec2,
    /// Post-impact yaw rate ω′, rad/s, CCW positive.
    pub yaw_rate_rps: f64,
    /// Δω = ω′ − ω, rad/s.
    pub delta_yaw_rate_rps: f64,
    /// ΔV = v′ − v (−J/m1 or +J/m2), world frame, m/s.
    #[serde(serialize_with = "ser_vec2")]
    pub delta_velocity_mps: Vec2,
    /// |ΔV| = |J|/m, m/s.
    pub delta_v_mps: f64,
    /// ΔV in the vehicle frame: x longitudinal (forward +), y lateral (left +), m/s.
    #[serde(serialize_with = "ser_vec2")]
    pub delta_velocity_body_mps: Vec2,
    /// Impulse direction θ_J = atan2(J_i·ŷ, J_i·x̂), rad, CCW from forward, (−π, π];
    /// `None` when J = 0.
    pub impulse_direction_rad: Option<f64>,
    /// PDOF: angle of −J_i (where the force comes from), degrees **clockwise** from forward,
    /// (−180, 180]; 0 frontal, +90 right side. `None` when J = 0.
    pub pdof_deg: Option<f64>,
    /// Clock position: PDOF/30 rounded to the nearest hour, 1..=12 (12 = frontal).
    pub clock: Option<u8>,
    /// Deformation energy share E_i under the default split E₁ = E·m₂/(m₁+m₂), J.
    pub ees_energy_j: f64,
    /// EES_i = √(2E_i/m_i) under the default split, m/s.
    pub ees_mps: f64,
}

/// Result of one collision (§2.4). Plain data.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Outcome {
    /// The model that produced the impulse.
    pub model: ModelKind,
    /// The impact regime.
    pub regime: Regime,
    /// Impulse J on vehicle 2 (vehicle 1 receives −J), world frame, N·s.
    #[serde(serialize_with = "ser_vec2")]
    pub impulse_ns: Vec2,
    /// J_n = J·n̂, N·s (> 0 compressive).
    pub impulse_normal_ns: f64,
    /// J_t = J·t̂, N·s, with t̂ = perp(n̂).
    pub impulse_tangential_ns: f64,
    /// Per-vehicle results, `[vehicle 1, vehicle 2]`.
    pub vehicles: [VehicleOutcome; 2],
    /// Pre-impact normal relative velocity V_n = (v_1C − v_2C)·n̂, m/s (> 0 approaching).
    pub normal_velocity_mps: f64,
    /// Pre-impact tangential relative velocity V_t = (v_1C − v_2C)·t̂, m/s.
    pub tangential_velocity_mps: f64,
    /// Post-impact V_n′, m/s.
    pub post_normal_velocity_mps: f64,
    /// Post-impact V_t′, m/s.
    pub post_tangential_velocity_mps: f64,
    /// n̂·MV: normal component of the sticking (compression) impulse S = MV, N·s; 0 if separating.
    pub sticking_normal_ns: f64,
    /// t̂·MV: tangential component of S = MV, N·s; 0 if separating.
    pub sticking_tangential_ns: f64,
    /// µ_req = (t̂·MV)/(n̂·MV), the signed sticking ratio; `None` if n̂·MV ≤ 0 or separating.
    pub required_ratio: Option<f64>,
    /// Brach critical ratio µ0 (V_t′ = 0) at this e; `None` if its denominator
    /// (1+e)W_tt V_n − W_tn V_t ≤ 0 or separating.
    pub critical_ratio: Option<f64>,
    /// Realised J_t/J_n; `None` when J_n = 0 (separating).
    pub realised_ratio: Option<f64>,
    /// Energy loss E = −ΔT = ½ J·(V + V′), J (≥ 0).
    pub energy_loss_j: f64,
    /// Normal (crush) part E_n = ½(1 − e) J_n V_n, J.
    pub crush_energy_j: f64,
    /// Tangential (sliding) part E_t = ½ J_t (V_t + V_t′), J; E_n + E_t = E.
    pub sliding_energy_j: f64,
    /// Non-fatal conditions raised.
    pub warnings: Warnings,
}

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

/// Why a collision could not be computed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CollisionError {
    /// An input is non-finite or outside its range.
    #[error("invalid collision input `{}`: {reason}", input_path(*.vehicle, .field))]
    InvalidInput {
        /// 0-based vehicle index (0 = vehicle 1) for a [`Body`] field; `None` otherwise.
        vehicle: Option<usize>,
        /// Short field name: a [`Body`] field, `point_m`, `normal`, `restitution`,
        /// `impulse_ratio`, `fraction_of_critical`, `energy_ratio` or `ees_mps`.
        field: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
    /// A denominator that must be positive is not (e.g. den = W_nn + µ W_nt ≤ 0).
    #[error("degenerate impact: {what} = {value} (must be > 0)")]
    Degenerate {
        /// Which quantity.
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// A §2.5 invariant failed after the update.
    #[error("collision invariant violated: {}", flag_names(*.0))]
    Invalid(Violations),
    /// A user-given EES split leaves the other vehicle a negative energy.
    #[error("EES split leaves vehicle {} a negative energy of {energy_j} J", .vehicle + 1)]
    NegativeEesRemainder {
        /// 0-based index of the vehicle that would get the negative remainder.
        vehicle: usize,
        /// The remainder, J (< 0).
        energy_j: f64,
    },
}

fn input_path(vehicle: Option<usize>, field: &str) -> String {
    match vehicle {
        Some(i) => format!("vehicles[{i}].{field}"),
        None => field.to_owned(),
    }
}

fn bad(vehicle: Option<usize>, field: &'static str, reason: &'static str) -> CollisionError {
    CollisionError::InvalidInput { vehicle, field, reason }
}

fn finite2(v: Vec2) -> bool {
    v.x.is_finite() && v.y.is_finite()
}

/// Validate all inputs; returns the exact unit normal.
pub(crate) fn validate(
    v1: &Body,
    v2: &Body,
    contact: &Contact,
    model: &CollisionModel,
) -> Result<Vec2, CollisionError> {
    for (i, b) in [v1, v2].into_iter().enumerate() {
        let i = Some(i);
        if !(b.mass_kg.is_finite() && b.mass_kg > 0.0) {
            return Err(bad(i, "mass_kg", "must be finite and > 0"));
        }
        if !(b.yaw_inertia_kgm2.is_finite() && b.yaw_inertia_kgm2 > 0.0) {
            return Err(bad(i, "yaw_inertia_kgm2", "must be finite and > 0"));
        }
        if !finite2(b.position_m) {
            return Err(bad(i, "position_m", "must be finite"));
        }
        if !b.heading_rad.is_finite() {
            return Err(bad(i, "heading_rad", "must be finite"));
        }
        if !finite2(b.velocity_mps) {
            return Err(bad(i, "velocity_mps", "must be finite"));
        }
        if !b.yaw_rate_rps.is_finite() {
            return Err(bad(i, "yaw_rate_rps", "must be finite"));
        }
    }
    if !finite2(contact.point_m) {
        return Err(bad(None, "point_m", "must be finite"));
    }
    let len = contact.normal.norm();
    if !(finite2(contact.normal) && (len - 1.0).abs() <= 1e-9) {
        return Err(bad(None, "normal", "must be a finite unit vector"));
    }
    let e = model.restitution();
    if !(e.is_finite() && (0.0..=1.0).contains(&e)) {
        return Err(bad(None, "restitution", "must be in [0, 1]"));
    }
    match *model {
        CollisionModel::KudlichSlibar { impulse_ratio, .. } => {
            if !(impulse_ratio.is_finite() && impulse_ratio >= 0.0) {
                return Err(bad(None, "impulse_ratio", "must be finite and >= 0"));
            }
        }
        CollisionModel::Brach { ratio, .. } => match ratio {
            BrachRatio::Signed(mu) => {
                if !mu.is_finite() {
                    return Err(bad(None, "impulse_ratio", "must be finite"));
                }
            }
            BrachRatio::FractionOfCritical(f) => {
                if !(f.is_finite() && (0.0..=1.0).contains(&f)) {
                    return Err(bad(None, "fraction_of_critical", "must be in [0, 1]"));
                }
            }
        },
    }
    Ok(contact.normal / len)
}

// ---------------------------------------------------------------------------------------------
// Compliance-matrix math (§2.2), shared by both models
// ---------------------------------------------------------------------------------------------

/// Pre-impact kinematics at C and the compliance matrix W (world axes) with its inverse M.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Impact {
    /// r_i = C − x_i, world.
    pub r: [Vec2; 2],
    /// n̂ and t̂ = perp(n̂).
    pub n: Vec2,
    pub t: Vec2,
    /// V = v_1C − v_2C, world.
    pub v: Vec2,
    pub v_n: f64,
    pub v_t: f64,
    /// W and M = W⁻¹ in world axes.
    pub w: Matrix2<f64>,
    pub m: Matrix2<f64>,
    /// W_nn = n̂ᵀWn̂, W_tt = t̂ᵀWt̂, W_nt = n̂ᵀWt̂.
    pub w_nn: f64,
    pub w_tt: f64,
    pub w_nt: f64,
}

/// V = (v1 + ω1 perp(r1)) − (v2 + ω2 perp(r2)) and r_i.
pub(crate) fn relative_velocity(v1: &Body, v2: &Body, c: Vec2) -> ([Vec2; 2], Vec2) {
    let r1 = c - v1.position_m;
    let r2 = c - v2.position_m;
    let v = (v1.velocity_mps + v1.yaw_rate_rps * perp(r1)) - (v2.velocity_mps + v2.yaw_rate_rps * perp(r2));
    ([r1, r2], v)
}

impl Impact {
    /// Build W, M for an approaching contact; `n` must be unit.
    pub(crate) fn new(v1: &Body, v2: &Body, c: Vec2, n: Vec2) -> Result<Self, CollisionError> {
        let (r, v) = relative_velocity(v1, v2, c);
        let t = perp(n);
        let (p1, p2) = (perp(r[0]), perp(r[1]));
        let w = Matrix2::identity() * (1.0 / v1.mass_kg + 1.0 / v2.mass_kg)
            + p1 * p1.transpose() / v1.yaw_inertia_kgm2
            + p2 * p2.transpose() / v2.yaw_inertia_kgm2;
        let det = w[(0, 0)] * w[(1, 1)] - w[(0, 1)] * w[(1, 0)];
        if !(det > 0.0 && det.is_finite()) {
            return Err(CollisionError::Degenerate { what: "det W", value: det });
        }
        let m = Matrix2::new(w[(1, 1)], -w[(0, 1)], -w[(1, 0)], w[(0, 0)]) / det;
        Ok(Impact {
            r,
            n,
            t,
            v,
            v_n: v.dot(&n),
            v_t: v.dot(&t),
            w,
            m,
            w_nn: n.dot(&(w * n)),
            w_tt: t.dot(&(w * t)),
            w_nt: n.dot(&(w * t)),
        })
    }

    /// Sticking impulse S = M V (world).
    pub(crate) fn sticking(&self) -> Vec2 {
        self.m * self.v
    }

    /// Change of V for impulse J: V′ = V − W J.
    pub(crate) fn post_v(&self, j: Vec2) -> Vec2 {
        self.v - self.w * j
    }

    /// Impulse with V_n′ = −eV_n and prescribed ratio J_t/J_n = µ:
    /// J = (1+e)V_n/(W_nn + µW_nt)·(n̂ + µt̂).
    pub(crate) fn ratio_impulse(&self, e: f64, mu: f64) -> Result<Vec2, CollisionError> {
        let den = self.w_nn + mu * self.w_nt;
        if den.is_nan() || den <= 0.0 {
            return Err(CollisionError::Degenerate { what: "W_nn + mu W_nt", value: den });
        }
        Ok((1.0 + e) * self.v_n / den * (self.n + mu * self.t))
    }

    /// Impulse leaving V′ = −eV_n n̂ (common tangential velocity): J = M[(1+e)V_n n̂ + V_t t̂].
    pub(crate) fn stick_tangent_impulse(&self, e: f64) -> Vec2 {
        self.m * ((1.0 + e) * self.v_n * self.n + self.v_t * self.t)
    }

    /// µ_req = (t̂·MV)/(n̂·MV) when n̂·MV > 0.
    pub(crate) fn required_ratio(&self) -> Option<f64> {
        let s = self.sticking();
        let sn = self.n.dot(&s);
        (sn > 0.0).then(|| self.t.dot(&s) / sn)
    }

    /// µ0 = [W_nn V_t − (1+e) W_tn V_n]/[(1+e) W_tt V_n − W_tn V_t] when the denominator > 0.
    pub(crate) fn critical_ratio(&self, e: f64) -> Option<f64> {
        let den = (1.0 + e) * self.w_tt * self.v_n - self.w_nt * self.v_t;
        (den > 0.0).then(|| (self.w_nn * self.v_t - (1.0 + e) * self.w_nt * self.v_n) / den)
    }

    /// Threshold below which V_t counts as zero: 1e-9·|V|.
    pub(crate) fn slip_eps(&self) -> f64 {
        1e-9 * self.v.norm()
    }
}

/// Sign with sgn(0) = 0.
pub(crate) fn sgn(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// What a model solver hands back.
pub(crate) struct Solution {
    pub j: Vec2,
    pub regime: Regime,
    pub warnings: Warnings,
}

/// `dv` must equal `j_on_vehicle / b.mass_kg`.
fn vehicle_outcome(b: &Body, dv: Vec2, dw: f64, j_on_vehicle: Vec2, ees: Ees) -> VehicleOutcome {
    let j_body = world_to_body(j_on_vehicle, b.heading_rad);
    let dir = (j_on_vehicle.x != 0.0 || j_on_vehicle.y != 0.0).then(|| j_body.y.atan2(j_body.x));
    // `+ 0.0` turns −0° into +0°.
    let pdof = dir.map(|th| wrap_angle(-(th + std::f64::consts::PI)).to_degrees() + 0.0);
    let clock = pdof.map(|p| {
        let h = (p / 30.0).round().rem_euclid(12.0) as u8;
        if h == 0 {
            12
        } else {
            h
        }
    });
    VehicleOutcome {
        velocity_mps: b.velocity_mps + dv,
        yaw_rate_rps: b.yaw_rate_rps + dw,
        delta_yaw_rate_rps: dw,
        delta_velocity_mps: dv,
        delta_v_mps: dv.norm(),
        delta_velocity_body_mps: j_body / b.mass_kg,
        impulse_direction_rad: dir,
        pdof_deg: pdof,
        clock,
        ees_energy_j: ees.energy_j,
        ees_mps: ees.speed_mps,
    }
}

/// Apply J (on vehicle 2) and assemble every output. No checks.
pub(crate) fn build_outcome(v1: &Body, v2: &Body, imp: &Impact, e: f64, kind: ModelKind, sol: Solution) -> Outcome {
    let j = sol.j;
    let [r1, r2] = imp.r;
    let (m1, m2) = (v1.mass_kg, v2.mass_kg);
    let dv1 = -j / m1;
    let dw1 = -cross(r1, j) / v1.yaw_inertia_kgm2;
    let dv2 = j / m2;
    let dw2 = cross(r2, j) / v2.yaw_inertia_kgm2;
    // V′ from the post-impact states (equals V − WJ).
    let vp = (v1.velocity_mps + dv1 + (v1.yaw_rate_rps + dw1) * perp(r1))
        - (v2.velocity_mps + dv2 + (v2.yaw_rate_rps + dw2) * perp(r2));
    let (j_n, j_t) = (j.dot(&imp.n), j.dot(&imp.t));
    let (vp_n, vp_t) = (vp.dot(&imp.n), vp.dot(&imp.t));
    let energy = 0.5 * j.dot(&(imp.v + vp));
    let e_n = 0.5 * (1.0 - e) * j_n * imp.v_n;
    let e_t = 0.5 * j_t * (imp.v_t + vp_t);
    let [ees1, ees2] = split_default(energy, m1, m2);
    let s = imp.sticking();
    Outcome {
        model: kind,
        regime: sol.regime,
        impulse_ns: j,
        impulse_normal_ns: j_n,
        impulse_tangential_ns: j_t,
        vehicles: [vehicle_outcome(v1, dv1, dw1, -j, ees1), vehicle_outcome(v2, dv2, dw2, j, ees2)],
        normal_velocity_mps: imp.v_n,
        tangential_velocity_mps: imp.v_t,
        post_normal_velocity_mps: vp_n,
        post_tangential_velocity_mps: vp_t,
        sticking_normal_ns: s.dot(&imp.n),
        sticking_tangential_ns: s.dot(&imp.t),
        required_ratio: imp.required_ratio(),
        critical_ratio: imp.critical_ratio(e),
        realised_ratio: (j_n != 0.0).then(|| j_t / j_n),
        energy_loss_j: energy,
        crush_energy_j: e_n,
        sliding_energy_j: e_t,
        warnings: sol.warnings,
    }
}

/// The `separating` outcome: J = 0, post = pre.
pub(crate) fn separating(v1: &Body, v2: &Body, c: Vec2, n: Vec2, kind: ModelKind, warnings: Warnings) -> Outcome {
    let (_, v) = relative_velocity(v1, v2, c);
    let t = perp(n);
    let none = Ees { energy_j: 0.0, speed_mps: 0.0 };
    Outcome {
        model: kind,
        regime: Regime::Separating,
        impulse_ns: Vec2::zeros(),
        impulse_normal_ns: 0.0,
        impulse_tangential_ns: 0.0,
        vehicles: [
            vehicle_outcome(v1, Vec2::zeros(), 0.0, Vec2::zeros(), none),
            vehicle_outcome(v2, Vec2::zeros(), 0.0, Vec2::zeros(), none),
        ],
        normal_velocity_mps: v.dot(&n),
        tangential_velocity_mps: v.dot(&t),
        post_normal_velocity_mps: v.dot(&n),
        post_tangential_velocity_mps: v.dot(&t),
        sticking_normal_ns: 0.0,
        sticking_tangential_ns: 0.0,
        required_ratio: None,
        critical_ratio: None,
        realised_ratio: None,
        energy_loss_j: 0.0,
        crush_energy_j: 0.0,
        sliding_energy_j: 0.0,
        warnings,
    }
}

// ---------------------------------------------------------------------------------------------
// §2.5 invariants
// ---------------------------------------------------------------------------------------------

/// Relative tolerance of §2.5.
pub const INVARIANT_REL_TOL: f64 = 1e-9;
/// Absolute tolerance of §2.5 (SI units of the quantity compared).
pub const INVARIANT_ABS_TOL: f64 = 1e-6;

/// `|err| ≤ max(1e-9·scale, 1e-6)`; NaN fails.
fn within(err: f64, scale: f64) -> bool {
    err.abs() <= (INVARIANT_REL_TOL * scale).max(INVARIANT_ABS_TOL)
}

/// Offset of the fixed point O from C used for the far-point angular-momentum check, m.
pub const FAR_POINT_OFFSET_M: Vec2 = Vec2::new(150.0, -90.0);

/// Check every §2.5 invariant of `outcome` against the pre-impact bodies, from first
/// principles (post states in `outcome.vehicles`, J recomputed as m₂Δv₂). Tolerance: 1e-9
/// relative or 1e-6 absolute (SI); energy T′ ≤ T(1 + 1e-9).
///
/// The tangential condition (4) depends on the regime: KS `full` V_t′ = −eV_t; `sliding_clamped`
/// and Brach `full` V_t′ = 0; KS `sliding` V_t′·V_t ≥ 0 and E_t ≥ 0. Brach `sliding` has no
/// tangential invariant (its violations are warnings; the energy check decides). `separating`
/// requires post = pre.
pub fn check_invariants(
    v1: &Body,
    v2: &Body,
    contact: &Contact,
    restitution: f64,
    outcome: &Outcome,
) -> Result<(), Violations> {
    let mut bad = Violations::empty();
    let e = restitution;
    let c = contact.point_m;
    let n = contact.normal;
    let t = perp(n);
    let pre = [v1, v2];
    let post: [(Vec2, f64); 2] = [
        (outcome.vehicles[0].velocity_mps, outcome.vehicles[0].yaw_rate_rps),
        (outcome.vehicles[1].velocity_mps, outcome.vehicles[1].yaw_rate_rps),
    ];

    // 1. Linear momentum.
    let p0 = v1.mass_kg * v1.velocity_mps + v2.mass_kg * v2.velocity_mps;
    let p1 = v1.mass_kg * post[0].0 + v2.mass_kg * post[1].0;
    let p_scale: f64 = (0..2).map(|i| pre[i].mass_kg * (pre[i].velocity_mps.norm() + post[i].0.norm())).sum();
    if !within((p1 - p0).norm(), p_scale) {
        bad.insert(Invariant::LinearMomentum);
    }

    // 2. Angular momentum: about a far fixed point O (sum) and about C (each vehicle).
    let ang = |o: Vec2, b: &Body, v: Vec2, w: f64| {
        let l = b.yaw_inertia_kgm2 * w + b.mass_kg * cross(b.position_m - o, v);
        let s = b.yaw_inertia_kgm2 * w.abs() + b.mass_kg * (b.position_m - o).norm() * v.norm();
        (l, s)
    };
    let o = c + FAR_POINT_OFFSET_M;
    let (mut l0, mut l1, mut ls) = (0.0, 0.0, 0.0);
    for i in 0..2 {
        let (a, sa) = ang(o, pre[i], pre[i].velocity_mps, pre[i].yaw_rate_rps);
        let (b, sb) = ang(o, pre[i], post[i].0, post[i].1);
        l0 += a;
        l1 += b;
        ls += sa + sb;
        let (a, sa) = ang(c, pre[i], pre[i].velocity_mps, pre[i].yaw_rate_rps);
        let (b, sb) = ang(c, pre[i], post[i].0, post[i].1);
        if !within(b - a, sa + sb) {
            bad.insert(Invariant::AngularMomentumAboutContact);
        }
    }
    if !within(l1 - l0, ls) {
        bad.insert(Invariant::AngularMomentum);
    }

    // Contact velocities, pre and post, from the states.
    let contact_v = |b: &Body, v: Vec2, w: f64| {
        let r = c - b.position_m;
        (v + w * perp(r), v.norm() + w.abs() * r.norm())
    };
    let (a1, s1) = contact_v(v1, v1.velocity_mps, v1.yaw_rate_rps);
    let (a2, s2) = contact_v(v2, v2.velocity_mps, v2.yaw_rate_rps);
    let (b1, s3) = contact_v(v1, post[0].0, post[0].1);
    let (b2, s4) = contact_v(v2, post[1].0, post[1].1);
    let (vv, vp) = (a1 - a2, b1 - b2);
    let v_scale = s1 + s2 + s3 + s4;
    let (v_n, v_t, vp_n, vp_t) = (vv.dot(&n), vv.dot(&t), vp.dot(&n), vp.dot(&t));

    // Kinetic energy.
    let ke = |b: &Body, v: Vec2, w: f64| 0.5 * (b.mass_kg * v.norm_squared() + b.yaw_inertia_kgm2 * w * w);
    let t0 = ke(v1, v1.velocity_mps, v1.yaw_rate_rps) + ke(v2, v2.velocity_mps, v2.yaw_rate_rps);
    let t1 = ke(v1, post[0].0, post[0].1) + ke(v2, post[1].0, post[1].1);

    if outcome.regime == Regime::Separating {
        let unchanged = within((post[0].0 - v1.velocity_mps).norm(), v_scale)
            && within((post[1].0 - v2.velocity_mps).norm(), v_scale)
            && within(post[0].1 - v1.yaw_rate_rps, v1.yaw_rate_rps.abs())
            && within(post[1].1 - v2.yaw_rate_rps, v2.yaw_rate_rps.abs())
            && outcome.impulse_ns == Vec2::zeros();
        if !unchanged {
            bad.insert(Invariant::SeparatingChanged);
        }
    } else {
        // 3. Normal restitution.
        if !within(vp_n + e * v_n, v_scale) {
            bad.insert(Invariant::NormalRestitution);
        }
        // 4. Tangential.
        let brach = outcome.model == ModelKind::Brach;
        let tangential_ok = match outcome.regime {
            Regime::Full if !brach => within(vp_t + e * v_t, v_scale),
            Regime::Full | Regime::SlidingClamped => within(vp_t, v_scale),
            _ => true,
        };
        if !tangential_ok {
            bad.insert(Invariant::TangentialVelocity);
        }
        if outcome.regime == Regime::Sliding && !brach {
            let reversed = vp_t * v_t < 0.0 && !within(vp_t, v_scale) && !within(v_t, v_scale);
            if reversed {
                bad.insert(Invariant::NoSlipReversal);
            }
            let j = v2.mass_kg * (post[1].0 - v2.velocity_mps);
            let e_t = 0.5 * j.dot(&t) * (v_t + vp_t);
            if e_t.is_nan() || e_t < -(INVARIANT_REL_TOL * t0).max(INVARIANT_ABS_TOL) {
                bad.insert(Invariant::SlidingEnergy);
            }
        }
    }
    // 5. No energy gain.
    if t1.is_nan() || t1 > t0 * (1.0 + INVARIANT_REL_TOL) {
        bad.insert(Invariant::EnergyGain);
    }
    let finite =
        [t0, t1, p_scale, ls, v_scale, outcome.energy_loss_j, outcome.delta_v_sum()].iter().all(|x| x.is_finite());
    if !finite {
        bad.insert(Invariant::FiniteResult);
    }
    if bad.is_empty() {
        Ok(())
    } else {
        Err(bad)
    }
}

// ---------------------------------------------------------------------------------------------
// EES
// ---------------------------------------------------------------------------------------------

/// One vehicle's share of the deformation energy and its energy-equivalent speed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Ees {
    /// Deformation energy E_i attributed to the vehicle, J (≥ 0).
    pub energy_j: f64,
    /// EES_i = √(2E_i/m_i), m/s.
    pub speed_mps: f64,
}

/// How E_def is split between the vehicles (§2.4 EES).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum EesSplit {
    /// Springs in series with stiffness ∝ mass (**assumption**): E₁ = E_def·m₂/(m₁+m₂).
    #[default]
    MassProportional,
    /// User-given E₁/E₂ (finite, ≥ 0).
    EnergyRatio(f64),
    /// User-given EES of vehicle 1, m/s (finite, ≥ 0); vehicle 2 gets the remainder.
    Vehicle1Ees(f64),
    /// User-given EES of vehicle 2, m/s (finite, ≥ 0); vehicle 1 gets the remainder.
    Vehicle2Ees(f64),
}

fn ees_of(energy_j: f64, mass_kg: f64) -> Ees {
    let energy_j = energy_j.max(0.0);
    Ees { energy_j, speed_mps: (2.0 * energy_j / mass_kg).sqrt() }
}

fn split_default(e_def: f64, m1: f64, m2: f64) -> [Ees; 2] {
    let e1 = e_def * m2 / (m1 + m2);
    [ees_of(e1, m1), ees_of(e_def - e1, m2)]
}

/// Split a deformation energy between the vehicles and compute each EES.
///
/// `energy_loss_j` is E and `crush_energy_j` E_n (as in [`Outcome`]); E_def = E, or
/// clamp(E_n, 0, E) with `crush_only`. `masses_kg` = [m₁, m₂] (> 0). A user-given EES whose
/// energy exceeds E_def (beyond 1e-9 relative) is a [`CollisionError::NegativeEesRemainder`].
pub fn ees_split(
    energy_loss_j: f64,
    crush_energy_j: f64,
    masses_kg: [f64; 2],
    split: EesSplit,
    crush_only: bool,
) -> Result<[Ees; 2], CollisionError> {
    let [m1, m2] = masses_kg;
    for (i, m) in masses_kg.into_iter().enumerate() {
        if !(m.is_finite() && m > 0.0) {
            return Err(bad(Some(i), "mass_kg", "must be finite and > 0"));
        }
    }
    if !(energy_loss_j.is_finite() && crush_energy_j.is_finite()) {
        return Err(bad(None, "energy_loss_j", "must be finite"));
    }
    let total = energy_loss_j.max(0.0);
    let e_def = if crush_only { crush_energy_j.clamp(0.0, total) } else { total };
    let user_speed = |s: f64| {
        if s.is_finite() && s >= 0.0 {
            Ok(s)
        } else {
            Err(bad(None, "ees_mps", "must be finite and >= 0"))
        }
    };
    let remainder = |given: f64, other: usize| {
        let rest = e_def - given;
        if rest < -INVARIANT_REL_TOL * e_def.max(given) {
            Err(CollisionError::NegativeEesRemainder { vehicle: other, energy_j: rest })
        } else {
            Ok(rest.max(0.0))
        }
    };
    Ok(match split {
        EesSplit::MassProportional => split_default(e_def, m1, m2),
        EesSplit::EnergyRatio(q) => {
            if !(q.is_finite() && q >= 0.0) {
                return Err(bad(None, "energy_ratio", "must be finite and >= 0"));
            }
            let e1 = e_def * q / (1.0 + q);
            [ees_of(e1, m1), ees_of(e_def - e1, m2)]
        }
        EesSplit::Vehicle1Ees(s) => {
            let s = user_speed(s)?;
            let e1 = 0.5 * m1 * s * s;
            [Ees { energy_j: e1, speed_mps: s }, ees_of(remainder(e1, 1)?, m2)]
        }
        EesSplit::Vehicle2Ees(s) => {
            let s = user_speed(s)?;
            let e2 = 0.5 * m2 * s * s;
            [ees_of(remainder(e2, 0)?, m1), Ees { energy_j: e2, speed_mps: s }]
        }
    })
}

impl Outcome {
    fn delta_v_sum(&self) -> f64 {
        self.vehicles.iter().map(|v| v.delta_v_mps + v.yaw_rate_rps.abs() + v.ees_mps).sum()
    }

    /// EES of both vehicles with a user-given split; see [`ees_split`]. `masses_kg` = [m₁, m₂].
    pub fn ees(&self, masses_kg: [f64; 2], split: EesSplit, crush_only: bool) -> Result<[Ees; 2], CollisionError> {
        ees_split(self.energy_loss_j, self.crush_energy_j, masses_kg, split, crush_only)
    }
}
