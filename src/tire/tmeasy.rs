//! TM-Easy tyre law (physics.md §4.1–§4.3): characteristic curve, combined slip with the
//! direction fix, load dependence and aligning torque.
//!
//! Two layers:
//! * [`TmEasyParams`] is the stored data set (serde), independent of load and road friction.
//! * [`TmEasyAtLoad`] is that set resolved at one wheel load F_z and road µ. The brake solve
//!   evaluates the combined-slip law dozens of times at the same load, so resolving once and
//!   evaluating [`TmEasyAtLoad::combined`] many times keeps the interpolation out of the loop.
//!
//! Slip signs follow physics.md §4.1: s_x = −(v_x − sgn(v_x)·w)/(w + v_N), s_y = −v_y/(w + v_N),
//! and forces take the slips' signs.

use serde::{Deserialize, Serialize};

/// Reference slip velocity v_N (m/s) of the default set: the slips' denominator is w + v_N, which
/// keeps them finite at standstill (§4.1).
pub const V_N_DEFAULT_MPS: f64 = 0.01;

/// Loads above this multiple of F_zN are clamped before interpolation (§4.2: q = min(F_z, 3.5F_zN)/F_zN).
pub const MAX_LOAD_RATIO: f64 = 3.5;

/// Characteristic-curve parameters of one slip direction (§4.1).
///
/// Used with two meanings, stated where used: absolute values at one load (forces in N, slope in
/// N per unit slip), or the per-load coefficients of a [`TmEasyProportional`] set.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CurveParams {
    /// Initial slope dF0 (N per unit slip), > 0. Raised to 2F_M/s_M inside the curve if lower.
    pub df0: f64,
    /// Slip at the force peak, s_M (dimensionless), > 0.
    pub s_m: f64,
    /// Peak force F_M (N), > 0.
    pub f_m: f64,
    /// Slip at which full sliding starts, s_S > s_M (dimensionless).
    pub s_s: f64,
    /// Full-sliding force F_S (N), > 0.
    pub f_s: f64,
}

impl CurveParams {
    /// The characteristic curve F(s) of this direction (N); odd in `s`. See [`characteristic_curve`].
    #[inline]
    pub fn force(&self, s: f64) -> f64 {
        characteristic_curve(s, self.df0, self.s_m, self.f_m, self.s_s, self.f_s)
    }
}

/// TM-Easy characteristic curve F(s) of one direction (§4.1), in the units of `f_m`/`f_s`.
///
/// Odd in `s`. Rising rational branch up to the peak (s_M, F_M), cubic (smooth-step) fall to
/// (s_S, F_S), constant F_S beyond. `df0` is raised to 2F_M/s_M if lower so the rising branch has
/// no inflection. F(s_M) = F_M, F′(s_M) = 0, F′(0) = max(dF0, 2F_M/s_M), F′(s_S) = 0.
/// Valid for s_m > 0, f_m > 0, s_s > s_m, f_s ≥ 0; `s` may be any finite value.
#[inline]
pub fn characteristic_curve(s: f64, df0: f64, s_m: f64, f_m: f64, s_s: f64, f_s: f64) -> f64 {
    let a = s.abs();
    let f = if a <= s_m {
        let df0 = df0.max(2.0 * f_m / s_m);
        let sigma = a / s_m;
        df0 * a / (1.0 + sigma * (sigma + df0 * s_m / f_m - 2.0))
    } else if a >= s_s {
        f_s
    } else {
        let l = (a - s_m) / (s_s - s_m);
        f_m - (f_m - f_s) * l * l * (3.0 - 2.0 * l)
    };
    f.copysign(s)
}

/// Aligning-torque trail parameters (§4.2): (n/L)(s_y) starts at (n/L)₀, crosses zero at s_y0,
/// overshoots negative and returns to zero at s_yE.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrailParams {
    /// Trail ratio at zero lateral slip, (n/L)₀ (dimensionless, pneumatic trail over contact length), ≥ 0.
    pub n_l0: f64,
    /// Lateral slip at which the trail crosses zero, s_y0 > 0.
    pub s_y0: f64,
    /// Lateral slip beyond which the trail is zero (full sliding), s_yE > s_y0.
    pub s_ye: f64,
}

impl TrailParams {
    /// Trail ratio n/L at lateral slip `s_y` (even in `s_y`). See [`trail_ratio`].
    #[inline]
    pub fn ratio(&self, s_y: f64) -> f64 {
        trail_ratio(s_y, self.n_l0, self.s_y0, self.s_ye)
    }
}

/// Pneumatic-trail ratio n/L at lateral slip `s_y` (§4.2), dimensionless and even in `s_y`.
///
/// The aligning torque is M_z = −L·(n/L)·F_y. Valid for 0 < s_y0 < s_ye.
#[inline]
pub fn trail_ratio(s_y: f64, n_l0: f64, s_y0: f64, s_ye: f64) -> f64 {
    let a = s_y.abs();
    let w = s_y0 / s_ye;
    if a <= s_y0 {
        let z = a / s_y0;
        n_l0 * ((1.0 - w) * (1.0 - z) + w * (1.0 - (3.0 - 2.0 * z) * z * z))
    } else if a > s_ye {
        0.0
    } else {
        let t = (s_ye - a) / (s_ye - s_y0);
        -n_l0 * (1.0 - w) * (a - s_y0) / s_y0 * t * t
    }
}

/// Linear load interpolation of a slip-type parameter (§4.2): Y = Y_N + (Y_2N − Y_N)(q − 1),
/// q = F_z/F_zN (already clamped to ≤ 3.5).
#[inline]
pub fn interpolate_slip(q: f64, y_n: f64, y_2n: f64) -> f64 {
    y_n + (y_2n - y_n) * (q - 1.0)
}

