//! A run-out's end points as typed values, and the quantities the paper derives from them
//! (physics.md §8): kinetic energies, the Eq. (3) energy balance and the Eq. (4) drag factor.
//!
//! The integrator works on a flat state vector ([`crate::motion::model::idx`]); everything outside
//! `motion` reads a run-out through [`RunoutState`] and the methods of [`RunoutSummary`], so that
//! each formula exists once.

use crate::geom::Vec2;
use crate::motion::model::{idx, State, VehicleModel};
use crate::units::G;

/// A vehicle's integrated state at one instant, world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunoutState {
    /// CG position, m.
    pub position_m: Vec2,
    /// Heading ψ, rad, CCW from +X, unwrapped.
    pub heading_rad: f64,
    /// CG velocity, m/s.
    pub velocity_mps: Vec2,
    /// Yaw rate ω, rad/s, CCW positive.
    pub yaw_rate_rps: f64,
    /// CG path length since impact, m.
    pub travel_m: f64,
    /// Contact-path length of each wheel since impact ([`crate::vehicle::Wheel::ALL`] order), m.
    pub wheel_travel_m: [f64; 4],
    /// Work done by the tyre forces against the motion since impact (dissipated), J.
    pub friction_work_j: f64,
}

impl RunoutState {
    /// Read the integrator's state vector.
    pub fn from_state(y: &State) -> Self {
        Self {
            position_m: Vec2::new(y[idx::X], y[idx::Y]),
            heading_rad: y[idx::PSI],
            velocity_mps: Vec2::new(y[idx::VX], y[idx::VY]),
            yaw_rate_rps: y[idx::OMEGA],
            travel_m: y[idx::S_CG],
            wheel_travel_m: std::array::from_fn(|k| y[idx::S_WHEEL + k]),
            friction_work_j: y[idx::W_FRICTION],
        }
    }

    /// |v|², m²/s².
    pub fn speed_squared(&self) -> f64 {
        self.velocity_mps.x.powi(2) + self.velocity_mps.y.powi(2)
    }

    /// Translational kinetic energy ½·m·|v|², J.
    pub fn translational_energy_j(&self, vehicle: &VehicleModel) -> f64 {
        0.5 * vehicle.mass_kg * self.speed_squared()
    }

    /// Rotational kinetic energy ½·I_z·ω², J.
    pub fn rotational_energy_j(&self, vehicle: &VehicleModel) -> f64 {
        0.5 * vehicle.yaw_inertia_kgm2 * self.yaw_rate_rps.powi(2)
    }
}

/// How a run-out ended, plus the scalar quantities gathered on the way.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunoutSummary {
    /// True when the vehicle came to rest before t_max (then frozen: velocities exactly zero).
    pub rest_reached: bool,
    /// Time of rest, or t_max when not at rest, s.
    pub end_time_s: f64,
    /// The state just after impact, where the run-out starts.
    pub start: RunoutState,
    /// The state at rest (or at t_max).
    pub end: RunoutState,
    /// Largest |ω| seen, rad/s.
    pub peak_yaw_rate_rps: f64,
    /// Some wheel lost contact (load clamped at 0) at some time.
    pub wheel_lift: bool,
    /// Accepted integration steps (of either integrator).
    pub steps: u64,
    /// Impacts against fixed obstacles recorded (at most
    /// [`MAX_OBSTACLE_IMPACTS`](crate::motion::obstacle::MAX_OBSTACLE_IMPACTS)).
    pub obstacle_impacts: usize,
    /// Resting contacts: spells of consecutive steps in contact with one obstacle whose approach,
    /// below the resting approach speed, was removed by plastic impulses (not recorded as
    /// impacts).
    pub resting_contacts: u64,
    /// Steps at whose end a resting contact's approach was removed: the obstacle's normal force,
    /// discretised.
    pub resting_contact_steps: u64,
    /// An impact was resolved as resting because the cap of recorded impacts was reached.
    pub impact_cap_reached: bool,
    /// A wheel path reached [`MAX_WHEEL_PATH_POINTS`](crate::motion::runout::MAX_WHEEL_PATH_POINTS)
    /// and recording stopped there: the tyre marks end early.
    pub wheel_paths_truncated: bool,
    /// Kinetic energy dissipated by every obstacle impulse (impacts and resting contacts), J.
    pub obstacle_energy_loss_j: f64,
}

/// The paper's Eq. (3) energy balance over a whole run-out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnergyBalance {
    /// Kinetic energy just after impact, translational part, J.
    pub initial_translational_j: f64,
    /// Kinetic energy just after impact, rotational part, J.
    pub initial_rotational_j: f64,
    /// Kinetic energy lost, KE₀ − KE_end, J.
    pub kinetic_energy_lost_j: f64,
    /// Σ_k F_z,k,static·s_k, N·m: the work four sliding wheels at static load would do at µ = 1.
    pub static_load_travel_nm: f64,
}

impl EnergyBalance {
    /// rotational / (translational + rotational) just after impact; 0 when both are 0.
    pub fn rotational_share(&self) -> f64 {
        let total = self.initial_translational_j + self.initial_rotational_j;
        if total > 0.0 {
            self.initial_rotational_j / total
        } else {
            0.0
        }
    }

    /// Implied µ_eff = (KE₀ − KE_end)/Σ_k F_z,k,static·s_k; 0 without wheel travel.
    pub fn effective_friction(&self) -> f64 {
        if self.static_load_travel_nm > 0.0 {
            self.kinetic_energy_lost_j / self.static_load_travel_nm
        } else {
            0.0
        }
    }
}

impl RunoutSummary {
    /// Straight-line CG displacement from impact to rest, m.
    pub fn displacement_m(&self) -> f64 {
        (self.end.position_m.x - self.start.position_m.x).hypot(self.end.position_m.y - self.start.position_m.y)
    }

    /// Signed net heading change from impact to rest, rad (CCW positive, unwrapped).
    pub fn rotation_rad(&self) -> f64 {
        self.end.heading_rad - self.start.heading_rad
    }

    /// The paper's Eq. (4) drag factor (v₀² − v_end²)/(2 g d) over a distance `d` (the path
    /// length or the displacement); 0 when `d` is not positive.
    pub fn drag_factor_over(&self, distance_m: f64) -> f64 {
        if distance_m > 0.0 {
            (self.start.speed_squared() - self.end.speed_squared()) / (2.0 * G * distance_m)
        } else {
            0.0
        }
    }

    /// Eq. (4) over the CG path length.
    pub fn drag_factor(&self) -> f64 {
        self.drag_factor_over(self.end.travel_m)
    }

    /// The Eq. (3) energy balance of this run-out for `vehicle`.
    pub fn energy_balance(&self, vehicle: &VehicleModel) -> EnergyBalance {
        let initial_translational_j = self.start.translational_energy_j(vehicle);
        let initial_rotational_j = self.start.rotational_energy_j(vehicle);
        let ke_end = self.end.translational_energy_j(vehicle) + self.end.rotational_energy_j(vehicle);
        EnergyBalance {
            initial_translational_j,
            initial_rotational_j,
            kinetic_energy_lost_j: initial_translational_j + initial_rotational_j - ke_end,
            static_load_travel_nm: (0..4).map(|k| vehicle.static_fz_n[k] * self.end.wheel_travel_m[k]).sum(),
        }
    }
}
