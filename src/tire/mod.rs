//! Tyre laws and the per-wheel force entry point (physics.md §4–§5).
//!
//! [`TireModel::wheel_force`] turns one wheel's contact-point velocity, load, road friction and
//! brake factor into the wheel-frame force and aligning torque. It is called 4 wheels × 4 RK
//! stages × up to 3 load iterations per step, so it allocates nothing and resolves the tyre data
//! once per call.
//!
//! * [`tmeasy`]: the default TM-Easy law (§4.1–§4.3), with the direction fix.
//! * [`linear`]: the PC-Crash-style linear tyre (§4.5).
//! * [`wheel`]: brake-factor semantics (§5): locked Coulomb wheels (§4.4), the quasi-static
//!   rolling-speed solve (§5.2), the sign ramp and the low-speed stability cap.
//!
//! Frames and signs: the wheel frame has x along the wheel heading and y to its left; forces
//! are in that frame, and the aligning torque M_z is CCW positive (§1).

pub mod linear;
pub mod tmeasy;
pub mod wheel;

pub use linear::{linear_wheel_force, slip_angle_rad};
pub use tmeasy::{
    characteristic_curve, interpolate_force, interpolate_slip, slip_normalisation, trail_ratio, CombinedForce,
    CurveParams, TireParamError, TmEasyAtLoad, TmEasyLoad, TmEasyParams, TmEasyProportional, TmEasyTable, TrailParams,
};
pub use wheel::{
    coulomb_force, ramp, solve_rolling_speed, solve_rolling_speed_warm, tmeasy_wheel_force, RollingSolution,
    COULOMB_EPS_MPS, LOCK_BRAKE_FACTOR, V_RAMP_MPS,
};

use serde::{Deserialize, Serialize};

/// Which tyre law a vehicle uses.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
// Copy is part of the contract (vehicles hold the model by value); boxing the large TM-Easy
// variant would give that up for a few hundred bytes.
#[allow(clippy::large_enum_variant)]
pub enum TireModel {
    /// TM-Easy (§4.1–§4.3) with the given data set.
    TmEasy(TmEasyParams),
    /// PC-Crash-style linear tyre (§4.5): 0.1·F_z per degree, saturating at µF_z.
    Linear,
}

impl TireModel {
    /// TM-Easy with crashfit's normative default set (§4.3).
    pub const fn tmeasy_default() -> Self {
        TireModel::TmEasy(TmEasyParams::default_set())
    }

    /// Force on one wheel (§4–§5), in the wheel frame.
    ///
    /// Locked (b ≥ 0.999, no rolling solution, or the linear tyre's lock rule): regularised
    /// Coulomb friction exactly opposite the contact velocity, M_z = 0. Otherwise the wheel rolls
    /// at the speed that delivers b·µ·F_z·|ramp(v_x)| of braking (TM-Easy) or takes the linear
    /// law, with the §4.4 lateral stability cap. F_z ≤ 0 or µ ≤ 0 gives zero force; standstill
    /// gives zero force; never divides by |v_x|. NaN inputs give NaN forces, so the caller's
    /// finiteness guard sees them.
    #[inline]
    pub fn wheel_force(&self, input: &WheelInput) -> WheelForce {
        match self {
            TireModel::TmEasy(p) => tmeasy_wheel_force(p, input),
            TireModel::Linear => linear_wheel_force(input),
        }
    }

    /// Whether the law is homogeneous in load: at fixed contact velocity, friction and brake
    /// factor, F_x and F_y are proportional to F_z (and M_z to a fixed power of it). True for the
    /// linear tyre and for TM-Easy sets given per unit load; false for tabulated sets, whose
    /// curve shape changes with load.
    #[inline]
    pub fn scales_with_load(&self) -> bool {
        match self {
            TireModel::TmEasy(p) => matches!(p.load, TmEasyLoad::Proportional(_)),
            TireModel::Linear => true,
        }
    }

