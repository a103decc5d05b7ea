//! What the driver and the damaged vehicle do after impact: brake factors and steering.

use crate::vehicle::Wheel;

/// Per-wheel brake factors b ∈ [0, 1], in [`Wheel::ALL`] order (physics.md §5).
///
/// b requests a braking force b·µ·F_z against the wheel's rolling direction; b ≥ 0.999 locks
/// the wheel (pure Coulomb friction opposite the contact-point velocity).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BrakeFactors(pub [f64; 4]);

impl BrakeFactors {
    /// All four wheels locked.
    pub const LOCKED: BrakeFactors = BrakeFactors([1.0; 4]);

    /// The factor of one wheel.
    pub fn get(&self, wheel: Wheel) -> f64 {
        self.0[wheel.index()]
    }

    /// Apply the rolling-resistance floor b ← max(b, b_min) to every wheel.
    pub fn with_floor(self, min_brake_factor: f64) -> Self {
        BrakeFactors(self.0.map(|b| b.max(min_brake_factor)))
    }
}

/// A piecewise-linear steering-wheel programme: points `(t_s, angle_rad)` with strictly increasing
/// times measured from impact, held constant after the last point and before the first.
/// Angles are steering-wheel angles, CCW (left) positive; the road-wheel angle is angle / i_s.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SteeringProgramme {
    points: Vec<(f64, f64)>,
}

impl SteeringProgramme {
    /// A programme from `(time_s, steering_wheel_rad)` points. The caller has validated that the
    /// times are finite, ≥ 0 and strictly increasing.
    pub fn new(points: Vec<(f64, f64)>) -> Self {
        debug_assert!(points.windows(2).all(|w| w[1].0 > w[0].0));
        Self { points }
    }

    /// The ramp δ_SW(t) = A·min(t/T_r, 1): points `[(0, 0), (T_r, A)]` (physics.md §6.3).
    pub fn ramp(amplitude_rad: f64, rise_s: f64) -> Self {
        Self::new(vec![(0.0, 0.0), (rise_s, amplitude_rad)])
    }

    /// The programme's points.
    pub fn points(&self) -> &[(f64, f64)] {
        &self.points
    }

    /// Steering-wheel angle at `t_s`, rad (linear between points, held outside them).
    pub fn angle_at(&self, t_s: f64) -> f64 {
        let pts = &self.points;
        match pts.len() {
            0 => 0.0,
            _ if t_s <= pts[0].0 => pts[0].1,
            n if t_s >= pts[n - 1].0 => pts[n - 1].1,
            _ => {
                // Few points (typically 2): a linear scan beats a binary search here.
                let i = pts.iter().position(|p| p.0 > t_s).unwrap_or(pts.len() - 1);
                let (t0, a0) = pts[i - 1];
                let (t1, a1) = pts[i];
                a0 + (a1 - a0) * (t_s - t0) / (t1 - t0)
            }
        }
    }

    /// The first breakpoint strictly after `t_s`, if any (integration steps end on breakpoints).
    pub fn next_breakpoint_after(&self, t_s: f64) -> Option<f64> {
        self.points.iter().map(|p| p.0).find(|&t| t > t_s)
    }
}

/// Everything acting on a vehicle after impact.
#[derive(Clone, Debug, PartialEq)]
pub struct Controls {
    /// Brake factors per wheel (before the rolling-resistance floor).
    pub brake_factors: BrakeFactors,
    /// Steering-wheel programme.
    pub steering: SteeringProgramme,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn programme_interpolates_and_holds() {
        let p = SteeringProgramme::ramp(-360f64.to_radians(), 0.25);
        assert_eq!(p.angle_at(-1.0), 0.0);
        assert!((p.angle_at(0.125) + 180f64.to_radians()).abs() < 1e-12);
        assert_eq!(p.angle_at(0.25), -360f64.to_radians());
        assert_eq!(p.angle_at(3.0), -360f64.to_radians());
        assert_eq!(p.next_breakpoint_after(0.0), Some(0.25));
        assert_eq!(p.next_breakpoint_after(0.25), None);
        // −360° at i_s = 18 is a road-wheel angle of −20° (physics.md §11).
        assert!((p.angle_at(1.0).to_degrees() / 18.0 + 20.0).abs() < 1e-12);
    }
}
