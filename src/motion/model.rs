//! The planar four-wheel vehicle model (physics.md §6): one force evaluation per RK stage.
//!
//! State layout, world frame: `[X, Y, ψ, V_X, V_Y, ω, s_cg, s_FL, s_FR, s_RL, s_RR, W_friction]`
//! (m, m, rad, m/s, m/s, rad/s, m…, J). The path lengths and the friction work are integrated
//! alongside the motion so that they share its accuracy.

use crate::geom::{rotate, Vec2};
use crate::tire::{TireModel, WheelForce, WheelInput};
use crate::vehicle::VehicleSpec;

/// Number of integrated states.
pub const N_STATES: usize = 12;
/// The integrated state vector (see the module docs for its layout).
pub type State = [f64; N_STATES];

/// Index of each quantity in [`State`].
pub mod idx {
    /// CG position X, m.
    pub const X: usize = 0;
    /// CG position Y, m.
    pub const Y: usize = 1;
    /// Heading ψ, rad, unwrapped.
    pub const PSI: usize = 2;
    /// CG velocity V_X, m/s.
    pub const VX: usize = 3;
    /// CG velocity V_Y, m/s.
    pub const VY: usize = 4;
    /// Yaw rate ω, rad/s.
    pub const OMEGA: usize = 5;
    /// CG path length, m.
    pub const S_CG: usize = 6;
    /// First wheel path length (then FR, RL, RR), m.
    pub const S_WHEEL: usize = 7;
    /// Work done by the tyre forces against the motion (dissipated), J.
    pub const W_FRICTION: usize = 11;
}

/// A vehicle prepared for simulation: every quantity the inner loop needs, precomputed in SI.
#[derive(Clone, Debug, PartialEq)]
pub struct VehicleModel {
    /// Mass m, kg.
    pub mass_kg: f64,
    /// Yaw inertia I_z, kg·m².
    pub yaw_inertia_kgm2: f64,
    /// Wheel contact positions in the body frame, m.
    pub wheel_body_m: [Vec2; 4],
    /// Static wheel loads, N.
    pub static_fz_n: [f64; 4],
    /// Wheelbase l, m.
    pub wheelbase_m: f64,
    /// Front and rear tracks, m.
    pub tracks_m: [f64; 2],
    /// CG height h, m (load transfer off when 0).
    pub cg_height_m: f64,
    /// Front share of roll stiffness κ_f.
    pub front_roll_share: f64,
    /// Steering ratio i_s.
    pub steering_ratio: f64,
    /// Road-wheel lock δ_max, rad.
    pub max_road_wheel_rad: f64,
    /// Largest CG-to-wheel distance, m (rest detection).
    pub max_wheel_radius_m: f64,
    /// Tyre law.
    pub tire: TireModel,
    /// The outline rectangle (contact with fixed obstacles).
    pub outline: crate::motion::obstacle::Outline,
}

impl VehicleModel {
    /// Prepare a validated [`VehicleSpec`].
    pub fn new(spec: &VehicleSpec) -> Self {
        Self {
            mass_kg: spec.mass_kg,
            yaw_inertia_kgm2: spec.yaw_inertia_kgm2,
            wheel_body_m: spec.wheel_positions_body_m(),
            static_fz_n: spec.static_wheel_loads_n(),
            wheelbase_m: spec.wheelbase_m,
            tracks_m: [spec.front_track_m, spec.rear_track_m],
            cg_height_m: spec.effective_cg_height_m(),
            front_roll_share: spec.effective_front_roll_share(),
            steering_ratio: spec.steering_ratio,
            max_road_wheel_rad: spec.max_road_wheel_deg.to_radians(),
            max_wheel_radius_m: spec.max_wheel_radius_m(),
            tire: spec.tire.model(),
            outline: crate::motion::obstacle::Outline::of(spec),
        }
    }