/// Quadratic load interpolation of a force-type parameter (§4.2):
/// Y = q(2Y_N − ½Y_2N − (Y_N − ½Y_2N)q), so Y(0) = 0, Y(1) = Y_N, Y(2) = Y_2N.
#[inline]
pub fn interpolate_force(q: f64, y_n: f64, y_2n: f64) -> f64 {
    q * force_per_q(q, y_n, y_2n)
}

/// A force-type parameter divided by q (§4.2): 2Y_N − ½Y_2N − (Y_N − ½Y_2N)q. Finite at q = 0,
/// where the parameter itself vanishes, so ratios of forces stay defined there.
#[inline]
fn force_per_q(q: f64, y_n: f64, y_2n: f64) -> f64 {
    2.0 * y_n - 0.5 * y_2n - (y_n - 0.5 * y_2n) * q
}

/// Rill's slip normalisation factors (ŝ_x, ŝ_y) for the combined-slip law (§4.1); ŝ_x + ŝ_y = 2.
///
/// Uses the raw (unguarded) dF0, so for a set whose forces share one µ scale the result does not
/// depend on µ, as §4.3 states for the default set (0.98772, 1.01228).
#[inline]
pub const fn slip_normalisation(x: &CurveParams, y: &CurveParams) -> (f64, f64) {
    let rx = x.f_m / x.df0;
    let ry = y.f_m / y.df0;
    let sx = x.s_m / (x.s_m + y.s_m) + rx / (rx + ry);
    (sx, 2.0 - sx)
}

/// A load-proportional TM-Easy set (the §4.3 default form): no load sensitivity.
///
/// Coefficients are per unit load: `df0` in N per unit slip per N of F_z, `f_m` and `f_s` per N of
/// µ·F_z, slips dimensionless and constant. Evaluation is a scaling, no interpolation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TmEasyProportional {
    /// Longitudinal coefficients.
    pub x: CurveParams,
    /// Lateral coefficients.
    pub y: CurveParams,
    /// Trail parameters (load independent).
    pub trail: TrailParams,
}

impl TmEasyProportional {
    /// crashfit's normative default set (§4.3, an **assumption**: Chrono's passenger-car curve
    /// shape, load sensitivity removed, sliding exactly µF_z in every direction).
    pub const DEFAULT: Self = Self {
        x: CurveParams { df0: 18.37, s_m: 0.139, f_m: 1.409, s_s: 0.667, f_s: 1.0 },
        y: CurveParams { df0: 15.98, s_m: 0.149, f_m: 1.201, s_s: 0.965, f_s: 1.0 },
        trail: TrailParams { n_l0: 0.178, s_y0: 0.163, s_ye: 0.965 },
    };
}

impl Default for TmEasyProportional {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// A user-supplied TM-Easy data set (§4.2): each parameter at F_zN and at 2F_zN.
///
/// Forces are in N, slopes in N per unit slip, measured on a road of friction `mu_ref`.
/// **Assumption** (crashfit's choice, undocumented in PC-Crash): on a road of friction µ the
/// forces F_M and F_S scale by µ/µ_ref, while dF0 and the slips do not, as in the default set.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TmEasyTable {
    /// Nominal wheel load F_zN (N), > 0.
    pub fz_nom_n: f64,
    /// Road friction at which the forces were measured (dimensionless), > 0.
    pub mu_ref: f64,
    /// Longitudinal curve at F_zN.
    pub x_n: CurveParams,
    /// Longitudinal curve at 2F_zN.
    pub x_2n: CurveParams,
    /// Lateral curve at F_zN.
    pub y_n: CurveParams,
    /// Lateral curve at 2F_zN.
    pub y_2n: CurveParams,
    /// Trail parameters at F_zN.
    pub trail_n: TrailParams,
    /// Trail parameters at 2F_zN.
    pub trail_2n: TrailParams,
}

impl TmEasyTable {
    /// The table's curves at load ratio `q` = F_z/F_zN (clamped to [0, 3.5]), before µ scaling.
    fn curves_at(&self, q: f64) -> (CurveParams, CurveParams, TrailParams) {
        let q = q.clamp(0.0, MAX_LOAD_RATIO);
        let c = |n: &CurveParams, d: &CurveParams| CurveParams {
            df0: interpolate_force(q, n.df0, d.df0),
            s_m: interpolate_slip(q, n.s_m, d.s_m),
            f_m: interpolate_force(q, n.f_m, d.f_m),
            s_s: interpolate_slip(q, n.s_s, d.s_s),
            f_s: interpolate_force(q, n.f_s, d.f_s),
        };
        let t = TrailParams {
            n_l0: interpolate_slip(q, self.trail_n.n_l0, self.trail_2n.n_l0),
            s_y0: interpolate_slip(q, self.trail_n.s_y0, self.trail_2n.s_y0),
            s_ye: interpolate_slip(q, self.trail_n.s_ye, self.trail_2n.s_ye),
        };
        (c(&self.x_n, &self.x_2n), c(&self.y_n, &self.y_2n), t)
    }
}

/// How a TM-Easy set depends on the wheel load.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum TmEasyLoad {
    /// Forces ∝ µF_z, dF0 ∝ F_z, slips constant (the default; fast path, no interpolation).
    Proportional(TmEasyProportional),
    /// Values at F_zN and 2F_zN, interpolated per §4.2.
    Table(TmEasyTable),
}

