//! Brake-factor semantics (physics.md §5.1–§5.3) and the TM-Easy per-wheel force.
//!
//! * b ≥ 0.999: locked, regularised Coulomb friction opposite the contact velocity (§4.4).
//! * b < 0.999: the wheel rolls at the speed w that makes TM-Easy deliver the requested braking
//!   force F_req = b·µ·F_z·|ramp(v_x)| (§5.2). If no w ∈ [0, |v_x|] delivers it, the wheel locks.
//!
//! There is no wheel-spin state: w is solved quasi-statically at every call.

use super::tmeasy::{Core, TmEasyAtLoad, TmEasyLoad, TmEasyParams};
use super::{WheelForce, WheelInput};

/// Brake factor at or above which a wheel is locked (§5.1).
pub const LOCK_BRAKE_FACTOR: f64 = 0.999;

/// Regularisation speed ε (m/s) of the locked-wheel Coulomb law and of the stability cap (§4.4).
pub const COULOMB_EPS_MPS: f64 = 0.01;

/// Speed v_ramp (m/s) over which brake and drag forces ramp in, replacing sgn(v_x) (§5.3).
pub const V_RAMP_MPS: f64 = 0.05;

/// Number of scan intervals between free rolling and lock in the brake solve (§5.2).
pub const SCAN_STEPS: u32 = 64;

/// |v_x| (m/s) at and below which the aligning torque is zero (§4.2).
pub const MZ_FADE_LOW_MPS: f64 = 0.5;

/// |v_x| (m/s) at and above which the aligning torque is fully applied (§4.2).
pub const MZ_FADE_HIGH_MPS: f64 = 1.0;

/// Root-finder iteration cap; the refinement needs far fewer, this only bounds stalls.
const MAX_REFINE_ITERS: u32 = 100;

/// Sign ramp clamp(v_x/v_ramp, −1, 1) (§5.3), used in place of sgn(v_x) by brake forces.
#[inline]
pub fn ramp(v_x_mps: f64) -> f64 {
    (v_x_mps / V_RAMP_MPS).clamp(-1.0, 1.0)
}

/// Braking force requested by brake factor `b` (§5.2): F_req = b·µ·F_z·|ramp(v_x)| (N, ≥ 0).
#[inline]
pub fn brake_request_n(brake_factor: f64, friction: f64, fz_n: f64, v_x_mps: f64) -> f64 {
    brake_factor.max(0.0) * friction * fz_n * ramp(v_x_mps).abs()
}

/// Regularised Coulomb force (N) of a locked wheel (§4.4): −F_slide·v/max(|v|, ε), exactly
/// opposite the contact velocity (`v_x`, `v_y`) and zero at standstill.
#[inline]
pub fn coulomb_force(v_x_mps: f64, v_y_mps: f64, f_slide_n: f64) -> (f64, f64) {
    let v = (v_x_mps * v_x_mps + v_y_mps * v_y_mps).sqrt();
    let k = f_slide_n / v.max(COULOMB_EPS_MPS);
    (-k * v_x_mps, -k * v_y_mps)
}

/// Stability cap on a rolling wheel's lateral force (§4.4): |F_y| ≤ µF_z|v_y|/ε, the Coulomb
/// slope, so a 1 ms explicit step stays stable at very low speed.
#[inline]
pub fn stability_cap(fy_n: f64, friction: f64, fz_n: f64, v_y_mps: f64) -> f64 {
    let cap = friction * fz_n * v_y_mps.abs() / COULOMB_EPS_MPS;
    clamp_nan_safe(fy_n, cap)
}

/// clamp(x, −limit, limit) that neither panics on a NaN or negative limit (as `f64::clamp` does) nor
/// turns a NaN `x` into a number (as `max`/`min` do): NaN must reach the integrator's guard.
#[inline]
pub(crate) fn clamp_nan_safe(x: f64, limit: f64) -> f64 {
    if x > limit {
        limit
    } else if x < -limit {
        -limit
    } else {
        x
    }
}

/// Aligning-torque fade factor in [0, 1] (§4.2): 0 at |v_x| ≤ 0.5 m/s, 1 at ≥ 1.0 m/s, linear between.
#[inline]
pub fn aligning_fade(v_x_mps: f64) -> f64 {
    ((v_x_mps.abs() - MZ_FADE_LOW_MPS) / (MZ_FADE_HIGH_MPS - MZ_FADE_LOW_MPS)).clamp(0.0, 1.0)
}

/// The output of a locked wheel: the regularised Coulomb force of [`coulomb_force`] with sliding
/// force `f_slide_n` (N, µ_dir·F_z), M_z = 0, `locked`/`past_peak` set and intensity 1.
#[inline]
pub fn locked_wheel(v_x_mps: f64, v_y_mps: f64, f_slide_n: f64) -> WheelForce {
    let (fx_n, fy_n) = coulomb_force(v_x_mps, v_y_mps, f_slide_n);
    WheelForce { fx_n, fy_n, mz_nm: 0.0, locked: true, past_peak: true, slip_intensity: 1.0, rolling_ratio: 0.0 }
}

/// A rolling wheel's solved state (§5.2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RollingSolution {
    /// Rolling speed w = r_D·|Ω| (m/s), in [0, |v_x|].
    pub w_mps: f64,
    /// Longitudinal slip at w.
    pub s_x: f64,
    /// Lateral slip at w.
    pub s_y: f64,
    /// Longitudinal TM-Easy force at (s_x, s_y) (N).
    pub fx_n: f64,
    /// Lateral TM-Easy force at (s_x, s_y) (N), before the stability cap.
    pub fy_n: f64,
    /// s_N ≥ s_M(φ) at the solution (the §7 mark rule).
    pub past_peak: bool,
    /// clamp(s_N/s_S(φ), 0, 1) at the solution.
    pub slip_intensity: f64,
    /// Number of combined-slip evaluations spent (for cost accounting).
    pub evaluations: u32,
}

