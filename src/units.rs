//! Unit conversions used at the edges (JSON, CLI, reports). The engine itself is SI and radians.

/// Standard gravity, m/s².
pub const G: f64 = 9.80665;
/// Metres per second in one mile per hour.
pub const MPS_PER_MPH: f64 = 0.44704;
/// Metres in one international foot.
pub const M_PER_FT: f64 = 0.3048;
/// Kilograms in one avoirdupois pound.
pub const KG_PER_LB: f64 = 0.453_592_37;
/// Newtons in one pound-force.
pub const N_PER_LBF: f64 = 4.448_221_6;
/// Joules in one foot-pound-force.
pub const J_PER_FTLBF: f64 = 1.355_817_9;
/// kg·m² in one lbf·ft·s².
pub const KGM2_PER_LBFFTS2: f64 = 1.355_817_9;

/// mph → m/s.
pub fn mph_to_mps(mph: f64) -> f64 {
    mph * MPS_PER_MPH
}
/// m/s → mph.
pub fn mps_to_mph(mps: f64) -> f64 {
    mps / MPS_PER_MPH
}
/// m/s → km/h.
pub fn mps_to_kmh(mps: f64) -> f64 {
    mps * 3.6
}
/// ft → m.
pub fn ft_to_m(ft: f64) -> f64 {
    ft * M_PER_FT
}
/// m → ft.
pub fn m_to_ft(m: f64) -> f64 {
    m / M_PER_FT
}
/// Degrees → radians.
pub fn deg_to_rad(deg: f64) -> f64 {
    deg.to_radians()
}
/// Radians → degrees.
pub fn rad_to_deg(rad: f64) -> f64 {
    rad.to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversions_match_the_definitions() {
        // Exact definitions; 1e-12 relative.
        assert!((mph_to_mps(20.0) - 8.9408).abs() < 1e-12);
        assert!((ft_to_m(31.4) - 9.570_72).abs() < 1e-12);
        assert!((mps_to_mph(mph_to_mps(55.0)) - 55.0).abs() < 1e-12);
        assert!((1500.0 * KGM2_PER_LBFFTS2 - 2033.73).abs() < 0.01);
    }
}