/// A complete TM-Easy tyre: curve data plus the geometry used by the aligning torque.
///
/// Deserialised values are not checked; call [`TmEasyParams::validate`] (the constructors do).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TmEasyParams {
    /// Curve data and its load dependence.
    pub load: TmEasyLoad,
    /// Unloaded tyre radius r0 (m), > 0; enters the contact length L = 2√(r0·F_z/c_z).
    pub r0_m: f64,
    /// Vertical tyre stiffness c_z (N/m), > 0.
    pub c_z_n_per_m: f64,
    /// Tyre width B (m), > 0; used only by the optional bore torque (§6.4).
    pub width_m: f64,
    /// Reference slip velocity v_N (m/s), > 0, in the slip denominators w + v_N.
    pub v_n_mps: f64,
}

/// Why a TM-Easy data set was rejected.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("invalid TM-Easy parameter `{name}`: {reason}")]
pub struct TireParamError {
    /// The offending parameter, e.g. `x.s_s` or `r0_m`.
    pub name: String,
    /// What is wrong with it.
    pub reason: String,
}

fn bad(name: &str, reason: String) -> TireParamError {
    TireParamError { name: name.to_string(), reason }
}

fn check_pos(name: &str, v: f64) -> Result<(), TireParamError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(bad(name, format!("must be finite and > 0, got {v}")))
    }
}

fn check_curve(dir: &str, c: &CurveParams, what: &str) -> Result<(), TireParamError> {
    check_pos(&format!("{dir}.df0"), c.df0)?;
    check_pos(&format!("{dir}.s_m"), c.s_m)?;
    check_pos(&format!("{dir}.f_m"), c.f_m)?;
    check_pos(&format!("{dir}.s_s"), c.s_s)?;
    check_pos(&format!("{dir}.f_s"), c.f_s)?;
    if c.s_s <= c.s_m {
        return Err(bad(&format!("{dir}.s_s"), format!("must exceed s_m {what}")));
    }
    Ok(())
}

fn check_trail(t: &TrailParams, what: &str) -> Result<(), TireParamError> {
    if !(t.n_l0.is_finite() && t.n_l0 >= 0.0) {
        return Err(bad("trail.n_l0", format!("must be finite and ≥ 0 {what}")));
    }
    check_pos("trail.s_y0", t.s_y0)?;
    if !(t.s_ye.is_finite() && t.s_ye > t.s_y0) {
        return Err(bad("trail.s_ye", format!("must exceed s_y0 {what}")));
    }
    Ok(())
}

impl TmEasyParams {
    /// The normative default tyre of §4.3 (proportional set, r0 = 0.32 m, c_z = 2.5·10⁵ N/m,
    /// B = 0.225 m, v_N = 0.01 m/s).
    pub const fn default_set() -> Self {
        Self {
            load: TmEasyLoad::Proportional(TmEasyProportional::DEFAULT),
            r0_m: 0.32,
            c_z_n_per_m: 2.5e5,
            width_m: 0.225,
            v_n_mps: V_N_DEFAULT_MPS,
        }
    }

    /// A user-supplied set with values at F_zN and 2F_zN (§4.2) and the default geometry
    /// (r0, c_z, B, v_N of §4.3; the fields are public if they need changing). Rejects sets whose
    /// interpolated parameters leave their valid range anywhere in 0 < F_z ≤ 3.5F_zN.
    pub fn from_table(table: TmEasyTable) -> Result<Self, TireParamError> {
        let p = Self { load: TmEasyLoad::Table(table), ..Self::default_set() };
        p.validate()?;
        Ok(p)
    }

    /// A load-proportional set (coefficients per unit load, see [`TmEasyProportional`]) with the
    /// default geometry.
    pub fn from_proportional(set: TmEasyProportional) -> Result<Self, TireParamError> {
        let p = Self { load: TmEasyLoad::Proportional(set), ..Self::default_set() };
        p.validate()?;
        Ok(p)
    }

    /// Checks every parameter's range. For a table the interpolation is linear (slips) or
    /// q·(linear) (forces), so checking both ends of q ∈ [0, 3.5] covers the whole range.
    pub fn validate(&self) -> Result<(), TireParamError> {
        check_pos("r0_m", self.r0_m)?;
        check_pos("c_z_n_per_m", self.c_z_n_per_m)?;
        check_pos("width_m", self.width_m)?;
        check_pos("v_n_mps", self.v_n_mps)?;
        match &self.load {
            TmEasyLoad::Proportional(p) => {
                check_curve("x", &p.x, "")?;
                check_curve("y", &p.y, "")?;
                check_trail(&p.trail, "")
            }
            TmEasyLoad::Table(t) => {
                check_pos("fz_nom_n", t.fz_nom_n)?;
                check_pos("mu_ref", t.mu_ref)?;
                for q in [0.0, MAX_LOAD_RATIO] {
                    // Forces vanish at q = 0 by construction; check Y/q there instead.
                    let (x, y, tr) = t.curves_at(q);
                    let per_q = |n: f64, d: f64| force_per_q(q, n, d);
                    let what = format!("at F_z = {q}·F_zN");
                    let xq = CurveParams {
                        df0: per_q(t.x_n.df0, t.x_2n.df0),
                        f_m: per_q(t.x_n.f_m, t.x_2n.f_m),
                        f_s: per_q(t.x_n.f_s, t.x_2n.f_s),
                        ..x
                    };
                    let yq = CurveParams {
                        df0: per_q(t.y_n.df0, t.y_2n.df0),
                        f_m: per_q(t.y_n.f_m, t.y_2n.f_m),
                        f_s: per_q(t.y_n.f_s, t.y_2n.f_s),
                        ..y
                    };
                    check_curve("x", &xq, &what)?;
                    check_curve("y", &yq, &what)?;
                    check_trail(&tr, &what)?;
                }
                Ok(())
            }
        }
    }