/// The brake solve's one-dimensional problem, parametrised by u = |s_x| = (|v_x| − w)/(w + v_N).
///
/// u is monotone in w (u = 0 at free rolling, |v_x|/v_N when locked), so brackets and roots map
/// one to one. In u both slips are affine, s_x = −sgn(v_x)·u and s_y = c·(1 + u) with
/// c = −v_y/(|v_x| + v_N), and g(u) is close to linear before the peak, so regula falsi
/// converges in two or three steps where it would need more in w.
struct BrakeLine<'a> {
    tm: &'a TmEasyAtLoad,
    speed: f64,
    sgn: f64,
    c: f64,
    f_req: f64,
}

impl BrakeLine<'_> {
    #[inline]
    fn slips(&self, u: f64) -> (f64, f64) {
        (-self.sgn * u, self.c * (1.0 + u))
    }

    /// f(u) = g(u) − F_req and the evaluation behind it (g = braking force delivered).
    #[inline]
    fn f(&self, u: f64) -> (f64, Option<Core>) {
        let (s_x, s_y) = self.slips(u);
        let core = self.tm.core(s_x, s_y);
        let g = core.map_or(0.0, |c| -self.sgn * c.mag * c.ux);
        (g - self.f_req, core)
    }

    /// u at scan point j: w_j = |v_x|(1 − j/64).
    #[inline]
    fn u_at(&self, j: u32) -> f64 {
        let w = self.speed * (1.0 - f64::from(j) / f64::from(SCAN_STEPS));
        (self.speed - w) / (w + self.tm.v_n_mps)
    }

    /// The root in u of g = F_S·d/√(d² + v_y²) = F_req (isotropic full sliding), if F_S > F_req.
    #[inline]
    fn sliding_root(&self, v_y: f64) -> Option<f64> {
        let f_s = self.tm.isotropic_sliding_n()?;
        if f_s <= self.f_req {
            return None;
        }
        let d = self.f_req * v_y.abs() / (f_s * f_s - self.f_req * self.f_req).sqrt();
        let w = self.speed - d;
        Some(d / (w + self.tm.v_n_mps))
    }

    /// s_N ≤ s_M(φ) at u (before the peak), the branch test of [`TmEasyAtLoad::core`].
    #[inline]
    fn before_peak(&self, u: f64) -> bool {
        let (s_x, s_y) = self.slips(u);
        let (a, b) = (s_x * self.tm.inv_shat.0, s_y * self.tm.inv_shat.1);
        let (a2, b2) = (a * a, b * b);
        let p = a2 + b2;
        p * p <= self.tm.k_sm.0 * a2 + self.tm.k_sm.1 * b2
    }

    /// s_N ≥ s_S(φ) at u (full sliding), the branch test of [`TmEasyAtLoad::core`].
    #[inline]
    fn slides(&self, u: f64) -> bool {
        let (s_x, s_y) = self.slips(u);
        let (a, b) = (s_x * self.tm.inv_shat.0, s_y * self.tm.inv_shat.1);
        let (a2, b2) = (a * a, b * b);
        let p = a2 + b2;
        p * p >= self.tm.k_ss.0 * a2 + self.tm.k_ss.1 * b2
    }

    fn solution(&self, u: f64, core: Option<Core>, evaluations: u32) -> RollingSolution {
        let (s_x, s_y) = self.slips(u);
        let w = (self.speed - u * self.tm.v_n_mps) / (1.0 + u);
        let (fx_n, fy_n, past_peak, slip_intensity) = match core {
            Some(c) => (c.mag * c.ux, c.mag * c.uy, c.past_peak(), c.slip_intensity()),
            None => (0.0, 0.0, false, 0.0),
        };
        // Rounding can put w an ulp outside [0, |v_x|]; clamp without panicking on NaN.
        let w = if w < 0.0 {
            0.0
        } else if w > self.speed {
            self.speed
        } else {
            w
        };
        RollingSolution { w_mps: w, s_x, s_y, fx_n, fy_n, past_peak, slip_intensity, evaluations }
    }
}

/// Relative margin of the cheap grid-point bounds: a bound decides a scan point only when it
/// clears F_req by this much, far above the rounding of either side, so it never disagrees with
/// an exact evaluation.
const BOUND_MARGIN: f64 = 1e-9;

/// What the cheap bounds say about g at one scan point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Side {
    /// g < F_req for certain.
    Below,
    /// g ≥ F_req for certain.
    Above,
    /// Too close to call: evaluate.
    Unknown,
}

/// One scan point w_j = |v_x|(1 − j/64) in the division-free form of the bounds: with
/// d = |v_x| − w and v_T = w + v_N the slips are (d, v_y)/v_T, so every branch test and bound is
/// a polynomial comparison in d, v_y and v_T.
struct GridPoint {
    /// d_j = |v_x| − w_j.
    d: f64,
    /// v_T = w_j + v_N.
    vt: f64,
}

/// Per-solve constants of the grid bounds.
struct GridBounds {
    /// (v_y/ŝy)², the lateral part of (s_N·v_T)².
    b2: f64,
    /// v_y².
    vy2: f64,
    /// F_req².
    fr2: f64,
    /// F_S² when sliding is isotropic, else NaN (every bound that uses it then fails).
    fs2: f64,
}