    /// Wheel loads F_z, N, for body-frame accelerations (a_x, a_y) (physics.md §6.2), clamped at 0.
    #[inline]
    pub fn wheel_loads_n(&self, a_body: (f64, f64)) -> [f64; 4] {
        let h = self.cg_height_m;
        let m = self.mass_kg;
        let dx = 0.5 * m * a_body.0 * h / self.wheelbase_m;
        let dyf = m * a_body.1 * h * self.front_roll_share / self.tracks_m[0];
        let dyr = m * a_body.1 * h * (1.0 - self.front_roll_share) / self.tracks_m[1];
        let s = &self.static_fz_n;
        [(s[0] - dx - dyf).max(0.0), (s[1] - dx + dyf).max(0.0), (s[2] + dx - dyr).max(0.0), (s[3] + dx + dyr).max(0.0)]
    }

    /// ∂F_z/∂a_x and ∂F_z/∂a_y per wheel, kg (the unclamped loads of [`Self::wheel_loads_n`] are
    /// linear in the accelerations).
    #[inline]
    pub fn load_sensitivities(&self) -> ([f64; 4], [f64; 4]) {
        let mh = self.mass_kg * self.cg_height_m;
        let x = 0.5 * mh / self.wheelbase_m;
        let yf = mh * self.front_roll_share / self.tracks_m[0];
        let yr = mh * (1.0 - self.front_roll_share) / self.tracks_m[1];
        ([-x, -x, x, x], [-yf, yf, -yr, yr])
    }
}

/// Maximum load fixed-point iterations per force evaluation (physics.md §6.2).
pub const LOAD_ITERATIONS: usize = 3;
/// The load fixed point stops early once an iteration changes the acceleration by less than this,
/// m/s² (the loads then move by under 0.1 N for any road vehicle).
pub const LOAD_CONVERGENCE_MPS2: f64 = 1e-4;

/// The frozen inputs of one run-out, shared by every stage.
#[derive(Clone, Copy, Debug)]
pub struct StageInputs<'a> {
    /// The vehicle.
    pub vehicle: &'a VehicleModel,
    /// Road friction µ.
    pub friction: f64,
    /// Brake factors after the rolling-resistance floor.
    pub brake_factors: [f64; 4],
    /// Whether loads follow the accelerations (false: static loads).
    pub load_transfer: bool,
    /// Per wheel: warm start of the rolling-speed solve, the w/|v_x| the wheel rolled at in the
    /// last accepted step's first stage (NaN: none); the adaptive integrator hands each later
    /// stage the ratios of the stage before it. Only the root search's start depends on it, within
    /// the solve's tolerance, and each stage stays a pure function of (t, y) and these inputs.
    pub rolling_hints: [f64; 4],
    /// The load fixed point stops once a pass changes the accelerations by less than this, m/s²
    /// ([`LOAD_CONVERGENCE_MPS2`] unless the integrator asks otherwise).
    pub load_tolerance_mps2: f64,
    /// Solve the load fixed point exactly when the tyre law is homogeneous in load
    /// ([`TireModel::scales_with_load`]): one force pass, the Newton point, and the forces scaled
    /// to its loads. Only for evaluations asked for [`LOAD_ITERATIONS`] passes; otherwise, or for
    /// other laws, or when a wheel lifts, the fixed point iterates as physics.md §6.2 says.
    pub exact_loads: bool,
}

/// What one force evaluation found at a step's start, besides the derivative.
#[derive(Clone, Copy, Debug, Default)]
pub struct StageReport {
    /// Wheel loads used, N.
    pub fz_n: [f64; 4],
    /// Per wheel: leaving a tyre mark (load above 20 % of static and locked or past the peak).
    pub marking: [bool; 4],
    /// Per wheel: mark intensity clamp(F_z/F_z,static, 0, 2)·slip intensity.
    pub mark_intensity: [f64; 4],
    /// Some wheel's load was clamped at zero.
    pub wheel_lift: bool,
    /// Per wheel: the solved w/|v_x| ([`crate::tire::WheelForce::rolling_ratio`]), the next
    /// step's [`StageInputs::rolling_hints`].
    pub rolling_ratio: [f64; 4],
}

/// The front road-wheel angle δ of a stage, as its sine and cosine (computed once per angle).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Steer {
    /// sin δ.
    pub sin: f64,
    /// cos δ.
    pub cos: f64,
}