    /// Resolves the set at wheel load `fz_n` (N, ≥ 0) and road friction `mu` (> 0).
    #[inline]
    pub fn at_load(&self, fz_n: f64, mu: f64) -> TmEasyAtLoad {
        match &self.load {
            TmEasyLoad::Proportional(p) => {
                // The load-independent constants (ŝ, squared slip coefficients, trail reciprocals)
                // are compile-time constants for the default set and computed here otherwise.
                let shape = if *p == TmEasyProportional::DEFAULT { DEFAULT_SHAPE } else { ProportionalShape::new(p) };
                TmEasyAtLoad::proportional(p, &shape, fz_n, mu, self)
            }
            TmEasyLoad::Table(t) => self.at_load_table(t, fz_n, mu),
        }
    }

    fn at_load_table(&self, t: &TmEasyTable, fz_n: f64, mu: f64) -> TmEasyAtLoad {
        let (mut x, mut y, trail) = t.curves_at(fz_n / t.fz_nom_n);
        // ŝ before the µ scaling, which cancels in it (and survives F_z = 0).
        let q = (fz_n / t.fz_nom_n).clamp(0.0, MAX_LOAD_RATIO);
        let per_q = |n: f64, d: f64| force_per_q(q, n, d);
        let (shx, shy) = slip_normalisation(
            &CurveParams { df0: per_q(t.x_n.df0, t.x_2n.df0), f_m: per_q(t.x_n.f_m, t.x_2n.f_m), ..x },
            &CurveParams { df0: per_q(t.y_n.df0, t.y_2n.df0), f_m: per_q(t.y_n.f_m, t.y_2n.f_m), ..y },
        );
        let ms = mu / t.mu_ref;
        for c in [&mut x, &mut y] {
            c.f_m *= ms;
            c.f_s *= ms;
        }
        TmEasyAtLoad::new(x, y, trail, shx, shy, fz_n, self)
    }

    /// Combined-slip force at slips (`s_x`, `s_y`), load `fz_n` (N) and road µ (§4.1), with the
    /// direction fix. Returns (F_x (N), F_y (N), s_N, s_M(φ)). Convenience wrapper around
    /// [`TmEasyParams::at_load`] + [`TmEasyAtLoad::combined`]; resolve once when evaluating often.
    pub fn combined_force(&self, s_x: f64, s_y: f64, fz_n: f64, mu: f64) -> (f64, f64, f64, f64) {
        let c = self.at_load(fz_n, mu).combined(s_x, s_y);
        (c.fx_n, c.fy_n, c.s_n, c.s_m_phi)
    }
}

impl Default for TmEasyParams {
    fn default() -> Self {
        Self::default_set()
    }
}

/// Result of one combined-slip evaluation (§4.1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CombinedForce {
    /// Longitudinal force F_x (N), sign of s_x.
    pub fx_n: f64,
    /// Lateral force F_y (N), sign of s_y.
    pub fy_n: f64,
    /// Force magnitude |F| = F(s_N) (N), ≥ 0.
    pub magnitude_n: f64,
    /// Combined normalised slip s_N ≥ 0.
    pub s_n: f64,
    /// cos φ of the normalised slip direction (1 when s_N = 0). The textbook force direction
    /// (without the direction fix) is (cos φ, sin φ).
    pub cos_phi: f64,
    /// sin φ of the normalised slip direction (0 when s_N = 0).
    pub sin_phi: f64,
    /// Peak slip s_M(φ) along the normalised direction.
    pub s_m_phi: f64,
    /// Full-sliding slip s_S(φ) along the normalised direction.
    pub s_s_phi: f64,
    /// Peak force F_M(φ) (N).
    pub f_m_phi_n: f64,
    /// Sliding force F_S(φ) (N).
    pub f_s_phi_n: f64,
}

/// The load-independent part of a proportional set resolved for the combined-slip law: ŝ, the
/// squared ŝ-scaled coefficients per unit load, and the trail reciprocals. `const` so the
/// default set's values are compile-time constants (no divisions per wheel evaluation).
#[derive(Clone, Copy, Debug, PartialEq)]
struct ProportionalShape {
    s_hat: (f64, f64),
    inv_shat: (f64, f64),
    k_df0: (f64, f64),
    k_sm: (f64, f64),
    k_ss: (f64, f64),
    k_fm: (f64, f64),
    k_fs: (f64, f64),
    trail: TrailConsts,
}

impl ProportionalShape {
    const fn new(p: &TmEasyProportional) -> Self {
        let (sx, sy) = slip_normalisation(&p.x, &p.y);
        let inv_shat = (1.0 / sx, 1.0 / sy);
        Self {
            s_hat: (sx, sy),
            inv_shat,
            k_df0: (sq(p.x.df0 * sx), sq(p.y.df0 * sy)),
            k_sm: (sq(p.x.s_m * inv_shat.0), sq(p.y.s_m * inv_shat.1)),
            k_ss: (sq(p.x.s_s * inv_shat.0), sq(p.y.s_s * inv_shat.1)),
            k_fm: (sq(p.x.f_m), sq(p.y.f_m)),
            k_fs: (sq(p.x.f_s), sq(p.y.f_s)),
            trail: TrailConsts::new(&p.trail),
        }
    }
}

const DEFAULT_SHAPE: ProportionalShape = ProportionalShape::new(&TmEasyProportional::DEFAULT);

#[inline]
const fn sq(v: f64) -> f64 {
    v * v
}

/// Reciprocals of the trail parameters, so [`TmEasyAtLoad::trail_ratio`] needs no division.
#[derive(Clone, Copy, Debug, PartialEq)]
struct TrailConsts {
    /// w = s_y0/s_yE.
    w: f64,
    /// 1/s_y0.
    inv_sy0: f64,
    /// 1/(s_yE − s_y0).
    inv_fall: f64,
}

