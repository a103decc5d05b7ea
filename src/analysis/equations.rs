//! The paper's equations (1)–(5) as pure SI functions (physics.md §8).
//!
//! The index runs backward in time as in the paper: a segment starts at i and ends at i−1, so
//! "start" quantities carry the subscript i and "end" quantities i−1.

use crate::units::G;

/// Eq. (1), the CRASH effective friction of one tyre: µ_tire = µ0·√(sin²α + (f_long/µ0)²·cos²α).
///
/// `mu0` is the road friction, `slip_angle_rad` the tyre's slip angle α and `f_long` its braking
/// level (0 free rolling … µ0 locked; the caller keeps it in [0, µ0]). A locked tyre gives µ0 at
/// any slip angle; a free-rolling tyre gives µ0·|sin α|.
pub fn crash_tire_friction(mu0: f64, slip_angle_rad: f64, f_long: f64) -> f64 {
    let (s, c) = slip_angle_rad.sin_cos();
    let ratio = f_long / mu0;
    mu0 * (s * s + ratio * ratio * c * c).sqrt()
}

/// Eq. (1)'s vehicle value: the static-load-weighted mean Σ W_k µ_k / Σ W_k.
///
/// `tires` holds (W_k, µ_k) pairs, loads in N. Returns 0 for zero total load.
pub fn load_weighted_friction(tires: &[(f64, f64)]) -> f64 {
    let total: f64 = tires.iter().map(|(w, _)| w).sum();
    if total > 0.0 {
        tires.iter().map(|(w, mu)| w * mu).sum::<f64>() / total
    } else {
        0.0
    }
}

/// Eq. (2), the speed at a segment's start: v_i = √(v_{i−1}² + 2µgΔd) (rotation neglected).
pub fn segment_start_speed(end_speed_mps: f64, friction: f64, distance_m: f64) -> f64 {
    (end_speed_mps * end_speed_mps + 2.0 * friction * G * distance_m).sqrt()
}

/// Eq. (2) chained backwards over consecutive segments given in travel order as
/// (µ, Δd_cg) pairs: returns each segment's start speed, in the same order, from the speed at the
/// end of the last segment.
pub fn chain_start_speeds(end_speed_mps: f64, segments: &[(f64, f64)]) -> Vec<f64> {
    let mut speeds = vec![0.0; segments.len()];
    let mut v = end_speed_mps;
    for (k, &(mu, d)) in segments.iter().enumerate().rev() {
        v = segment_start_speed(v, mu, d);
        speeds[k] = v;
    }
    speeds
}

/// One tyre's part of Eq. (3): its travel over the segment, its (static) load and its friction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TireTravel {
    /// Distance Δd_k the tyre travelled, m.
    pub distance_m: f64,
    /// Load W_k, N (the paper uses the static load).
    pub load_n: f64,
    /// Friction µ_k of the tyre (Eq. 1, or the road µ for a locked wheel).
    pub friction: f64,
}

/// Mass properties and the two ends of a segment, SI.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SegmentMotion {
    /// Mass m, kg.
    pub mass_kg: f64,
    /// Yaw inertia I, kg·m².
    pub yaw_inertia_kgm2: f64,
    /// CG speed at the segment's start v_i, m/s.
    pub start_speed_mps: f64,
    /// Yaw rate at the start ω_i, rad/s.
    pub start_yaw_rate_rps: f64,
    /// CG speed at the end v_{i−1}, m/s.
    pub end_speed_mps: f64,
    /// Yaw rate at the end ω_{i−1}, rad/s.
    pub end_yaw_rate_rps: f64,
}

/// Both sides of Eq. (3) and the friction they imply.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnergyBalance {
    /// Right-hand side Σ_k µ_k W_k Δd_k, J: the work the tyres do.
    pub tire_work_j: f64,
    /// Σ_k W_k Δd_k, N·m: the load-weighted tyre travel, friction left out.
    pub weighted_tire_travel_nm: f64,
    /// ½m(v_i² − v_{i−1}²), J.
    pub translational_change_j: f64,
    /// ½I(ω_i² − ω_{i−1}²), J.
    pub rotational_change_j: f64,
    /// Left-hand side: the kinetic energy lost over the segment, J.
    pub kinetic_energy_change_j: f64,
    /// The friction µ_eff = ΔKE / Σ_k W_k Δd_k that would balance Eq. (3); 0 when no tyre moved.
    pub implied_friction: f64,
}

/// Eq. (3): the kinetic energy lost over a segment against the tyre work.
pub fn energy_balance(motion: &SegmentMotion, tires: &[TireTravel]) -> EnergyBalance {
    let tire_work_j = tires.iter().map(|t| t.friction * t.load_n * t.distance_m).sum();
    let weighted: f64 = tires.iter().map(|t| t.load_n * t.distance_m).sum();
    let translational = 0.5 * motion.mass_kg * (motion.start_speed_mps.powi(2) - motion.end_speed_mps.powi(2));
    let rotational = rotational_change_j(motion);
    let ke = translational + rotational;
    EnergyBalance {
        tire_work_j,
        weighted_tire_travel_nm: weighted,
        translational_change_j: translational,
        rotational_change_j: rotational,
        kinetic_energy_change_j: ke,
        implied_friction: if weighted > 0.0 { ke / weighted } else { 0.0 },
    }
}

fn rotational_change_j(motion: &SegmentMotion) -> f64 {
    0.5 * motion.yaw_inertia_kgm2 * (motion.start_yaw_rate_rps.powi(2) - motion.end_yaw_rate_rps.powi(2))
}