impl GridBounds {
    /// Classifies g(w_j) against F_req without roots or divisions. Uses, at fixed direction φ:
    /// full sliding |F| = F_S; between peak and sliding F_S ≤ |F| ≤ F_M(φ) (when
    /// `fall_above_slide`); before the peak |F| ≤ F_M(φ), |F| ≤ dF0(φ)·s_N with the slope guard,
    /// and |F| ≥ F_M(φ)·s_N/s_M(φ) (the rising branch is concave). g = |F|·d/√(d² + v_y²).
    #[inline]
    fn classify(&self, tm: &TmEasyAtLoad, pt: &GridPoint) -> (Side, bool) {
        let a = pt.d * tm.inv_shat.0;
        let a2 = a * a;
        let p = a2 + self.b2;
        let vt2 = pt.vt * pt.vt;
        let qs = tm.k_ss.0 * a2 + tm.k_ss.1 * self.b2;
        let qm = tm.k_sm.0 * a2 + tm.k_sm.1 * self.b2;
        let pp = p * p;
        let d2 = pt.d * pt.d;
        // F_req²·|e|²·v_T²: g² ≥ F_req² ⟺ |F|²·d² ≥ this.
        let rhs = self.fr2 * (d2 + self.vy2);
        let (hi, lo) = (rhs * (1.0 + BOUND_MARGIN), rhs * (1.0 - BOUND_MARGIN));
        let sliding = pp >= qs * vt2;
        if sliding {
            // |F|² = F_S² exactly (NaN when not isotropic: every comparison fails → Unknown).
            let g2 = self.fs2 * d2;
            let side = if g2 > hi {
                Side::Above
            } else if g2 < lo {
                Side::Below
            } else {
                Side::Unknown
            };
            return (side, true);
        }
        let m = tm.k_fm.0 * a2 + tm.k_fm.1 * self.b2;
        if pp > qm * vt2 {
            // Between peak and full sliding.
            if !tm.fall_above_slide {
                return (Side::Unknown, false);
            }
            if m * d2 < lo * p {
                return (Side::Below, false);
            }
            if self.fs2 * d2 > hi {
                return (Side::Above, false);
            }
            return (Side::Unknown, false);
        }
        // Rising branch: F_M(φ)² = m/p, s_N² = p/v_T², s_M(φ)² = q_M/p, dF0(φ)² = d0/p.
        if m * d2 < lo * p {
            return (Side::Below, false);
        }
        let d0 = tm.k_df0.0 * a2 + tm.k_df0.1 * self.b2;
        let lo_t = lo * vt2;
        // dF0_eff² s_N² = max(d0, 4m·p/q_M)/v_T².
        if d0 * d2 < lo_t && 4.0 * m * p * d2 < lo_t * qm {
            return (Side::Below, false);
        }
        // Chord: |F|² ≥ F_M²σ² = (m/p)·p²/(q_M v_T²).
        if m * p * d2 > hi * vt2 * qm {
            return (Side::Above, false);
        }
        (Side::Unknown, false)
    }
}

/// Where the scan put the first crossing.
enum Crossing {
    /// No scan point delivers F_req: the wheel locks.
    Lock,
    /// A scan point delivered F_req within tolerance: the solution.
    Root(RollingSolution),
    /// The first crossing lies in [u_{j−1}, u_j]; f at either end if it was evaluated.
    /// `sliding_hi`: the bound test found u_j in full sliding.
    Bracket { j: u32, fa: Option<f64>, fb: Option<f64>, sliding_hi: bool },
}

/// Solves the quasi-static rolling speed w for braking request `f_req_n` (N) (§5.2).
///
/// Same as [`solve_rolling_speed_warm`] without a hint.
pub fn solve_rolling_speed(tm: &TmEasyAtLoad, v_x_mps: f64, v_y_mps: f64, f_req_n: f64) -> Option<RollingSolution> {
    solve_rolling_speed_warm(tm, v_x_mps, v_y_mps, f_req_n, f64::NAN)
}

