//! Brach planar impact mechanics (physics.md §2.3): V_n′ = −eV_n with a prescribed ratio
//! µ_B = J_t/J_n, given signed or as a fraction of the critical ratio µ0.

use super::outcome::{BrachRatio, Impact, Regime, Solution, Warning, Warnings};
use super::CollisionError;

/// Solve a Brach impact (V_n > 0) for restitution `e` and ratio `ratio` (both validated).
pub(crate) fn solve(imp: &Impact, e: f64, ratio: BrachRatio) -> Result<Solution, CollisionError> {
    let (mu_b, regime) = match ratio {
        BrachRatio::Signed(mu) => (mu, Regime::Sliding),
        BrachRatio::FractionOfCritical(f) => {
            let mu0 = match imp.critical_ratio(e) {
                Some(mu0) => mu0,
                None if f == 0.0 => 0.0,
                None => {
                    return Err(CollisionError::Degenerate {
                        what: "(1+e) W_tt V_n - W_tn V_t",
                        value: (1.0 + e) * imp.w_tt * imp.v_n - imp.w_nt * imp.v_t,
                    })
                }
            };
            let regime = if f == 1.0 { Regime::Full } else { Regime::Sliding };
            (f * mu0, regime)
        }
    };
    let j = imp.ratio_impulse(e, mu_b)?;
    let mut warnings = Warnings::empty();
    let eps = imp.slip_eps();
    if mu_b != 0.0 && imp.v_t.abs() >= eps && mu_b * imp.v_t < 0.0 {
        warnings.insert(Warning::MuSignOpposesSlip);
    }
    let vp_t = imp.t.dot(&imp.post_v(j));
    if vp_t * imp.v_t < 0.0 && vp_t.abs() > eps {
        warnings.insert(Warning::SlipReversal);
    }
    Ok(Solution { j, regime, warnings })
}