impl Steer {
    /// The steer of road-wheel angle `delta_rad` (left positive); 0 costs no trigonometry.
    #[inline]
    pub fn new(delta_rad: f64) -> Self {
        if delta_rad == 0.0 {
            Steer { sin: 0.0, cos: 1.0 }
        } else {
            let (sin, cos) = delta_rad.sin_cos();
            Steer { sin, cos }
        }
    }
}

/// The state derivative at `y` with front road-wheel steer `steer`; `a_guess` starts the load
/// fixed point (physics.md §6.2: up to three iterations when load transfer is on, fewer once
/// converged). Mark state is
/// written to `report` only when one is passed (the integrator asks once per step).
#[inline]
pub fn derivative(
    inputs: &StageInputs<'_>,
    y: &State,
    steer: Steer,
    a_guess: (f64, f64),
    load_passes: usize,
    report: Option<&mut StageReport>,
) -> (State, (f64, f64)) {
    let v = inputs.vehicle;
    let (sin_psi, cos_psi) = y[idx::PSI].sin_cos();
    let (vx_w, vy_w, omega) = (y[idx::VX], y[idx::VY], y[idx::OMEGA]);
    // Body-frame CG velocity.
    let v_forward = vx_w * cos_psi + vy_w * sin_psi;
    let v_left = -vx_w * sin_psi + vy_w * cos_psi;
    let Steer { sin: sin_d, cos: cos_d } = steer;

    // Contact-point velocities in the body frame and in each wheel's frame.
    let mut c_body = [(0.0, 0.0); 4];
    let mut v_wheel = [(0.0, 0.0); 4];
    for k in 0..4 {
        let r = v.wheel_body_m[k];
        let cx = v_forward - omega * r.y;
        let cy = v_left + omega * r.x;
        c_body[k] = (cx, cy);
        v_wheel[k] = if k < 2 { (cx * cos_d + cy * sin_d, -cx * sin_d + cy * cos_d) } else { (cx, cy) };
    }

    let transfer = inputs.load_transfer && v.cg_height_m > 0.0;
    let iterations = if transfer { load_passes.clamp(1, LOAD_ITERATIONS) } else { 1 };
    let rescale = transfer && inputs.exact_loads && load_passes >= LOAD_ITERATIONS && v.tire.scales_with_load();
    let mut a_body = a_guess;
    let mut fz = if transfer { v.wheel_loads_n(a_body) } else { v.static_fz_n };
    // Per wheel: the wheel-frame force, and the same force in the body frame.
    let mut wheels = [WheelForce::NAN; 4];
    let mut body = [(0.0, 0.0); 4];
    let (dfz_dax, dfz_day) = v.load_sensitivities();
    for iteration in 0..iterations {
        // Jacobian of the body force with respect to the accelerations, if each wheel's force
        // scaled with its load (exact for sliding wheels): the Newton step below uses it.
        let mut jacobian = [[0.0; 2]; 2];
        let (mut fx, mut fy) = (0.0, 0.0);
        for k in 0..4 {
            wheels[k] = v.tire.wheel_force(&WheelInput {
                v_x_mps: v_wheel[k].0,
                v_y_mps: v_wheel[k].1,
                fz_n: fz[k],
                friction: inputs.friction,
                brake_factor: inputs.brake_factors[k],
                rolling_hint: inputs.rolling_hints[k],
            });
            body[k] = to_body(&wheels[k], k, steer);
            let (fxk, fyk) = body[k];
            if fz[k] > 0.0 {
                let per_load = 1.0 / fz[k];
                let (rx, ry) = (fxk * per_load, fyk * per_load);
                jacobian[0][0] += rx * dfz_dax[k];
                jacobian[0][1] += rx * dfz_day[k];
                jacobian[1][0] += ry * dfz_dax[k];
                jacobian[1][1] += ry * dfz_day[k];
            }
            fx += fxk;
            fy += fyk;
        }
        let a_new = (fx / v.mass_kg, fy / v.mass_kg);
        let residual = (a_new.0 - a_body.0, a_new.1 - a_body.1);
        let change = residual.0.abs().max(residual.1.abs());
        // Converged: another pass would move the loads by less than m·tol·h/track ≈ 0.1 N.
        if iteration + 1 >= iterations || change < inputs.load_tolerance_mps2 {
            break;
        }
        // Next pass: a Newton step on a = G(a) with the load-proportional Jacobian,
        // (I − J/m)·Δa = G(a) − a, instead of the plain substitution a ← G(a); the loads'
        // feedback on the forces is then taken out in one pass where substitution needs several.
        let m = v.mass_kg;
        let (j00, j01, j10, j11) =
            (1.0 - jacobian[0][0] / m, -jacobian[0][1] / m, -jacobian[1][0] / m, 1.0 - jacobian[1][1] / m);
        let det = j00 * j11 - j01 * j10;
        a_body = if det.abs() > 0.1 && det.is_finite() {
            (
                a_body.0 + (j11 * residual.0 - j01 * residual.1) / det,
                a_body.1 + (j00 * residual.1 - j10 * residual.0) / det,
            )
        } else {
            a_new
        };
        let fz_next = v.wheel_loads_n(a_body);
        // For a load-homogeneous tyre the Jacobian is exact, so the Newton point is the fixed
        // point itself: scale the forces to its loads instead of evaluating them again. Only
        // while every wheel keeps a load on both sides (a wheel lifting ends the linearity).
        if rescale && iteration == 0 && fz.iter().chain(&fz_next).all(|&f| f > 0.0) {
            let scaled: [Option<WheelForce>; 4] =
                std::array::from_fn(|k| v.tire.rescaled_to_load(&wheels[k], fz[k], fz_next[k]));
            if let [Some(fl), Some(fr), Some(rl), Some(rr)] = scaled {
                wheels = [fl, fr, rl, rr];
                body = std::array::from_fn(|k| to_body(&wheels[k], k, steer));
                fz = fz_next;
                break;
            }
        }
        fz = fz_next;
    }

    let (mut fx, mut fy, mut moment, mut power) = (0.0, 0.0, 0.0, 0.0);
    for k in 0..4 {
        let (fxk, fyk) = body[k];
        let r = v.wheel_body_m[k];
        fx += fxk;
        fy += fyk;
        moment += r.x * fyk - r.y * fxk + wheels[k].mz_nm;
        power += fxk * c_body[k].0 + fyk * c_body[k].1 + wheels[k].mz_nm * omega;
    }
    a_body = (fx / v.mass_kg, fy / v.mass_kg);
    if let Some(report) = report {
        for k in 0..4 {
            let load_ratio = fz[k] / v.static_fz_n[k];
            report.marking[k] = load_ratio > 0.2 && (wheels[k].locked || wheels[k].past_peak);
            report.mark_intensity[k] = load_ratio.clamp(0.0, 2.0) * wheels[k].slip_intensity;
            report.fz_n[k] = fz[k];
            report.rolling_ratio[k] = wheels[k].rolling_ratio;
        }
        report.wheel_lift = fz.iter().any(|&f| f <= 0.0);
    }

    let mut dy = [0.0; N_STATES];
    dy[idx::X] = vx_w;
    dy[idx::Y] = vy_w;
    dy[idx::PSI] = omega;
    dy[idx::VX] = (fx * cos_psi - fy * sin_psi) / v.mass_kg;
    dy[idx::VY] = (fx * sin_psi + fy * cos_psi) / v.mass_kg;
    dy[idx::OMEGA] = moment / v.yaw_inertia_kgm2;
    dy[idx::S_CG] = (v_forward * v_forward + v_left * v_left).sqrt();
    for k in 0..4 {
        dy[idx::S_WHEEL + k] = (c_body[k].0 * c_body[k].0 + c_body[k].1 * c_body[k].1).sqrt();
    }
    dy[idx::W_FRICTION] = -power;
    (dy, a_body)
}

/// Wheel `k`'s force in the body frame (the front wheels are steered by `steer`).
#[inline]
fn to_body(force: &WheelForce, k: usize, steer: Steer) -> (f64, f64) {
    if k < 2 {
        let f = rotate(Vec2::new(force.fx_n, force.fy_n), steer.sin, steer.cos);
        (f.x, f.y)
    } else {
        (force.fx_n, force.fy_n)
    }
}