impl TrailConsts {
    const fn new(t: &TrailParams) -> Self {
        Self { w: t.s_y0 / t.s_ye, inv_sy0: 1.0 / t.s_y0, inv_fall: 1.0 / (t.s_ye - t.s_y0) }
    }
}

/// A TM-Easy set resolved at one wheel load and road µ: absolute curve parameters plus
/// precomputed constants for the combined-slip law. Built by [`TmEasyParams::at_load`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TmEasyAtLoad {
    /// Longitudinal curve at this load and µ (N, N per unit slip).
    pub x: CurveParams,
    /// Lateral curve at this load and µ.
    pub y: CurveParams,
    /// Trail parameters at this load.
    pub trail: TrailParams,
    /// Slip normalisation ŝ_x.
    pub s_hat_x: f64,
    /// Slip normalisation ŝ_y.
    pub s_hat_y: f64,
    /// Wheel load F_z (N).
    pub fz_n: f64,
    /// Reference slip velocity v_N (m/s).
    pub v_n_mps: f64,
    /// 4·r0/c_z (m²/N): L² per unit load, so [`Self::contact_length_m`] takes its root only
    /// when the aligning torque needs it.
    length_sq_per_load: f64,
    /// Tyre width B (m).
    pub width_m: f64,
    // With (a, b) = (s_xN, s_yN) and p = a² + b² = s_N², every combined parameter Y(φ) of §4.1
    // is √((k_x a² + k_y b²)/p): squared, ŝ-scaled coefficients save the cos φ / sin φ divisions.
    pub(crate) k_df0: (f64, f64),
    pub(crate) k_sm: (f64, f64),
    pub(crate) k_ss: (f64, f64),
    pub(crate) k_fm: (f64, f64),
    pub(crate) k_fs: (f64, f64),
    pub(crate) inv_shat: (f64, f64),
    /// F_xS = F_yS: F_S(φ) is this constant (the default set), no square root needed.
    iso_fs: Option<f64>,
    peak_bound_n: f64,
    trail_c: TrailConsts,
    /// s_xS/ŝx ≤ s_yS/ŝy: s_S(φ) grows with φ, so along a brake line (φ falling as the slip
    /// grows) a point in full sliding is followed by full sliding only.
    pub(crate) slide_monotone: bool,
    /// F_xM ≥ F_xS and F_yM ≥ F_yS: between peak and full sliding F_S(φ) ≤ |F| ≤ F_M(φ).
    pub(crate) fall_above_slide: bool,
    /// dF0x·ŝx ≥ dF0y·ŝy, F_xM ≥ F_yM and s_xM/ŝx ≤ s_yM/ŝy (the default set): before the peak,
    /// at fixed s_N, |F| grows as φ falls, so along a brake line g is increasing up to any
    /// point that is still before the peak (see `solve_rolling_speed_warm`).
    pub(crate) rise_monotone: bool,
}

/// Intermediate state of one combined-slip evaluation, shared by the lean magnitude path used
/// inside the brake solve and the full [`CombinedForce`].
#[derive(Clone, Copy, Debug)]
pub(crate) struct Core {
    /// Normalised slips (s_xN, s_yN)/r.
    a: f64,
    b: f64,
    /// a² + b²; s_N = r·√p.
    p: f64,
    /// Scale factor (1 unless the slip is extreme).
    r: f64,
    /// p·s_M(φ)² and p·s_S(φ)².
    qm: f64,
    qs: f64,
    /// r²p² (= p·s_N²), compared with qm and qs.
    rpp: f64,
    /// |F| (N).
    pub(crate) mag: f64,
    /// Unit vector along the raw slip (s_x, s_y): the force direction (direction fix).
    pub(crate) ux: f64,
    pub(crate) uy: f64,
}

impl Core {
    /// s_N ≥ s_M(φ), without roots.
    #[inline]
    pub(crate) fn past_peak(&self) -> bool {
        self.rpp >= self.qm
    }

    /// clamp(s_N/s_S(φ), 0, 1) = clamp(r·p/√qs, 0, 1).
    #[inline]
    pub(crate) fn slip_intensity(&self) -> f64 {
        if self.rpp >= self.qs {
            1.0
        } else {
            (self.r * self.p / self.qs.sqrt()).clamp(0.0, 1.0)
        }
    }
}

impl TmEasyAtLoad {
    fn new(
        x: CurveParams,
        y: CurveParams,
        trail: TrailParams,
        s_hat_x: f64,
        s_hat_y: f64,
        fz_n: f64,
        p: &TmEasyParams,
    ) -> Self {
        let inv_shat = (1.0 / s_hat_x, 1.0 / s_hat_y);
        let k_ss = (sq(x.s_s * inv_shat.0), sq(y.s_s * inv_shat.1));
        Self {
            x,
            y,
            trail,
            s_hat_x,
            s_hat_y,
            fz_n,
            v_n_mps: p.v_n_mps,
            length_sq_per_load: 4.0 * p.r0_m / p.c_z_n_per_m,
            width_m: p.width_m,
            k_df0: (sq(x.df0 * s_hat_x), sq(y.df0 * s_hat_y)),
            k_sm: (sq(x.s_m * inv_shat.0), sq(y.s_m * inv_shat.1)),
            k_ss,
            k_fm: (sq(x.f_m), sq(y.f_m)),
            k_fs: (sq(x.f_s), sq(y.f_s)),
            inv_shat,
            iso_fs: (x.f_s == y.f_s).then_some(x.f_s),
            peak_bound_n: x.f_m.max(y.f_m).max(x.f_s).max(y.f_s),
            trail_c: TrailConsts::new(&trail),
            slide_monotone: k_ss.0 <= k_ss.1,
            fall_above_slide: x.f_m >= x.f_s && y.f_m >= y.f_s,
            rise_monotone: x.df0 * s_hat_x >= y.df0 * s_hat_y
                && x.f_m >= y.f_m
                && x.s_m * inv_shat.0 <= y.s_m * inv_shat.1,
        }
    }