/// Solves the quasi-static rolling speed w for braking request `f_req_n` (N) (§5.2), starting
/// the root search from `hint`, a previous solution's w/|v_x| (NaN or out of [0, 1]: none).
///
/// Scans w_j = |v_x|(1 − j/64) from free rolling towards lock for the first j with
/// g(w_j) ≥ F_req, where g = −sgn(v_x)·F_x is the braking force delivered, then finds a root in
/// [w_j, w_{j−1}] with |g − F_req| < 1e-6·F_z. Returns `None` when no w delivers F_req (the
/// wheel locks). `f_req_n` ≤ 0 gives free rolling, w = |v_x|. The hint only picks where the
/// root search in the bracket starts: the bracket, and so the lock decision, is the plain
/// scan's whatever the hint.
///
/// Economies that do not change the bracket the plain scan picks (unit tests check this
/// against the plain scan with bisection, with and without hints):
/// * Scan points are first classified by division-free bounds on g (see `GridBounds`); only
///   points the bounds cannot decide are evaluated. With d = |v_x| − w, g ≤ F_max·d/√(d² + v_y²),
///   F_max = [`TmEasyAtLoad::peak_force_bound_n`], so the scan starts past the points where that
///   bound is below F_req.
/// * With isotropic sliding and s_S(φ) growing with φ, once a scan point slides fully all later
///   ones do (s_N grows and φ falls along the scan), where g = F_S·d/√(d² + v_y²) crosses F_req
///   at a closed-form d*: the scan jumps to one point before d*, and a root in full sliding is
///   taken in closed form.
/// * In the bracket the search is a secant iteration from the hint (or from the bracket ends),
///   kept inside the bracket, with Anderson–Björck regula falsi and bisection as safeguards, in
///   the variable u = |s_x| instead of w.
pub fn solve_rolling_speed_warm(
    tm: &TmEasyAtLoad,
    v_x_mps: f64,
    v_y_mps: f64,
    f_req_n: f64,
    hint: f64,
) -> Option<RollingSolution> {
    let speed = v_x_mps.abs();
    let sgn = if v_x_mps < 0.0 { -1.0 } else { 1.0 };
    let line = BrakeLine { tm, speed, sgn, c: -v_y_mps / (speed + tm.v_n_mps), f_req: f_req_n };
    if f_req_n.is_nan() || f_req_n <= 0.0 {
        let (_, core) = line.f(0.0);
        return Some(line.solution(0.0, core, 1));
    }
    let tol = 1e-6 * tm.fz_n;
    // Margin so the skip test can never discard a point the plain scan would accept.
    let cap = tm.peak_force_bound_n() * (1.0 + 1e-9);
    if f_req_n > cap {
        return None;
    }
    let mut evaluations = 0;
    // Warm start before the peak: find the root from the hint first, then prove the scan's
    // bracket from the evaluated points (g is increasing there).
    let hint_u = if (0.0..=1.0).contains(&hint) {
        let w = hint * speed;
        (speed - w) / (w + tm.v_n_mps)
    } else {
        f64::NAN
    };
    if tm.rise_monotone && hint_u > 0.0 && line.before_peak(hint_u) {
        if let Some(sol) = warm_before_peak(&line, tol, v_y_mps, hint_u, &mut evaluations) {
            return Some(sol);
        }
    }
    let crossing = scan(&line, tol, v_y_mps, cap, &mut evaluations);
    let (j, fa, fb, sliding_hi) = match crossing {
        Crossing::Lock => return None,
        Crossing::Root(sol) => return Some(sol),
        Crossing::Bracket { j, fa, fb, sliding_hi } => (j, fa, fb, sliding_hi),
    };
    let a = if j == 1 { 0.0 } else { line.u_at(j - 1) };
    let b = line.u_at(j);
    // First point: the closed-form root of full sliding when it lies in the bracket and slides
    // (then g = F_req there up to rounding), else the hint if it lies inside the bracket.
    let mut start = None;
    if sliding_hi {
        if let Some(u) = line.sliding_root(v_y_mps) {
            if u > a && u < b && line.slides(u) {
                start = Some(u);
            }
        }
    }
    if start.is_none() && hint_u > a && hint_u < b {
        start = Some(hint_u);
    }
    let mut sol = refine(&line, tol, (a, fa), (b, fb), start);
    sol.evaluations += evaluations;
    Some(sol)
}

/// The warm start before the peak (sets with `rise_monotone`).
///
/// Why it is the §5.2 solution: along a brake line u ↦ (−sgn·u, c(1 + u)) the normalised slip
/// s_N grows and its direction φ falls towards x. For a `rise_monotone` set s_M(φ) does not grow
/// as φ falls, so s_N/s_M(φ) grows: a point before the peak has only points before the peak
/// below it. There, at fixed s_N, the curve F = s/((1 − σ)²/dF0 + s/F_M) grows with dF0(φ) and
/// F_M(φ) and as s_M(φ) shrinks (σ ≤ 1), all of which happen as φ falls, and it grows with s_N;
/// the direction factor u/|s| grows too. So g is increasing on [0, x] for any x before the peak,
/// and an evaluated x decides every scan point below it (f(x) < 0) or between it and a scan
/// point still before the peak (f(x) ≥ 0).
///
/// Secant steps start at the hint (anchored at free rolling, g = 0) and aim half a tolerance to
/// the other side of the first evaluation, so the points evaluated usually straddle the root
/// and prove both ends of its scan interval for free. Returns `None` (and the caller scans)
/// when an iterate passes the peak, the search does not converge in a few steps, or an end
/// cannot be proved.
fn warm_before_peak(
    line: &BrakeLine<'_>,
    tol: f64,
    v_y: f64,
    hint_u: f64,
    evaluations: &mut u32,
) -> Option<RollingSolution> {
    const MAX_WARM_EVALS: u32 = 4;
    let u_lock = line.u_at(SCAN_STEPS);
    // Largest evaluated u with f < 0 and smallest with f ≥ 0 (all before the peak).
    let (mut below, mut above) = (0.0f64, f64::INFINITY);
    let (mut xp, mut fp) = (0.0, -line.f_req);
    let mut x = hint_u;
    // The f value the secant aims at: 0 for the first step, then half a tolerance on the far
    // side of the hint's f.
    let mut target = 0.0;
    for k in 0..MAX_WARM_EVALS {
        let (f, core) = line.f(x);
        *evaluations += 1;
        let core = core?;
        if core.past_peak() {
            return None;
        }
        if f < 0.0 {
            below = below.max(x);
        } else {
            above = above.min(x);
        }
        if f.abs() < tol {
            let sol = line.solution(x, Some(core), *evaluations);
            return prove_bracket(line, x, below, above, v_y, evaluations).then_some(sol);
        }
        if k == 0 {
            target = if f < 0.0 { 0.5 * tol } else { -0.5 * tol };
        }
        let mut next = x - (f - target) * (x - xp) / (f - fp);
        let (lo, hi) = (below, above.min(u_lock));
        if !(next > lo && next < hi) {
            if !above.is_finite() {
                return None;
            }
            next = 0.5 * (lo + hi);
        }
        (xp, fp) = (x, f);
        x = next;
    }
    None
}

