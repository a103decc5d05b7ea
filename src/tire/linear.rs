//! PC-Crash-style linear tyre (physics.md §4.5), kept for parity with PC-Crash exports and
//! Virtual CRASH's linear model.
//!
//! Lateral force 0.1·F_z per degree of slip angle, saturating at µ·10°; braking force −b·µ·F_z·ramp(v_x);
//! the wheel locks (Coulomb, §4.4) when b ≥ 0.999 or the combined force leaves the µF_z circle
//! (Steffan & Moser). No aligning torque.

use super::wheel::{clamp_nan_safe, locked_wheel, ramp, stability_cap, LOCK_BRAKE_FACTOR};
use super::{WheelForce, WheelInput};

/// Lateral stiffness of the linear tyre: F_y/F_z per degree of slip angle (§4.5).
pub const LATERAL_PER_DEG: f64 = 0.1;

/// Slip angle α = atan2(v_y, |v_x|) (rad), in [−π/2, π/2]; positive when the contact slides left.
/// Zero at standstill.
#[inline]
pub fn slip_angle_rad(v_x_mps: f64, v_y_mps: f64) -> f64 {
    v_y_mps.atan2(v_x_mps.abs())
}

/// Linear-tyre force (N) before the lock rule: (F_x, F_y) = (−b·µ·F_z·ramp(v_x), −F_z·clamp(α°/10, −µ, µ)).
#[inline]
pub fn linear_force(input: &WheelInput) -> (f64, f64) {
    let alpha_deg = slip_angle_rad(input.v_x_mps, input.v_y_mps).to_degrees();
    let mu = input.friction;
    let fy = -input.fz_n * clamp_nan_safe(LATERAL_PER_DEG * alpha_deg, mu);
    let fx = -input.brake_factor.max(0.0) * mu * input.fz_n * ramp(input.v_x_mps);
    (fx, fy)
}

/// Linear-tyre wheel force with the §4.5 lock rule. See [`super::TireModel::wheel_force`].
///
/// `past_peak` is |α| ≥ µ·10° (or locked). `slip_intensity` is crashfit's analogue of
/// s_N/s_S for this law, clamp(|α|/(µ·10°), 0, 1), 1 when locked. The §4.4 stability cap also
/// applies here: without it the saturated lateral force at |v_x| → 0 chatters in a 1 ms step.
pub fn linear_wheel_force(input: &WheelInput) -> WheelForce {
    let WheelInput { v_x_mps: v_x, v_y_mps: v_y, fz_n: fz, friction: mu, brake_factor: b, .. } = *input;
    if b.is_nan() {
        return WheelForce::NAN;
    }
    if fz <= 0.0 || mu <= 0.0 {
        return WheelForce::unloaded(b >= LOCK_BRAKE_FACTOR);
    }
    let f_slide = mu * fz;
    if b >= LOCK_BRAKE_FACTOR {
        return locked_wheel(v_x, v_y, f_slide);
    }
    let (fx, fy) = linear_force(input);
    if fx * fx + fy * fy > f_slide * f_slide {
        return locked_wheel(v_x, v_y, f_slide);
    }
    let alpha_deg = slip_angle_rad(v_x, v_y).to_degrees().abs();
    let limit_deg = mu / LATERAL_PER_DEG;
    WheelForce {
        fx_n: fx,
        fy_n: stability_cap(fy, mu, fz, v_y),
        mz_nm: 0.0,
        locked: false,
        past_peak: alpha_deg >= limit_deg,
        slip_intensity: (alpha_deg / limit_deg).clamp(0.0, 1.0),
        rolling_ratio: f64::NAN,
    }
}
