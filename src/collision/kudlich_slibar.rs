//! Kudlich–Slibar impact (physics.md §2.3, §2.4): full (sticking) impact when the sticking
//! ratio lies inside the friction cone, otherwise sliding on the cone edge against the initial
//! slip, with the slip-reversal clamp.

use super::outcome::{sgn, Impact, Regime, Solution, Warning, Warnings};
use super::CollisionError;

/// Solve a KS impact (V_n > 0) for restitution `e` and friction bound `mu` (both validated).
pub(crate) fn solve(imp: &Impact, e: f64, mu: f64) -> Result<Solution, CollisionError> {
    let s = imp.sticking();
    let (s_n, s_t) = (imp.n.dot(&s), imp.t.dot(&s));
    let mut warnings = Warnings::empty();
    if s_n > 0.0 && s_t.abs() <= mu * s_n {
        return Ok(Solution { j: (1.0 + e) * s, regime: Regime::Full, warnings });
    }
    // Friction opposes the initial slip V_t (not the sticking impulse's sign, §2.6).
    let dir = if imp.v_t.abs() < imp.slip_eps() { sgn(s_t) } else { sgn(imp.v_t) };
    let j = imp.ratio_impulse(e, mu * dir)?;
    let vp_t = imp.t.dot(&imp.post_v(j));
    if vp_t * imp.v_t < 0.0 {
        let j = imp.stick_tangent_impulse(e);
        let (j_n, j_t) = (imp.n.dot(&j), imp.t.dot(&j));
        if j_n.is_nan() || j_n <= 0.0 {
            return Err(CollisionError::Degenerate { what: "clamped J_n", value: j_n });
        }
        if j_t.abs() > mu * j_n {
            warnings.insert(Warning::ClampExceedsMu);
        }
        return Ok(Solution { j, regime: Regime::SlidingClamped, warnings });
    }
    Ok(Solution { j, regime: Regime::Sliding, warnings })
}

/// Test-only: the sliding branch with a forced signed ratio µ_s (no clamp, no checks).
#[cfg(test)]
pub(crate) fn sliding_forced(imp: &Impact, e: f64, mu_s: f64) -> Solution {
    Solution { j: imp.ratio_impulse(e, mu_s).expect("den > 0"), regime: Regime::Sliding, warnings: Warnings::empty() }
}

/// Test-only: the known-wrong rule of §2.6, µ_s = µ·sgn(µ_req) with µ_req = (t̂·MV)/(n̂·MV)
/// (the sign of the sticking solution), no clamp, no checks. This is the rule that gives
/// witness W's µ_s = +0.5; there n̂·MV < 0, so sgn(t̂·MV) alone would equal sgn(V_t).
#[cfg(test)]
pub(crate) fn sliding_sticking_sign_rule(imp: &Impact, e: f64, mu: f64) -> Solution {
    let s = imp.sticking();
    sliding_forced(imp, e, mu * sgn(imp.t.dot(&s)) * sgn(imp.n.dot(&s)))
}