/// Proves that the scan interval (u_{j−1}, u_j] holding the root `u` is the first crossing:
/// g(u_{j−1}) < F_req and g(u_j) ≥ F_req, and, by monotonicity below `u` (before the peak),
/// g < F_req at every earlier scan point. `below`/`above` are evaluated points with f < 0 / f ≥ 0
/// (before the peak); scan points they do not decide go to the bounds, then to an evaluation.
fn prove_bracket(line: &BrakeLine<'_>, u: f64, below: f64, above: f64, v_y: f64, evaluations: &mut u32) -> bool {
    let speed = line.speed;
    let n = f64::from(SCAN_STEPS);
    // w = (|v_x| − u·v_N)/(1 + u), j = ⌈64·(|v_x| − w)/|v_x|⌉, then fixed up against u_at.
    let w = (speed - u * line.tm.v_n_mps) / (1.0 + u);
    let x = n * (speed - w) / speed;
    let mut j = (x as u32).clamp(1, SCAN_STEPS);
    while j < SCAN_STEPS && line.u_at(j) < u {
        j += 1;
    }
    while j > 1 && line.u_at(j - 1) >= u {
        j -= 1;
    }
    let (u_lo, u_hi) = (if j == 1 { 0.0 } else { line.u_at(j - 1) }, line.u_at(j));
    if !(u_lo < u && u <= u_hi) {
        return false;
    }
    let fr2 = line.f_req * line.f_req;
    let bounds = GridBounds {
        b2: {
            let b = v_y * line.tm.inv_shat.1;
            b * b
        },
        vy2: v_y * v_y,
        fr2,
        fs2: line.tm.isotropic_sliding_n().map_or(f64::NAN, |f| f * f),
    };
    let grid = |j: u32| {
        let w = speed * (1.0 - f64::from(j) / n);
        GridPoint { d: speed - w, vt: w + line.tm.v_n_mps }
    };
    // Lower end: u_lo < u and u is before the peak, so g is increasing on [0, u_lo].
    let lower_ok = j == 1 || u_lo <= below || bounds.classify(line.tm, &grid(j - 1)).0 == Side::Below || {
        *evaluations += 1;
        line.f(u_lo).0 < 0.0
    };
    if !lower_ok {
        return false;
    }
    // Upper end: g(u_hi) ≥ g(above) ≥ F_req when u_hi is still before the peak.
    above <= u_hi && line.before_peak(u_hi) || bounds.classify(line.tm, &grid(j)).0 == Side::Above || {
        *evaluations += 1;
        line.f(u_hi).0 >= 0.0
    }
}

/// The §5.2 scan: the first j with g(w_j) ≥ F_req, deciding points by bounds where they can.
fn scan(line: &BrakeLine<'_>, tol: f64, v_y: f64, cap: f64, evaluations: &mut u32) -> Crossing {
    let tm = line.tm;
    let speed = line.speed;
    let f_req = line.f_req;
    let n = f64::from(SCAN_STEPS);
    let fr2 = f_req * f_req;
    let vy2 = v_y * v_y;
    let iso = tm.isotropic_sliding_n();
    let jump = iso.is_some() && tm.slide_monotone;
    let bounds = GridBounds {
        b2: {
            let b = v_y * tm.inv_shat.1;
            b * b
        },
        vy2,
        fr2,
        fs2: iso.map_or(f64::NAN, |f| f * f),
    };
    // Skip while cap·d/√(d² + v_y²) < F_req, i.e. d² (cap² − F_req²) < F_req² v_y². Points more
    // than one step below that d are skipped wholesale (a whole step of margin); the first
    // remaining one is tested below.
    let skip_lhs = cap * cap - fr2;
    let mut j = 1u32;
    if fr2 * vy2 * n * n > 4.0 * skip_lhs * speed * speed {
        let x = n * f_req * v_y.abs() / (skip_lhs.sqrt() * speed);
        if x > n + 1.0 {
            return Crossing::Lock;
        }
        j = (x as u32).max(1);
    }
    // f at the previous point when it was evaluated (g = 0 exactly at free rolling, j = 0).
    let mut prev_f = if j == 1 { Some(-f_req) } else { None };
    let mut jumped = false;
    while j <= SCAN_STEPS {
        let w = speed * (1.0 - f64::from(j) / n);
        let pt = GridPoint { d: speed - w, vt: w + tm.v_n_mps };
        let side = if pt.d * pt.d * skip_lhs < fr2 * vy2 { (Side::Below, false) } else { bounds.classify(tm, &pt) };
        let (mut side, sliding) = side;
        if let (true, false, true, Some(f_s)) = (sliding, jumped, side == Side::Below, iso.filter(|_| jump)) {
            // Full sliding from here on: g_k = F_S·d_k/√(d_k² + v_y²) is increasing, and
            // g_k ≥ F_req ⟺ d_k ≥ d* = F_req|v_y|/√(F_S² − F_req²).
            jumped = true;
            if f_s < f_req * (1.0 - BOUND_MARGIN) {
                return Crossing::Lock;
            }
            if f_s > f_req * (1.0 + BOUND_MARGIN) {
                let j_star = n * f_req * v_y.abs() / ((f_s * f_s - fr2).sqrt() * speed);
                // One point of margin before d*: rounding can only move the crossing by ulps.
                // (⌈j*⌉ by hand: `ceil` is a libm call on baseline x86-64.)
                if j_star > n + 1.0 {
                    return Crossing::Lock;
                }
                let floor = f64::from(j_star as u32);
                let target = if floor < j_star { floor } else { floor - 1.0 };
                if target > f64::from(j) {
                    j = target as u32;
                    prev_f = None;
                    continue;
                }
            }
        }
        let mut value = None;
        if side == Side::Unknown {
            let u = line.u_at(j);
            let (f, core) = line.f(u);
            *evaluations += 1;
            if f >= 0.0 && f < tol {
                return Crossing::Root(line.solution(u, core, *evaluations));
            }
            side = if f >= 0.0 { Side::Above } else { Side::Below };
            value = Some(f);
        }
        if side == Side::Above {
            return Crossing::Bracket { j, fa: prev_f, fb: value, sliding_hi: sliding };
        }
        prev_f = value;
        j += 1;
    }
    Crossing::Lock
}