/// Eq. (3) solved for the start speed: v_i = √(v_{i−1}² + (2/m)(Σ µ_k W_k Δd_k − ½I(ω_i² − ω_{i−1}²))).
///
/// `motion.start_speed_mps` is ignored. `None` when the tyre work is smaller than the rotational
/// energy lost, so that no real speed balances the segment (the inputs are inconsistent).
pub fn energy_balance_start_speed(motion: &SegmentMotion, tires: &[TireTravel]) -> Option<f64> {
    let work: f64 = tires.iter().map(|t| t.friction * t.load_n * t.distance_m).sum();
    let v_sq = motion.end_speed_mps.powi(2) + 2.0 / motion.mass_kg * (work - rotational_change_j(motion));
    (v_sq >= 0.0).then(|| v_sq.sqrt())
}

/// Eq. (4), the drag factor f = (v_i² − v_{i−1}²)/(2gΔd_cg); 0 for a zero CG distance.
pub fn drag_factor_from_speeds(start_speed_mps: f64, end_speed_mps: f64, cg_distance_m: f64) -> f64 {
    if cg_distance_m > 0.0 {
        (start_speed_mps.powi(2) - end_speed_mps.powi(2)) / (2.0 * G * cg_distance_m)
    } else {
        0.0
    }
}

/// The two terms of Eq. (5).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DragFactorTerms {
    /// Σ_k W_k Δd_k / (W Δd_cg): how much farther the (load-weighted) tyres travelled than the CG.
    pub tire_distance_ratio: f64,
    /// First term, Σ_k µ_k W_k Δd_k / (W Δd_cg): above µ whenever the tyres out-travel the CG.
    pub tire_distance_term: f64,
    /// Second term, I(ω_i² − ω_{i−1}²)/(2mgΔd_cg): what the rotational energy takes away.
    pub rotational_term: f64,
    /// f = first term − second term.
    pub drag_factor: f64,
}

/// Eq. (5): the drag factor from the tyre travel and the rotational energy, W = m·g.
///
/// Equal to Eq. (4) exactly when Eq. (3) balances. All terms are 0 for a zero CG distance.
pub fn drag_factor_terms(motion: &SegmentMotion, cg_distance_m: f64, tires: &[TireTravel]) -> DragFactorTerms {
    let w = motion.mass_kg * G;
    if cg_distance_m <= 0.0 {
        return DragFactorTerms {
            tire_distance_ratio: 0.0,
            tire_distance_term: 0.0,
            rotational_term: 0.0,
            drag_factor: 0.0,
        };
    }
    let weighted: f64 = tires.iter().map(|t| t.load_n * t.distance_m).sum();
    let work: f64 = tires.iter().map(|t| t.friction * t.load_n * t.distance_m).sum();
    let ratio = weighted / (w * cg_distance_m);
    let first = work / (w * cg_distance_m);
    let second = rotational_change_j(motion) / (w * cg_distance_m);
    DragFactorTerms {
        tire_distance_ratio: ratio,
        tire_distance_term: first,
        rotational_term: second,
        drag_factor: first - second,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locked_tyre_gives_road_friction_at_any_slip_angle() {
        for alpha in [0.0, 0.3, 1.2, std::f64::consts::FRAC_PI_2] {
            assert!((crash_tire_friction(0.75, alpha, 0.75) - 0.75).abs() < 1e-12);
        }
        // Free rolling: µ0·|sin α|.
        assert!((crash_tire_friction(0.8, 0.5, 0.0) - 0.8 * 0.5f64.sin()).abs() < 1e-12);
        assert!((load_weighted_friction(&[(1.0, 0.5), (3.0, 0.7)]) - 0.65).abs() < 1e-12);
    }

    #[test]
    fn eq5_equals_eq4_when_eq3_balances() {
        let tires = [0.6, 0.5, 0.4, 0.45].map(|d| TireTravel { distance_m: 10.0 + d, load_n: 3300.0, friction: 0.75 });
        let mut m = SegmentMotion {
            mass_kg: 1361.0,
            yaw_inertia_kgm2: 2034.0,
            start_speed_mps: 0.0,
            start_yaw_rate_rps: 8.0,
            end_speed_mps: 1.0,
            end_yaw_rate_rps: 0.5,
        };
        m.start_speed_mps = energy_balance_start_speed(&m, &tires).unwrap();
        let eq4 = drag_factor_from_speeds(m.start_speed_mps, m.end_speed_mps, 9.0);
        let eq5 = drag_factor_terms(&m, 9.0, &tires);
        assert!((eq4 - eq5.drag_factor).abs() < 1e-12);
        let balance = energy_balance(&m, &tires);
        assert!((balance.kinetic_energy_change_j - balance.tire_work_j).abs() < 1e-9 * balance.tire_work_j);
        assert!((balance.implied_friction - 0.75).abs() < 1e-12);
    }

    #[test]
    fn chain_runs_backwards() {
        // Two segments: the later one (index 1) is evaluated first from the end speed.
        let v = chain_start_speeds(2.0, &[(0.5, 3.0), (0.7, 4.0)]);
        let v1 = segment_start_speed(2.0, 0.7, 4.0);
        assert!((v[1] - v1).abs() < 1e-12);
        assert!((v[0] - segment_start_speed(v1, 0.5, 3.0)).abs() < 1e-12);
    }
}
