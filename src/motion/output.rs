//! The per-vehicle block of `crashfit.result/1`: what a reconstructionist reads off a run-out.

use serde::Serialize;

use crate::motion::marks::mark_polylines;
use crate::motion::model::VehicleModel;
use crate::motion::runout::RunoutBuffers;
use crate::motion::summary::RunoutSummary;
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
        let (start, end) = (&summary.start, &summary.end);
        let balance = summary.energy_balance(vehicle);
        let travel = end.travel_m;
        let displacement = summary.displacement_m();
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
        let v0 = start.speed_squared().sqrt();
        Self {
            vehicle: id.to_string(),
            rest_reached: summary.rest_reached,
            rest: PoseOut {
                position_m: [end.position_m.x, end.position_m.y],
                heading_deg: end.heading_rad.to_degrees(),
                time_s: summary.end_time_s,
            },
            travel_m: travel,
            displacement_m: displacement,
            rotation_deg: summary.rotation_rad().to_degrees(),
            drag_factor: summary.drag_factor_over(travel),
            drag_factor_displacement: summary.drag_factor_over(displacement),
            peak_yaw_rate_dps: summary.peak_yaw_rate_rps.to_degrees(),
            initial_speed_mps: v0,
            initial_speed_kmh: mps_to_kmh(v0),
            initial_speed_mph: mps_to_mph(v0),
            kinetic_energy_j: KineticEnergyOut {
                translational: balance.initial_translational_j,
                rotational: balance.initial_rotational_j,
                rotational_share: balance.rotational_share(),
            },
            wheel_travel_m: end.wheel_travel_m.into(),
            friction_work_j: end.friction_work_j,
            energy_balance: EnergyBalanceOut {
                tire_work_static_loads_j: friction * balance.static_load_travel_nm,
                kinetic_energy_lost_j: balance.kinetic_energy_lost_j,
                effective_friction: balance.effective_friction(),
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