/// Root of f on the bracket (a, b) of the scan, f(a) < 0 ≤ f(b), with f at the ends where known;
/// `start` is the first point to try (else the bracket end or regula falsi point).
///
/// A secant iteration kept strictly inside the shrinking bracket (its first step anchored at a
/// known bracket end, or at free rolling, where g = 0). A step that would leave the bracket takes
/// the Anderson–Björck point when both end values are known, else bisects, and so does every
/// fourth step if the last four did not halve the bracket, so the search cannot stall.
fn refine(
    line: &BrakeLine<'_>,
    tol: f64,
    (mut a, mut fa): (f64, Option<f64>),
    (mut b, mut fb): (f64, Option<f64>),
    start: Option<f64>,
) -> RollingSolution {
    let mut evaluations = 0;
    let mut x = match (start, fa, fb) {
        (Some(u), _, _) => u,
        (None, Some(fa), Some(fb)) => regula_falsi(a, fa, b, fb),
        (None, _, _) => b,
    };
    let (mut xp, mut fp) = match (fb, fa) {
        (Some(fb), _) if x != b => (b, fb),
        (_, Some(fa)) => (a, fa),
        _ => (0.0, -line.f_req),
    };
    let mut checkpoint = b - a;
    loop {
        let (fx, core) = line.f(x);
        evaluations += 1;
        if fx.abs() < tol || evaluations >= MAX_REFINE_ITERS {
            return line.solution(x, core, evaluations);
        }
        // Anderson–Björck: the end that stays has its value scaled by m = 1 − f(x)/f(replaced
        // end), or ½ if m ≤ 0, so regula falsi steps cannot stall on one side.
        if fx >= 0.0 {
            if let (Some(fa_v), Some(fb_v)) = (fa.as_mut(), fb) {
                let m = 1.0 - fx / fb_v;
                *fa_v *= if m > 0.0 { m } else { 0.5 };
            }
            b = x;
            fb = Some(fx);
        } else {
            if let (Some(fa_v), Some(fb_v)) = (fa, fb.as_mut()) {
                let m = 1.0 - fx / fa_v;
                *fb_v *= if m > 0.0 { m } else { 0.5 };
            }
            a = x;
            fa = Some(fx);
        }
        if (b - a).abs() <= 4.0 * f64::EPSILON * a.abs().max(b.abs()) {
            return line.solution(x, core, evaluations);
        }
        let mut bisect = false;
        if evaluations % 4 == 0 {
            bisect = b - a > 0.5 * checkpoint;
            checkpoint = b - a;
        }
        let mut next = x - fx * (x - xp) / (fx - fp);
        if bisect || !(next > a && next < b) {
            next = match (fa, fb) {
                (Some(fa), Some(fb)) if !bisect => regula_falsi(a, fa, b, fb),
                _ => 0.5 * (a + b),
            };
        }
        (xp, fp) = (x, fx);
        x = next;
    }
}

/// The regula falsi point of (a, fa), (b, fb); the midpoint if rounding puts it on an end.
#[inline]
fn regula_falsi(a: f64, fa: f64, b: f64, fb: f64) -> f64 {
    let c = (a * fb - b * fa) / (fb - fa);
    if c > a.min(b) && c < a.max(b) {
        c
    } else {
        0.5 * (a + b)
    }
}

/// Sliding force µ_dir·F_z (N) of a locked TM-Easy wheel with contact velocity (`v_x`, `v_y`).
#[inline]
fn tmeasy_sliding_force(p: &TmEasyParams, fz: f64, mu: f64, v_x: f64, v_y: f64) -> f64 {
    match &p.load {
        // Isotropic sliding (the default set): F_S(φ) = F_S, no direction needed.
        TmEasyLoad::Proportional(c) if c.x.f_s == c.y.f_s => c.x.f_s * mu * fz,
        _ => p.at_load(fz, mu).sliding_force_n(-v_x, -v_y),
    }
}

