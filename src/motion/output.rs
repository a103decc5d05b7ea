//! The per-vehicle block of `crashfit.result/1`: what a reconstructionist reads off a run-out.

use serde::Serialize;

use crate::motion::marks::mark_polylines;
use crate::motion::model::{idx, VehicleModel};
use crate::motion::runout::{RunoutBuffers, RunoutSummary};
use crate::units::{mps_to_kmh, mps_to_mph, G};
use crate::vehicle::Wheel;

/// A pose: position, heading and time.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PoseOut {
    /// CG position [x, y], m, world frame.
    pub position_m: [f64; 2],
    /// Heading, degrees CCW from +X, unwrapped (a 380° spin from 90° ends at 470°).
    pub heading_deg: f64,
    /// Time after impact, s.
    pub time_s: f64,
}

/// Kinetic energy just after impact, J.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct KineticEnergyOut {
    /// ½·m·|v|², J.
    pub translational: f64,
    /// ½·I_z·ω², J.
    pub rotational: f64,
    /// rotational / (translational + rotational); 0 when both are 0.
    pub rotational_share: f64,
}

/// A value per wheel, keyed by wheel name.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PerWheel {
    /// Front left.
    pub front_left: f64,
    /// Front right.
    pub front_right: f64,
    /// Rear left.
    pub rear_left: f64,
    /// Rear right.
    pub rear_right: f64,
}

impl From<[f64; 4]> for PerWheel {
    fn from(v: [f64; 4]) -> Self {
        Self { front_left: v[0], front_right: v[1], rear_left: v[2], rear_right: v[3] }
    }
}

/// The paper's Eq. (3) energy balance over the whole run-out.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct EnergyBalanceOut {
    /// µ·Σ_k F_z,k,static·s_k, J: the work four sliding wheels at static load would do.
    pub tire_work_static_loads_j: f64,
    /// Kinetic energy lost, KE₀ − KE_end, J.
    pub kinetic_energy_lost_j: f64,
    /// Implied µ_eff = (KE₀ − KE_end)/Σ_k F_z,k,static·s_k.
    pub effective_friction: f64,
}

/// One tyre-mark polyline.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TireMarkOut {
    /// Which wheel left it.
    pub wheel: Wheel,
    /// Points [x, y], m, world frame, simplified by Douglas–Peucker at 0.01 m.
    pub points_m: Vec<[f64; 2]>,
    /// Time of each point after impact, s.
    pub times_s: Vec<f64>,
    /// Intensity of each point, 0..2 (1: locked at static load).
    pub intensity: Vec<f64>,
}

/// One trajectory sample.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TrajectoryOut {
    /// Time after impact, s.
    pub t_s: f64,
    /// CG position [x, y], m.
    pub position_m: [f64; 2],
    /// Heading, degrees, unwrapped.
    pub heading_deg: f64,
    /// CG speed, m/s.
    pub speed_mps: f64,
    /// Yaw rate, deg/s, CCW positive.
    pub yaw_rate_dps: f64,
    /// Front road-wheel angle, degrees, left positive.
    pub road_wheel_deg: f64,
}

/// A vehicle's run-out, as `crashfit.result/1` reports it.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RunoutResult {
    /// Vehicle id.
    pub vehicle: String,
    /// False when the vehicle was still moving at `simulation.max_time_s`; `rest` is then its
    /// pose at that time.
    pub rest_reached: bool,
    /// Rest pose and time of rest.
    pub rest: PoseOut,
    /// CG path length from impact to rest, m.
    pub travel_m: f64,
    /// Straight-line CG displacement from impact to rest, m.
    pub displacement_m: f64,
    /// Signed net heading change from impact to rest, degrees (CCW positive, unwrapped).
    pub rotation_deg: f64,
    /// The paper's Eq. (4) drag factor (v₀² − v_end²)/(2 g s_cg) over the path length.
    pub drag_factor: f64,
    /// Eq. (4) over the straight-line displacement instead of the path length.
    pub drag_factor_displacement: f64,
    /// Largest |yaw rate|, deg/s.
    pub peak_yaw_rate_dps: f64,
    /// CG speed just after impact, m/s.
    pub initial_speed_mps: f64,
    /// The same in km/h.
    pub initial_speed_kmh: f64,
    /// The same in mph.
    pub initial_speed_mph: f64,
    /// Kinetic energy just after impact.
    pub kinetic_energy_j: KineticEnergyOut,
    /// Contact-path length of each wheel, m.
    pub wheel_travel_m: PerWheel,
    /// Work done by the tyre forces against the motion, integrated along the run-out, J. Equals
    /// the kinetic energy lost up to integration error.
    pub friction_work_j: f64,
    /// The paper's Eq. (3) balance.
    pub energy_balance: EnergyBalanceOut,
    /// The naive Eq. (2) speed √(2 µ g s_cg), m/s, that ignores rotation.
    pub naive_speed_mps: f64,
    /// Accepted integration steps.
    pub steps: u64,
    /// Decimated trajectory.
    pub trajectory: Vec<TrajectoryOut>,
    /// Tyre-mark polylines.
    pub tire_marks: Vec<TireMarkOut>,
    /// Conditions worth a look (`wheel_lift`, `not_at_rest`).
    pub warnings: Vec<String>,
}