    /// The force at load `to_fz_n` with the same contact kinematics, from `force` at load
    /// `from_fz_n` (both > 0), for a law that [`Self::scales_with_load`]; `None` otherwise.
    ///
    /// Exact for those laws: every force level of a per-unit-load TM-Easy set (dF0, F_M, F_S), the
    /// brake request b·µ·F_z and the §4.4 stability cap scale with F_z while the slips at which
    /// they act do not, so the §5.2 solve lands on the same slip and the same rolling ratio. Only
    /// M_z has another power: it carries the contact length 2√(r0·F_z/c_z), so M_z ∝ F_z^1.5.
    #[inline]
    pub fn rescaled_to_load(&self, force: &WheelForce, from_fz_n: f64, to_fz_n: f64) -> Option<WheelForce> {
        if !self.scales_with_load() {
            return None;
        }
        let r = to_fz_n / from_fz_n;
        let mz_nm = match self {
            TireModel::TmEasy(_) if force.mz_nm != 0.0 => force.mz_nm * r * r.sqrt(),
            _ => force.mz_nm,
        };
        Some(WheelForce { fx_n: force.fx_n * r, fy_n: force.fy_n * r, mz_nm, ..*force })
    }
}

impl Default for TireModel {
    fn default() -> Self {
        Self::tmeasy_default()
    }
}

/// Everything a wheel needs for one force evaluation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelInput {
    /// Contact-point velocity along the wheel heading (m/s); any sign.
    pub v_x_mps: f64,
    /// Contact-point velocity to the wheel's left (m/s); any sign.
    pub v_y_mps: f64,
    /// Vertical wheel load F_z (N), ≥ 0 (≤ 0 gives zero force).
    pub fz_n: f64,
    /// Road friction coefficient µ (dimensionless), > 0.
    pub friction: f64,
    /// Brake factor b in [0, 1], floor already applied by the caller; ≥ 0.999 means locked.
    pub brake_factor: f64,
    /// Warm start for the §5.2 rolling-speed solve: this wheel's [`WheelForce::rolling_ratio`]
    /// at the previous accepted step (NaN: none). It only chooses where the root search starts;
    /// the bracket and the lock decision do not depend on it, and the result changes only within
    /// the solver tolerance.
    pub rolling_hint: f64,
}

/// Force and state of one wheel, in the wheel frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelForce {
    /// Longitudinal force F_x (N), + along the wheel heading.
    pub fx_n: f64,
    /// Lateral force F_y (N), + to the wheel's left.
    pub fy_n: f64,
    /// Aligning torque M_z (N·m), CCW positive; 0 when locked, on the linear tyre and below 0.5 m/s.
    pub mz_nm: f64,
    /// The wheel is locked (w = 0) and slides as Coulomb friction.
    pub locked: bool,
    /// Past the force peak: combined normalised slip s_N ≥ s_M(φ) (TM-Easy), or |α| ≥ µ·10° or
    /// circle exceeded (linear). Always true when locked. Feeds the §7 tyre-mark rule.
    pub past_peak: bool,
    /// Mark intensity factor clamp(s_N/s_S(φ), 0, 1) (TM-Easy) or clamp(|α|/(µ·10°), 0, 1)
    /// (linear); 1 when locked.
    pub slip_intensity: f64,
    /// Solved normalised rolling speed w/|v_x| (TM-Easy): 0 when locked, 1 free rolling (also an
    /// unloaded rolling wheel, whose request is zero); NaN where it means nothing (linear tyre
    /// rolling, NaN inputs, standstill). Feeds [`WheelInput::rolling_hint`] of the next step.
    pub rolling_ratio: f64,
}

impl WheelForce {
    /// All-NaN output for NaN inputs that the force law would otherwise mask.
    pub const NAN: Self = Self {
        fx_n: f64::NAN,
        fy_n: f64::NAN,
        mz_nm: f64::NAN,
        locked: false,
        past_peak: false,
        slip_intensity: f64::NAN,
        rolling_ratio: f64::NAN,
    };

    /// Zero force of an unloaded wheel (F_z ≤ 0 or µ ≤ 0); `locked` as the brake factor says.
    #[inline]
    pub const fn unloaded(locked: bool) -> Self {
        Self {
            fx_n: 0.0,
            fy_n: 0.0,
            mz_nm: 0.0,
            locked,
            past_peak: locked,
            slip_intensity: if locked { 1.0 } else { 0.0 },
            // Zero load requests zero braking: the solve's free-rolling answer.
            rolling_ratio: if locked { 0.0 } else { 1.0 },
        }
    }
}