    /// A proportional set at load `fz_n` and road `mu`: [`Self::new`] with the load-independent
    /// constants taken from `shape` instead of recomputed (the same values up to rounding).
    #[inline]
    fn proportional(c: &TmEasyProportional, shape: &ProportionalShape, fz_n: f64, mu: f64, p: &TmEasyParams) -> Self {
        let mf = mu * fz_n;
        let scale = |c: &CurveParams| CurveParams {
            df0: c.df0 * fz_n,
            s_m: c.s_m,
            f_m: c.f_m * mf,
            s_s: c.s_s,
            f_s: c.f_s * mf,
        };
        let (x, y) = (scale(&c.x), scale(&c.y));
        let (fz2, mf2) = (fz_n * fz_n, mf * mf);
        Self {
            x,
            y,
            trail: c.trail,
            s_hat_x: shape.s_hat.0,
            s_hat_y: shape.s_hat.1,
            fz_n,
            v_n_mps: p.v_n_mps,
            length_sq_per_load: 4.0 * p.r0_m / p.c_z_n_per_m,
            width_m: p.width_m,
            k_df0: (shape.k_df0.0 * fz2, shape.k_df0.1 * fz2),
            k_sm: shape.k_sm,
            k_ss: shape.k_ss,
            k_fm: (shape.k_fm.0 * mf2, shape.k_fm.1 * mf2),
            k_fs: (shape.k_fs.0 * mf2, shape.k_fs.1 * mf2),
            inv_shat: shape.inv_shat,
            iso_fs: (c.x.f_s == c.y.f_s).then_some(x.f_s),
            peak_bound_n: x.f_m.max(y.f_m).max(x.f_s).max(y.f_s),
            trail_c: shape.trail,
            slide_monotone: shape.k_ss.0 <= shape.k_ss.1,
            fall_above_slide: c.x.f_m >= c.x.f_s && c.y.f_m >= c.y.f_s,
            rise_monotone: shape.k_df0.0 >= shape.k_df0.1 && c.x.f_m >= c.y.f_m && shape.k_sm.0 <= shape.k_sm.1,
        }
    }

    /// Contact length L = 2√(r0·F_z/c_z) (m).
    #[inline]
    pub fn contact_length_m(&self) -> f64 {
        (self.length_sq_per_load * self.fz_n.max(0.0)).sqrt()
    }

    /// F_S (N) when sliding is isotropic (F_xS = F_yS, as in the default set), else `None`.
    #[inline]
    pub fn isotropic_sliding_n(&self) -> Option<f64> {
        self.iso_fs
    }

    /// Upper bound (N) on |F| over all slips: max(F_xM, F_yM, F_xS, F_yS). The curve never
    /// exceeds max(F_M(φ), F_S(φ)), and those never exceed the larger axis value.
    #[inline]
    pub fn peak_force_bound_n(&self) -> f64 {
        self.peak_bound_n
    }

    #[inline]
    fn mix(k: (f64, f64), a2: f64, b2: f64) -> f64 {
        k.0 * a2 + k.1 * b2
    }

    /// |F| and the force direction at slip (`s_x`, `s_y`); `None` for zero slip.
    ///
    /// The §4.1 curve in squared form: the branch tests compare s_N² with s_M(φ)², s_S(φ)² without
    /// roots, and the rising branch is F_M·kσ/(1 + σ(σ + k − 2)) with σ = s_N/s_M and
    /// k = max(dF0·s_M/F_M, 2) (the slope guard), algebraically the curve of §4.1.
    #[inline]
    pub(crate) fn core(&self, s_x: f64, s_y: f64) -> Option<Core> {
        let mut a = s_x * self.inv_shat.0;
        let mut b = s_y * self.inv_shat.1;
        let (mut ex, mut ey) = (s_x, s_y);
        let size = a.abs() + b.abs(); // NaN propagates, zero only for zero slip
        if size == 0.0 {
            return None;
        }
        let mut r = 1.0;
        if !(1e-60..=1e60).contains(&size) {
            // Extreme slips: normalise the direction first so no square under- or overflows.
            r = size;
            a /= size;
            b /= size;
            ex /= size;
            ey /= size;
        }
        let (a2, b2) = (a * a, b * b);
        let p = a2 + b2;
        // s_N² = r²p and s_Y(φ)² = q_Y/p, so s_N ≥ s_Y(φ) ⟺ r²p² ≥ q_Y: branch tests without roots.
        let rpp = r * r * p * p;
        let qs = Self::mix(self.k_ss, a2, b2);
        let qm = Self::mix(self.k_sm, a2, b2);
        let f_s = || self.iso_fs.unwrap_or_else(|| (Self::mix(self.k_fs, a2, b2) / p).sqrt());
        let e = (ex * ex + ey * ey).sqrt();
        let (mag, inv_e) = if rpp >= qs {
            (f_s(), 1.0 / e) // full sliding: the common case in spins and skids
        } else if rpp <= qm {
            // Rising branch |F| = F_M·kσ/(1 + σ(σ + k − 2)), σ = s_N/s_M = r·p/√q_M, written as
            // num/((1 − σ)² + σk). Unguarded, σk = r√(d·p/m) and F_M·σk = r√d; with the slope
            // guard (k = 2) the numerator is 2σ·F_M.
            let d = Self::mix(self.k_df0, a2, b2);
            let m = Self::mix(self.k_fm, a2, b2);
            let sigma = r * p / qm.sqrt();
            let sk = r * (d * p / m).sqrt();
            let (num, sk) =
                if sk >= 2.0 * sigma { (r * d.sqrt(), sk) } else { (2.0 * sigma * (m / p).sqrt(), 2.0 * sigma) };
            let den = (1.0 - sigma) * (1.0 - sigma) + sk;
            // One division for both |F| = num/den and 1/|e|.
            let q = 1.0 / (den * e);
            (num * e * q, den * q)
        } else {
            // Falling branch; λ = (s_N − s_M)/(s_S − s_M) multiplied through by √p.
            let m = Self::mix(self.k_fm, a2, b2);
            let f_m = (m / p).sqrt();
            let t_m = qm.sqrt();
            let l = (r * p - t_m) / (qs.sqrt() - t_m);
            let f_s = f_s();
            (f_m - (f_m - f_s) * l * l * (3.0 - 2.0 * l), 1.0 / e)
        };
        Some(Core { a, b, p, r, qm, qs, rpp, mag, ux: ex * inv_e, uy: ey * inv_e })
    }