impl RunoutResult {
    /// Assemble the report from a finished run-out.
    pub fn new(
        id: &str,
        vehicle: &VehicleModel,
        friction: f64,
        summary: &RunoutSummary,
        buffers: &RunoutBuffers,
    ) -> Self {
        let y0 = &summary.initial_state;
        let y = &summary.final_state;
        let v0_sq = y0[idx::VX].powi(2) + y0[idx::VY].powi(2);
        let v_end_sq = y[idx::VX].powi(2) + y[idx::VY].powi(2);
        let ke_trans = 0.5 * vehicle.mass_kg * v0_sq;
        let ke_rot = 0.5 * vehicle.yaw_inertia_kgm2 * y0[idx::OMEGA].powi(2);
        let ke0 = ke_trans + ke_rot;
        let ke_end = 0.5 * vehicle.mass_kg * v_end_sq + 0.5 * vehicle.yaw_inertia_kgm2 * y[idx::OMEGA].powi(2);
        let travel = y[idx::S_CG];
        let displacement = (y[idx::X] - y0[idx::X]).hypot(y[idx::Y] - y0[idx::Y]);
        let drag = |d: f64| if d > 0.0 { (v0_sq - v_end_sq) / (2.0 * G * d) } else { 0.0 };
        let wheel_travel: [f64; 4] = std::array::from_fn(|k| y[idx::S_WHEEL + k]);
        let static_work: f64 = (0..4).map(|k| vehicle.static_fz_n[k] * wheel_travel[k]).sum();
        let mut warnings = Vec::new();
        if !summary.rest_reached {
            warnings.push("not_at_rest".to_string());
        }
        if summary.wheel_lift {
            warnings.push("wheel_lift".to_string());
        }
        let mut tire_marks = Vec::new();
        for wheel in Wheel::ALL {
            for mark in mark_polylines(&buffers.wheel_paths[wheel.index()]) {
                tire_marks.push(TireMarkOut {
                    wheel,
                    points_m: mark.points.iter().map(|p| [p.position_m.x, p.position_m.y]).collect(),
                    times_s: mark.points.iter().map(|p| p.t_s).collect(),
                    intensity: mark.points.iter().map(|p| p.intensity).collect(),
                });
            }
        }
        let v0 = v0_sq.sqrt();
        Self {
            vehicle: id.to_string(),
            rest_reached: summary.rest_reached,
            rest: PoseOut {
                position_m: [y[idx::X], y[idx::Y]],
                heading_deg: y[idx::PSI].to_degrees(),
                time_s: summary.end_time_s,
            },
            travel_m: travel,
            displacement_m: displacement,
            rotation_deg: (y[idx::PSI] - y0[idx::PSI]).to_degrees(),
            drag_factor: drag(travel),
            drag_factor_displacement: drag(displacement),
            peak_yaw_rate_dps: summary.peak_yaw_rate_rps.to_degrees(),
            initial_speed_mps: v0,
            initial_speed_kmh: mps_to_kmh(v0),
            initial_speed_mph: mps_to_mph(v0),
            kinetic_energy_j: KineticEnergyOut {
                translational: ke_trans,
                rotational: ke_rot,
                rotational_share: if ke0 > 0.0 { ke_rot / ke0 } else { 0.0 },
            },
            wheel_travel_m: wheel_travel.into(),
            friction_work_j: y[idx::W_FRICTION],
            energy_balance: EnergyBalanceOut {
                tire_work_static_loads_j: friction * static_work,
                kinetic_energy_lost_j: ke0 - ke_end,
                effective_friction: if static_work > 0.0 { (ke0 - ke_end) / static_work } else { 0.0 },
            },
            naive_speed_mps: (2.0 * friction * G * travel).sqrt(),
            steps: summary.steps,
            trajectory: buffers
                .trajectory
                .iter()
                .map(|s| TrajectoryOut {
                    t_s: s.t_s,
                    position_m: [s.position_m.x, s.position_m.y],
                    heading_deg: s.heading_rad.to_degrees(),
                    speed_mps: s.velocity_mps.norm(),
                    yaw_rate_dps: s.yaw_rate_rps.to_degrees(),
                    road_wheel_deg: s.road_wheel_rad.to_degrees(),
                })
                .collect(),
            tire_marks,
            warnings,
        }
    }
}