/// TM-Easy wheel force with brake factor semantics (§4.4, §5.1–§5.2). See [`super::TireModel::wheel_force`].
pub fn tmeasy_wheel_force(p: &TmEasyParams, input: &WheelInput) -> WheelForce {
    let WheelInput { v_x_mps: v_x, v_y_mps: v_y, fz_n: fz, friction: mu, brake_factor: b, rolling_hint } = *input;
    if b.is_nan() {
        return WheelForce::NAN;
    }
    if fz <= 0.0 || mu <= 0.0 {
        return WheelForce::unloaded(b >= LOCK_BRAKE_FACTOR);
    }
    if b >= LOCK_BRAKE_FACTOR {
        return locked_wheel(v_x, v_y, tmeasy_sliding_force(p, fz, mu, v_x, v_y));
    }
    let tm = p.at_load(fz, mu);
    let f_req = brake_request_n(b, mu, fz, v_x);
    let Some(sol) = solve_rolling_speed_warm(&tm, v_x, v_y, f_req, rolling_hint) else {
        return locked_wheel(v_x, v_y, tm.sliding_force_n(-v_x, -v_y));
    };
    let fy = stability_cap(sol.fy_n, mu, fz, v_y);
    let fade = aligning_fade(v_x);
    let mz = if fade > 0.0 { -tm.contact_length_m() * tm.trail_ratio(sol.s_y) * fy * fade } else { 0.0 };
    WheelForce {
        fx_n: sol.fx_n,
        fy_n: fy,
        mz_nm: mz,
        locked: false,
        past_peak: sol.past_peak,
        slip_intensity: sol.slip_intensity,
        // NaN at standstill (0/0), where no rolling speed is defined.
        rolling_ratio: sol.w_mps / v_x.abs(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tire::tmeasy::CombinedForce;

    /// Slips and combined force of a wheel rolling at speed `w`, straight from the §5.2 definitions.
    fn eval_at(tm: &TmEasyAtLoad, speed: f64, sgn: f64, v_y: f64, w: f64) -> (f64, f64, CombinedForce) {
        let inv = 1.0 / (w + tm.v_n_mps);
        let s_x = -sgn * (speed - w) * inv;
        let s_y = -v_y * inv;
        (s_x, s_y, tm.combined(s_x, s_y))
    }

    /// The plain §5.2 scan (every point evaluated) followed by bisection: the reference the fast
    /// solver must agree with.
    fn reference(tm: &TmEasyAtLoad, v_x: f64, v_y: f64, f_req: f64) -> Option<(u32, f64)> {
        let speed = v_x.abs();
        let sgn = if v_x < 0.0 { -1.0 } else { 1.0 };
        let g = |w: f64| -sgn * eval_at(tm, speed, sgn, v_y, w).2.fx_n;
        if f_req <= 0.0 {
            return Some((0, speed));
        }
        for j in 0..=SCAN_STEPS {
            let w = speed * (1.0 - f64::from(j) / 64.0);
            if g(w) >= f_req {
                if j == 0 {
                    return Some((0, w));
                }
                let (mut lo, mut hi) = (w, speed * (1.0 - f64::from(j - 1) / 64.0));
                let mut m = lo;
                for _ in 0..60 {
                    m = 0.5 * (lo + hi);
                    let gm = g(m);
                    if (gm - f_req).abs() < 1e-6 * tm.fz_n {
                        break;
                    }
                    if gm >= f_req {
                        lo = m;
                    } else {
                        hi = m;
                    }
                }
                if (g(w) - f_req).abs() < 1e-6 * tm.fz_n {
                    m = w;
                }
                return Some((j, m));
            }
        }
        None
    }

    /// Deterministic pseudo-random numbers in [0, 1) (xorshift64) for the solver sweeps.
    fn xorshift_uniform(seed: u64) -> impl FnMut() -> f64 {
        let mut s = seed;
        move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// A travel speed, m/s: creep (< 0.1) one time in five, otherwise up to 40.
    fn random_speed(rnd: &mut impl FnMut() -> f64) -> f64 {
        if rnd() < 0.2 {
            0.1 * rnd()
        } else {
            40.0 * rnd()
        }
    }

    /// Road friction, wheel load (N) and brake level, near-lock requests included.
    fn random_road_load_brake(rnd: &mut impl FnMut() -> f64) -> (f64, f64, f64) {
        let mu = 0.1 + 1.4 * rnd();
        let fz = 100.0 + 9000.0 * rnd();
        let b = [0.01, 0.05, 0.25, 0.5, 0.9, 0.998, 0.999 * rnd()][(rnd() * 7.0) as usize];
        (mu, fz, b)
    }

    #[test]
    fn fast_solver_matches_plain_scan_and_bisection() {
        let p = TmEasyParams::default_set();
        // Deterministic pseudo-random sweep (xorshift), including spins and near-lock requests.
        let mut rnd = xorshift_uniform(0x9E37_79B9_7F4A_7C15);
        let (mut rolled, mut locked) = (0, 0);
        for _ in 0..100_000 {
            // All travel directions (spins included), speeds from creep to 40 m/s.
            let ang = std::f64::consts::TAU * rnd();
            let speed = random_speed(&mut rnd);
            let (v_x, v_y) = (speed * ang.cos(), speed * ang.sin());
            let (mu, fz, b) = random_road_load_brake(&mut rnd);
            let tm = p.at_load(fz, mu);
            let f_req = brake_request_n(b, mu, fz, v_x);
            let fast = solve_rolling_speed(&tm, v_x, v_y, f_req);
            let slow = reference(&tm, v_x, v_y, f_req);
            match (fast, slow) {
                (None, None) => locked += 1,
                (Some(f), Some((j, _))) => {
                    rolled += 1;
                    // Same bracket: w within one scan interval of the reference root.
                    let width = v_x.abs() / 64.0;
                    if j > 0 {
                        let lo = v_x.abs() * (1.0 - f64::from(j) / 64.0);
                        assert!(f.w_mps >= lo - 1e-12 && f.w_mps <= lo + width + 1e-12, "bracket j={j}");
                    }
                    let g = -v_x.signum() * f.fx_n;
                    assert!(f_req <= 0.0 || (g - f_req).abs() < 1e-6 * fz, "tolerance");
                }
                (f, r) => panic!("lock decision differs: fast {f:?}, reference {r:?}, v=({v_x},{v_y}) b={b}"),
            }
        }
        assert!(rolled > 10_000 && locked > 10_000, "{rolled} rolled, {locked} locked");
    }

    /// The warm-started solve against the cold one and the plain scan: same lock decision, the
    /// same §5.2 bracket, |g − F_req| within tolerance, and the same root up to the tolerance
    /// band (g stays within tolerance of F_req everywhere between the two roots, so they are one
    /// root of the band, not two crossings). Hints are good, stale, far off, NaN, 0, 1 and out
    /// of range; tyre sets are the default, a non-default proportional set with anisotropic
    /// sliding, and a user table.
    #[test]
    fn warm_start_matches_cold_solve() {
        use crate::tire::tmeasy::{CurveParams, TmEasyProportional, TmEasyTable};
        let mut aniso = TmEasyProportional::DEFAULT;
        aniso.y.f_s = 0.92;
        aniso.x.s_s = 0.9;
        let c = |df0, s_m, f_m, s_s, f_s| CurveParams { df0, s_m, f_m, s_s, f_s };
        let table = TmEasyTable {
            fz_nom_n: 3000.0,
            mu_ref: 1.0,
            x_n: c(18374.1, 0.139, 4227.0, 0.667, 3000.0),
            x_2n: c(38933.8, 0.150, 7850.0, 0.700, 5600.0),
            y_n: c(15980.0, 0.149, 3603.0, 0.965, 2900.0),
            y_2n: c(29000.0, 0.160, 6700.0, 1.000, 5500.0),
            trail_n: TmEasyProportional::DEFAULT.trail,
            trail_2n: TmEasyProportional::DEFAULT.trail,
        };
        let sets = [
            TmEasyParams::default_set(),
            TmEasyParams::from_proportional(aniso).unwrap(),
            TmEasyParams::from_table(table).unwrap(),
        ];
        let mut rnd = xorshift_uniform(0x2545_F491_4F6C_DD1D);
        let (mut rolled, mut locked, mut hinted) = (0u32, 0u32, 0u32);
        let (mut warm_evals, mut cold_evals) = (0u64, 0u64);
        for i in 0..120_000 {
            let p = &sets[if i % 4 == 3 { 1 + (i / 4) % 2 } else { 0 }];
            let ang = std::f64::consts::TAU * rnd();
            let speed = random_speed(&mut rnd);
            // Mostly small slip angles (rolling), some spins.
            let ang = if rnd() < 0.5 { 0.3 * (ang - std::f64::consts::PI) / std::f64::consts::PI } else { ang };
            let (v_x, v_y) = (speed * ang.cos(), speed * ang.sin());
            let (mu, fz, b) = random_road_load_brake(&mut rnd);
            let tm = p.at_load(fz, mu);
            let f_req = brake_request_n(b, mu, fz, v_x);
            let cold = solve_rolling_speed(&tm, v_x, v_y, f_req);
            let exact = cold.map_or(0.0, |c| c.w_mps / v_x.abs());
            let hint = match (rnd() * 9.0) as u32 {
                0 => f64::NAN,
                1 => 0.0,
                2 => 1.0,
                3 => rnd(),
                4 => exact,
                5 => exact * (1.0 + 2e-3 * (rnd() - 0.5)),
                6 => exact + 0.05 * (rnd() - 0.5),
                7 => [-0.5, 1.5, f64::INFINITY, f64::NEG_INFINITY][(rnd() * 4.0) as usize],
                _ => (exact + 1e-4 * (rnd() - 0.5)).clamp(0.0, 1.0),
            };
            let warm = solve_rolling_speed_warm(&tm, v_x, v_y, f_req, hint);
            let slow = reference(&tm, v_x, v_y, f_req);
            let what = format!("v=({v_x},{v_y}) fz={fz} mu={mu} b={b} hint={hint} set={i}");
            match (warm, cold, slow) {
                (None, None, None) => locked += 1,
                (Some(w), Some(c), Some((j, _))) => {
                    rolled += 1;
                    warm_evals += u64::from(w.evaluations);
                    cold_evals += u64::from(c.evaluations);
                    hinted += u32::from(hint.is_finite());
                    let speed = v_x.abs();
                    let sgn = if v_x < 0.0 { -1.0 } else { 1.0 };
                    let tol = 1e-6 * fz;
                    let g = |w: f64| -sgn * eval_at(&tm, speed, sgn, v_y, w).2.fx_n;
                    assert!(f_req <= 0.0 || (-sgn * w.fx_n - f_req).abs() < tol, "tolerance: {what}");
                    if j > 0 {
                        // The plain scan's bracket [w_j, w_{j−1}].
                        let lo = speed * (1.0 - f64::from(j) / 64.0);
                        let hi = speed * (1.0 - f64::from(j - 1) / 64.0);
                        assert!(w.w_mps >= lo - 1e-12 && w.w_mps <= hi + 1e-12, "bracket j={j}: {w:?} {what}");
                        // One root of the tolerance band: g within tolerance all the way between.
                        for k in 1..8 {
                            let m = w.w_mps + (c.w_mps - w.w_mps) * f64::from(k) / 8.0;
                            let gm = g(m);
                            assert!((gm - f_req).abs() < tol * (1.0 + 1e-6), "band at {m}: {gm} {w:?} {c:?} {what}");
                        }
                    } else {
                        assert_eq!(w.w_mps, c.w_mps, "free rolling: {what}");
                    }
                }
                (w, c, r) => panic!("lock decision differs: warm {w:?}, cold {c:?}, reference {r:?}, {what}"),
            }
        }
        assert!(rolled > 30_000 && locked > 10_000 && hinted > 20_000, "{rolled} rolled, {locked} locked");
        // The hints must pay: fewer evaluations than the cold solve on average.
        assert!(warm_evals < cold_evals, "warm {warm_evals} vs cold {cold_evals} evaluations");
    }

    #[test]
    fn low_brake_factor_costs_a_handful_of_evaluations() {
        let tm = TmEasyParams::default_set().at_load(3340.0, 0.75);
        let f_req = brake_request_n(0.01, 0.75, 3340.0, 10.0);
        let sol = solve_rolling_speed(&tm, 10.0, -1.0, f_req).unwrap();
        assert!(sol.evaluations <= 8, "{} evaluations", sol.evaluations);
    }

    #[test]
    fn ramp_and_fade() {
        assert_eq!(ramp(0.025), 0.5);
        assert_eq!(ramp(-3.0), -1.0);
        assert_eq!(aligning_fade(0.75), 0.5);
        assert_eq!(aligning_fade(-2.0), 1.0);
        assert_eq!(aligning_fade(0.3), 0.0);
    }
}