    /// Expands a [`Core`] into the full [`CombinedForce`] (the φ-dependent parameters).
    #[inline]
    pub(crate) fn expand(&self, c: &Core) -> CombinedForce {
        let (a2, b2) = (c.a * c.a, c.b * c.b);
        let sqrt_p = c.p.sqrt();
        CombinedForce {
            fx_n: c.mag * c.ux,
            fy_n: c.mag * c.uy,
            magnitude_n: c.mag,
            s_n: c.r * sqrt_p,
            cos_phi: c.a / sqrt_p,
            sin_phi: c.b / sqrt_p,
            s_m_phi: (c.qm / c.p).sqrt(),
            s_s_phi: (c.qs / c.p).sqrt(),
            f_m_phi_n: (Self::mix(self.k_fm, a2, b2) / c.p).sqrt(),
            f_s_phi_n: self.iso_fs.unwrap_or_else(|| (Self::mix(self.k_fs, a2, b2) / c.p).sqrt()),
        }
    }

    /// Combined-slip force at slips (`s_x`, `s_y`) (§4.1): magnitude from the normalised law,
    /// direction from the raw slip vector (the direction fix), so a sliding wheel opposes its
    /// slip velocity exactly. Zero slip gives zero force (φ = 0 by convention); NaN slips
    /// propagate. Any finite slips are safe (extreme values are rescaled internally).
    #[inline]
    pub fn combined(&self, s_x: f64, s_y: f64) -> CombinedForce {
        match self.core(s_x, s_y) {
            Some(c) => self.expand(&c),
            None => CombinedForce {
                fx_n: 0.0,
                fy_n: 0.0,
                magnitude_n: 0.0,
                s_n: 0.0,
                cos_phi: 1.0,
                sin_phi: 0.0,
                s_m_phi: self.k_sm.0.sqrt(),
                s_s_phi: self.k_ss.0.sqrt(),
                f_m_phi_n: self.x.f_m,
                f_s_phi_n: self.x.f_s,
            },
        }
    }

    /// The textbook combined force without the direction fix: |F|·(cos φ, sin φ) (N). Only for
    /// comparison (physics.md §4.1 explains why crashfit does not use it).
    pub fn combined_textbook(&self, s_x: f64, s_y: f64) -> (f64, f64) {
        let c = self.combined(s_x, s_y);
        (c.magnitude_n * c.cos_phi, c.magnitude_n * c.sin_phi)
    }

    /// Sliding force F_S(φ) (N) for a slip along (`s_x`, `s_y`): µ_dir·F_z of the locked-wheel
    /// Coulomb law (§4.4). Zero slip takes the x direction.
    #[inline]
    pub fn sliding_force_n(&self, s_x: f64, s_y: f64) -> f64 {
        if let Some(f) = self.iso_fs {
            return f;
        }
        let mut a = s_x * self.inv_shat.0;
        let mut b = s_y * self.inv_shat.1;
        let size = a.abs() + b.abs();
        if size == 0.0 {
            return self.x.f_s;
        }
        a /= size;
        b /= size;
        let (a2, b2) = (a * a, b * b);
        (Self::mix(self.k_fs, a2, b2) / (a2 + b2)).sqrt()
    }

