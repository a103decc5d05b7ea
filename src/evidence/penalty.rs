//! The penalties a fit adds to unphysical evaluations (physics.md §9.2), in percentage points.

use crate::motion::runout::REST_SPEED_MPS;

/// Penalty for a `separating` contact, percentage points: 1000 + 100·|V_n| (V_n in m/s).
pub fn penalty_separating(vn_mps: f64) -> f64 {
    1000.0 + 100.0 * vn_mps.abs()
}

/// Penalty for a `degenerate` or otherwise `invalid` collision, percentage points.
pub const PENALTY_DEGENERATE: f64 = 1000.0;

/// Distance the impulse point may lie outside either outline before it is penalised, m.
pub const POI_OUTSIDE_TOLERANCE_M: f64 = 0.3;

/// Penalty for an impulse point outside a vehicle outline, percentage points.
///
/// `excess_m` is how far the point lies outside the outline, m (≤ 0 inside). Up to
/// [`POI_OUTSIDE_TOLERANCE_M`] it costs nothing; beyond, 200 + 100·(excess_m − 0.3).
pub fn penalty_poi_outside(excess_m: f64) -> f64 {
    if excess_m > POI_OUTSIDE_TOLERANCE_M {
        200.0 + 100.0 * (excess_m - POI_OUTSIDE_TOLERANCE_M)
    } else {
        0.0
    }
}

/// Penalty for a vehicle not at rest by t_max, percentage points: 100·(speed at t_max / post-impact
/// speed), both in m/s. The denominator is floored at the rest speed (0.01 m/s).
pub fn penalty_not_at_rest(speed_at_tmax: f64, post_impact_speed: f64) -> f64 {
    100.0 * speed_at_tmax.abs() / post_impact_speed.abs().max(REST_SPEED_MPS)
}

/// Penalty for a run-out aborted with `invalid_numeric`, percentage points.
pub const PENALTY_INVALID_NUMERIC: f64 = 10_000.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn penalties_follow_section_9_2() {
        assert_eq!(penalty_separating(-2.5), 1250.0);
        assert_eq!(PENALTY_DEGENERATE, 1000.0);
        assert_eq!(penalty_poi_outside(0.25), 0.0);
        assert_eq!(penalty_poi_outside(0.3), 0.0);
        assert!((penalty_poi_outside(0.8) - 250.0).abs() < 1e-9);
        assert!((penalty_not_at_rest(0.5, 10.0) - 5.0).abs() < 1e-12);
        assert!((penalty_not_at_rest(0.5, 0.0) - 5000.0).abs() < 1e-9);
        assert_eq!(PENALTY_INVALID_NUMERIC, 10_000.0);
    }
}
