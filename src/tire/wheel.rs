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

/// The output of a locked wheel sliding with force magnitude `f_slide_n` (N) at |v| ≫ ε.
#[inline]
pub fn locked_wheel(v_x_mps: f64, v_y_mps: f64, f_slide_n: f64) -> WheelForce {
    let (fx_n, fy_n) = coulomb_force(v_x_mps, v_y_mps, f_slide_n);
    WheelForce { fx_n, fy_n, mz_nm: 0.0, locked: true, past_peak: true, slip_intensity: 1.0 }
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

/// Solves the quasi-static rolling speed w for braking request `f_req_n` (N) (§5.2).
///
/// Scans w_j = |v_x|(1 − j/64) from free rolling towards lock for the first j with
/// g(w_j) ≥ F_req, where g = −sgn(v_x)·F_x is the braking force delivered, then refines in
/// [w_j, w_{j−1}] until |g − F_req| < 1e-6·F_z. Returns `None` when no w delivers F_req (the
/// wheel locks). `f_req_n` ≤ 0 gives free rolling, w = |v_x|.
///
/// Economies that do not change the bracket the plain scan picks (a unit test checks this
/// against the plain scan with bisection):
/// * With d = |v_x| − w, the direction fix gives g = |F|·d/√(d² + v_y²) ≤ F_max·d/√(d² + v_y²),
///   F_max = [`TmEasyAtLoad::peak_force_bound_n`], so points where that bound is below F_req
///   are not evaluated.
/// * Once s_N exceeds every s_S(φ), all later points slide fully (s_N grows along the scan). With
///   isotropic sliding (F_xS = F_yS, the default set), g = F_S·d/√(d² + v_y²) there, which is
///   increasing in d and crosses F_req at a closed-form d*, so the scan jumps to one point
///   before d* (or reports the lock when d* > |v_x|).
/// * The refinement is the Anderson–Björck variant of regula falsi (deterministic, bracketed,
///   superlinear) in the variable u = |s_x| instead of bisection in w.
pub fn solve_rolling_speed(tm: &TmEasyAtLoad, v_x_mps: f64, v_y_mps: f64, f_req_n: f64) -> Option<RollingSolution> {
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
    let n = f64::from(SCAN_STEPS);
    let (fr2, vy2) = (f_req_n * f_req_n, v_y_mps * v_y_mps);
    // Skip while cap·d/√(d² + v_y²) < F_req (squared form, no root).
    let skip_lhs = cap * cap - fr2;
    // Full sliding from s_N² ≥ S² on: with s_x = d/(w + v_N), s_y = v_y/(w + v_N), that is
    // d²/ŝx² + v_y²/ŝy² ≥ S²(w + v_N)², S = max(s_xS/ŝx, s_yS/ŝy) (+ margin).
    let sliding = tm.isotropic_sliding_n().map(|f_s| {
        let s_max = (tm.x.s_s / tm.s_hat_x).max(tm.y.s_s / tm.s_hat_y) * (1.0 + 1e-9);
        (f_s, s_max * s_max, 1.0 / (tm.s_hat_x * tm.s_hat_x), vy2 / (tm.s_hat_y * tm.s_hat_y))
    });
    let mut jumped = false;
    let mut evaluations = 0;
    // g = 0 exactly at free rolling (j = 0, u = 0), so j = 0 never qualifies.
    let mut prev: Option<(f64, f64)> = Some((0.0, -f_req_n));
    let mut j = 1;
    while j <= SCAN_STEPS {
        let d = speed * f64::from(j) / n;
        if d * d * skip_lhs < fr2 * vy2 {
            prev = None;
            j += 1;
            continue;
        }
        if let (false, Some((f_s, s2, ix2, vy2n))) = (jumped, sliding) {
            let vt = speed - d + tm.v_n_mps;
            if d * d * ix2 + vy2n >= s2 * vt * vt {
                jumped = true;
                // g_j = F_S·d_j/√(d_j² + v_y²) ≥ F_req ⟺ d_j ≥ d* = F_req|v_y|/√(F_S² − F_req²).
                let j_star = if f_s > f_req_n {
                    (n * f_req_n * v_y_mps.abs() / (f_s * f_s - fr2).sqrt() / speed).ceil()
                } else {
                    f64::INFINITY
                };
                // One point of margin before j*: rounding can only move the crossing by ulps.
                let target = j_star - 1.0;
                if target > n {
                    return None;
                }
                if target > f64::from(j) {
                    j = target as u32;
                    prev = None;
                    continue;
                }
            }
        }
        let u = line.u_at(j);
        let (f, core) = line.f(u);
        evaluations += 1;
        if f >= 0.0 {
            if f < tol {
                return Some(line.solution(u, core, evaluations));
            }
            let (ub, fb) = prev.unwrap_or_else(|| {
                // The previous scan point was skipped: evaluate it for the bracket.
                evaluations += 1;
                let ub = line.u_at(j - 1);
                (ub, line.f(ub).0)
            });
            let mut sol = refine(&line, tol, (u, f), (ub, fb));
            sol.evaluations += evaluations;
            return Some(sol);
        }
        prev = Some((u, f));
        j += 1;
    }
    None
}

/// Anderson–Björck refinement of f(u) on a bracket with f(a) ≥ 0 > f(b).
fn refine(line: &BrakeLine<'_>, tol: f64, (mut a, mut fa): (f64, f64), (mut b, mut fb): (f64, f64)) -> RollingSolution {
    let mut evaluations = 0;
    loop {
        let mut c = (a * fb - b * fa) / (fb - fa);
        if !(c > a.min(b) && c < a.max(b)) {
            c = 0.5 * (a + b); // rounding put the secant root on an end: bisect instead
        }
        let (fc, core) = line.f(c);
        evaluations += 1;
        let collapsed = (b - a).abs() <= 4.0 * f64::EPSILON * a.abs().max(b.abs());
        if fc.abs() < tol || collapsed || evaluations >= MAX_REFINE_ITERS {
            return line.solution(c, core, evaluations);
        }
        // The end that stays has its value scaled by m = 1 − f(c)/f(replaced end), or ½ if
        // m ≤ 0, so it cannot stall as plain regula falsi does.
        if fc >= 0.0 {
            let m = 1.0 - fc / fa;
            fb *= if m > 0.0 { m } else { 0.5 };
            a = c;
            fa = fc;
        } else {
            let m = 1.0 - fc / fb;
            fa *= if m > 0.0 { m } else { 0.5 };
            b = c;
            fb = fc;
        }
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
    let WheelInput { v_x_mps: v_x, v_y_mps: v_y, fz_n: fz, friction: mu, brake_factor: b } = *input;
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
    let Some(sol) = solve_rolling_speed(&tm, v_x, v_y, f_req) else {
        return locked_wheel(v_x, v_y, tm.sliding_force_n(-v_x, -v_y));
    };
    let fy = stability_cap(sol.fy_n, mu, fz, v_y);
    let fade = aligning_fade(v_x);
    let mz = if fade > 0.0 { -tm.contact_length_m * tm.trail_ratio(sol.s_y) * fy * fade } else { 0.0 };
    WheelForce {
        fx_n: sol.fx_n,
        fy_n: fy,
        mz_nm: mz,
        locked: false,
        past_peak: sol.past_peak,
        slip_intensity: sol.slip_intensity,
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

    #[test]
    fn fast_solver_matches_plain_scan_and_bisection() {
        let p = TmEasyParams::default_set();
        // Deterministic pseudo-random sweep (xorshift), including spins and near-lock requests.
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut rnd = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let (mut rolled, mut locked) = (0, 0);
        for _ in 0..100_000 {
            // All travel directions (spins included), speeds from creep to 40 m/s.
            let ang = std::f64::consts::TAU * rnd();
            let speed = if rnd() < 0.2 { 0.1 * rnd() } else { 40.0 * rnd() };
            let (v_x, v_y) = (speed * ang.cos(), speed * ang.sin());
            let mu = 0.1 + 1.4 * rnd();
            let fz = 100.0 + 9000.0 * rnd();
            let b = [0.01, 0.05, 0.25, 0.5, 0.9, 0.998, 0.999 * rnd()][(rnd() * 7.0) as usize];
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