    /// Trail ratio n/L at lateral slip `s_y` for this load ([`trail_ratio`] with the
    /// divisions replaced by precomputed reciprocals).
    #[inline]
    pub fn trail_ratio(&self, s_y: f64) -> f64 {
        let TrailParams { n_l0, s_y0, s_ye } = self.trail;
        let TrailConsts { w, inv_sy0, inv_fall } = self.trail_c;
        let a = s_y.abs();
        if a <= s_y0 {
            let z = a * inv_sy0;
            n_l0 * ((1.0 - w) * (1.0 - z) + w * (1.0 - (3.0 - 2.0 * z) * z * z))
        } else if a > s_ye {
            0.0
        } else {
            let t = (s_ye - a) * inv_fall;
            -n_l0 * (1.0 - w) * (a - s_y0) * inv_sy0 * t * t
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_set_normalisation_matches_spec() {
        let (sx, sy) = slip_normalisation(&TmEasyProportional::DEFAULT.x, &TmEasyProportional::DEFAULT.y);
        assert!((sx - 0.98772).abs() < 1e-5 && (sy - 1.01228).abs() < 1e-5);
    }

    #[test]
    fn pure_slip_reduces_to_axis_curve() {
        // Combined at φ = 0 or 90° is the axis curve in raw slip (the ŝ scaling cancels).
        let t = TmEasyParams::default_set().at_load(4000.0, 0.75);
        for s in [-2.0, -0.3, -0.05, 0.001, 0.02, 0.139, 0.5, 3.0] {
            let cx = t.combined(s, 0.0);
            let cy = t.combined(0.0, s);
            assert!((cx.fx_n - t.x.force(s)).abs() < 1e-9 * 4000.0);
            assert!((cy.fy_n - t.y.force(s)).abs() < 1e-9 * 4000.0);
            assert_eq!(cx.fy_n, 0.0);
        }
    }

    /// The squared-form evaluation equals the §4.1 formulas written out with cos φ / sin φ.
    #[test]
    fn squared_form_matches_textbook_formulas() {
        let mut st = 0x2545_F491_4F6C_DD1Du64;
        let mut rnd = || {
            st ^= st << 13;
            st ^= st >> 7;
            st ^= st << 17;
            (st >> 11) as f64 / (1u64 << 53) as f64
        };
        for mu in [0.3, 0.75, 1.2, 1.5] {
            let t = TmEasyParams::default_set().at_load(3000.0, mu);
            for _ in 0..20_000 {
                let mag = 10f64.powf(-4.0 + 7.0 * rnd());
                let ang = std::f64::consts::TAU * rnd();
                let (sx, sy) = (mag * ang.cos(), mag * ang.sin());
                let (a, b) = (sx / t.s_hat_x, sy / t.s_hat_y);
                let sn = a.hypot(b);
                let (c, s) = (a / sn, b / sn);
                let h = |px: f64, py: f64| (px * c).hypot(py * s);
                let want = characteristic_curve(
                    sn,
                    h(t.x.df0 * t.s_hat_x, t.y.df0 * t.s_hat_y),
                    h(t.x.s_m / t.s_hat_x, t.y.s_m / t.s_hat_y),
                    h(t.x.f_m, t.y.f_m),
                    h(t.x.s_s / t.s_hat_x, t.y.s_s / t.s_hat_y),
                    h(t.x.f_s, t.y.f_s),
                );
                let got = t.combined(sx, sy);
                assert!((got.magnitude_n - want).abs() <= 1e-12 * want.max(1.0), "{got:?} vs {want}");
                assert!((got.s_n - sn).abs() <= 1e-12 * sn);
            }
        }
    }

    #[test]
    fn extreme_slips_stay_finite_and_consistent() {
        let t = TmEasyParams::default_set().at_load(3000.0, 0.75);
        for s in [5e-324, 1e-300, 1e-200, 1e-61, 1e-59, 1e59, 1e61, 1e200, 1e300] {
            let c = t.combined(s, -0.5 * s);
            assert!(c.fx_n.is_finite() && c.fy_n.is_finite() && c.s_n.is_finite() && c.s_m_phi.is_finite());
            assert!(c.fx_n >= 0.0 && c.fy_n <= 0.0);
            if s < 1e-50 {
                // Linear regime: |F| = dF0(φ)·s_N.
                let lin = t.combined(1e-12, -0.5e-12);
                let ratio = (c.magnitude_n / c.s_n) / (lin.magnitude_n / lin.s_n);
                assert!(s < 1e-307 || (ratio - 1.0).abs() < 1e-9, "s = {s}: {ratio}");
            } else if s > 1e50 {
                assert!((c.magnitude_n - 0.75 * 3000.0).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn zero_slip_gives_zero_force() {
        let c = TmEasyParams::default_set().at_load(4000.0, 0.75).combined(0.0, 0.0);
        assert_eq!((c.fx_n, c.fy_n, c.s_n), (0.0, 0.0, 0.0));
    }

    #[test]
    fn proportional_table_matches_proportional_set() {
        let d = TmEasyProportional::DEFAULT;
        let fzn = 3000.0;
        let abs = |c: &CurveParams, k: f64| CurveParams {
            df0: c.df0 * fzn * k,
            f_m: c.f_m * fzn * k,
            f_s: c.f_s * fzn * k,
            ..*c
        };
        let table = TmEasyTable {
            fz_nom_n: fzn,
            mu_ref: 1.0,
            x_n: abs(&d.x, 1.0),
            x_2n: abs(&d.x, 2.0),
            y_n: abs(&d.y, 1.0),
            y_2n: abs(&d.y, 2.0),
            trail_n: d.trail,
            trail_2n: d.trail,
        };
        let pt = TmEasyParams::from_table(table).unwrap();
        let pp = TmEasyParams::default_set();
        for fz in [500.0, 3000.0, 7000.0] {
            let a = pt.at_load(fz, 0.8).combined(0.07, -0.12);
            let b = pp.at_load(fz, 0.8).combined(0.07, -0.12);
            assert!((a.fx_n - b.fx_n).abs() < 1e-9 * fz && (a.fy_n - b.fy_n).abs() < 1e-9 * fz);
        }
    }

    #[test]
    fn validation_rejects_bad_sets() {
        let mut p = TmEasyProportional::DEFAULT;
        p.x.s_s = 0.1; // below s_m
        assert!(TmEasyParams::from_proportional(p).is_err());
        let d = TmEasyProportional::DEFAULT;
        let c = |k: f64| CurveParams { df0: 18.0 * k, s_m: 0.14, f_m: 1.4 * k, s_s: 0.7, f_s: k };
        let mut t = TmEasyTable {
            fz_nom_n: 1000.0,
            mu_ref: 1.0,
            x_n: c(1000.0),
            x_2n: c(1900.0),
            y_n: c(1000.0),
            y_2n: c(1900.0),
            trail_n: d.trail,
            trail_2n: d.trail,
        };
        assert!(TmEasyParams::from_table(t).is_ok());
        t.x_2n.f_m = 1.1 * 1400.0; // strongly degressive: F_M turns negative before 3.5F_zN
        assert!(TmEasyParams::from_table(t).is_err());
    }
}
