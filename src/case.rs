//! A case (`crashfit.case/1`): the document ([`crate::document::case`]) validated into SI form,
//! and [`simulate_case`], which runs it.
//!
//! Parsing is strict: unknown keys are rejected, every number must be finite and inside its
//! documented range, and every problem names the JSON pointer of its field.

use serde::Serialize;

use crate::collision::{BrachRatio, CollisionError, CollisionModel, Contact, Outcome, Regime};
pub use crate::document::case::{
    AfterImpactSpec, AtImpactSpec, BrakeFactorsSpec, CaseSpec, CollisionModelName, CollisionSpec, ImpulseRatioSpec,
    IntegratorName, MotionSpec, ObstacleSpec, RoadSpec, SecondarySpec, SimulationSpec, CASE_FORMAT,
    DEFAULT_ADAPTIVE_TOLERANCE_M,
};
use crate::document::EvidenceSpec;
use crate::evidence::Evidence;
use crate::geom::{unit, Vec2};
use crate::motion::joint::MAX_VEHICLE_IMPACTS;
use crate::motion::obstacle::{Outline, CONTACT_SLOP_M, MAX_OBSTACLE_IMPACTS};
use crate::motion::runout::MAX_WHEEL_PATH_POINTS;
use crate::motion::{
    BrakeFactors, Controls, InitialState, Obstacle, ObstacleShape, RunoutError, RunoutResult, RunoutSettings,
    SteeringProgramme, VehicleModel,
};
use crate::pipeline::{collision_body, poi_outside_outlines_m, simulate_trial, TrialBuffers, TrialError};
use crate::validate::{Bounds, Problems};

/// The result format identifier.
pub const RESULT_FORMAT: &str = "crashfit.result/1";

/// Valid `motion[].at_impact.speed_mps`, m/s.
pub const SPEED_MPS: Bounds = Bounds::closed(0.0, 100.0);
/// Valid `motion[].at_impact.yaw_rate_dps`, deg/s.
pub const YAW_RATE_DPS: Bounds = Bounds::symmetric(3600.0);
/// Valid angles, deg: headings and courses at impact, `collision.normal_deg` and `tangent_deg`,
/// steering-wheel angles (unwrapped, so up to ten turns either way).
pub const ANGLE_DEG: Bounds = Bounds::symmetric(3600.0);
/// Valid `collision.restitution`.
pub const RESTITUTION: Bounds = Bounds::closed(0.0, 1.0);
/// Valid `collision.impulse_ratio` of the Kudlich–Slibar model (a friction bound).
pub const IMPULSE_RATIO_KUDLICH_SLIBAR: Bounds = Bounds::closed(0.0, 5.0);
/// Valid `collision.impulse_ratio` of the Brach model (signed in the contact frame).
pub const IMPULSE_RATIO_BRACH: Bounds = Bounds::symmetric(5.0);
/// Valid `collision.impulse_ratio.fraction_of_critical` (Brach).
pub const FRACTION_OF_CRITICAL: Bounds = Bounds::closed(0.0, 1.0);
/// Valid brake factors (`motion[].after_impact.brake_factors.*`).
pub const BRAKE_FACTOR: Bounds = Bounds::closed(0.0, 1.0);
/// Valid times of steering-programme points, s after impact.
pub const STEERING_TIME_S: Bounds = Bounds::closed(0.0, 120.0);
/// Most points of one steering programme (`motion[].after_impact.steering_wheel_deg`).
pub const MAX_STEERING_POINTS: usize = 1000;
/// Most vehicles of a case (a collision has two; a run-out case one).
pub const MAX_VEHICLES: usize = 2;
/// Valid `road.friction` (µ).
pub const ROAD_FRICTION: Bounds = Bounds::above(0.0, 2.0);
/// Valid `simulation.max_time_s`, s.
pub const MAX_TIME_S: Bounds = Bounds::above(0.0, 120.0);
/// Valid `simulation.time_step_s`, s.
pub const TIME_STEP_S: Bounds = Bounds::closed(1e-5, 0.002);
/// Valid `simulation.trajectory_interval_s`, s; it also cannot be below `time_step_s`.
pub const TRAJECTORY_INTERVAL_S: Bounds = Bounds::closed(1e-5, 1.0);
/// Valid `obstacles[].radius_m`, m.
pub const OBSTACLE_RADIUS_M: Bounds = Bounds::above(0.0, 50.0);
/// Valid `obstacles[].impulse_ratio`: the Kudlich–Slibar friction bound's range.
pub const OBSTACLE_IMPULSE_RATIO: Bounds = IMPULSE_RATIO_KUDLICH_SLIBAR;
/// Most obstacles of a case.
pub const MAX_OBSTACLES: usize = 100;
/// Valid `simulation.tolerance_m` (the adaptive integrator's error per step), m.
pub const TOLERANCE_M: Bounds = Bounds::closed(1e-7, 1e-2);

/// Most integration steps one simulation of a case may plan, summed over its vehicles:
/// `max_time_s / time_step_s` per vehicle for `rk4`, `max_time_s /`
/// [`ADAPTIVE_MIN_STEP_S`](crate::motion::runout::ADAPTIVE_MIN_STEP_S) for `adaptive` (its smallest
/// step). About 3 s of one core; the default settings plan 30,000 per
/// vehicle. Every run of a fit or a study simulates with the case's settings, so the same budget
/// bounds each of them.
pub const MAX_SIMULATED_STEPS: u64 = 1_000_000;
/// Most trajectory samples one simulation of a case may produce, summed over its vehicles:
/// `max_time_s / trajectory_interval_s` per vehicle (about 150 bytes of JSON each). The default
/// settings produce at most 3,000 per vehicle.
pub const MAX_TRAJECTORY_SAMPLES: u64 = 100_000;

/// The steps and trajectory samples a simulation with `settings` may take per vehicle, at most.
pub fn planned_cost(settings: &SimulationSpec) -> (u64, u64) {
    let step = match settings.integrator {
        IntegratorName::Rk4 => settings.time_step_s,
        IntegratorName::Adaptive => crate::motion::runout::ADAPTIVE_MIN_STEP_S,
    };
    let count = |interval: f64| (settings.max_time_s / interval).ceil() as u64 + 1;
    (count(step), count(settings.trajectory_interval_s))
}

/// The cost budget of a case ([`MAX_SIMULATED_STEPS`], [`MAX_TRAJECTORY_SAMPLES`]); `base` is
/// the case's pointer in its document. A problem names the setting that drives the cost: the step
/// (or interval) when the default one would fit the budget, otherwise `max_time_s`.
pub fn check_cost_budget(spec: &CaseSpec, base: &str, problems: &mut Problems) {
    let s = &spec.simulation;
    let valid = |v: f64| v.is_finite() && v > 0.0;
    if !(valid(s.max_time_s) && valid(s.time_step_s) && valid(s.trajectory_interval_s)) {
        return; // The range checks name these.
    }
    let vehicles = spec.vehicles.len().clamp(1, 2) as u64;
    let (steps, samples) = planned_cost(s);
    let defaults = SimulationSpec { max_time_s: s.max_time_s, integrator: s.integrator, ..SimulationSpec::default() };
    let (default_steps, default_samples) = planned_cost(&defaults);
    if steps * vehicles > MAX_SIMULATED_STEPS {
        let field = if default_steps * vehicles <= MAX_SIMULATED_STEPS && s.integrator == IntegratorName::Rk4 {
            "time_step_s"
        } else {
            "max_time_s"
        };
        problems.push(
            format!("{base}/simulation/{field}"),
            format!(
                "max_time_s {} s at this step plans {} integration steps for {vehicles} vehicle(s), over the budget \
                 of {MAX_SIMULATED_STEPS}: raise time_step_s or lower max_time_s",
                s.max_time_s,
                steps * vehicles
            ),
        );
    }
    if samples * vehicles > MAX_TRAJECTORY_SAMPLES {
        let field =
            if default_samples * vehicles <= MAX_TRAJECTORY_SAMPLES { "trajectory_interval_s" } else { "max_time_s" };
        problems.push(
            format!("{base}/simulation/{field}"),
            format!(
                "max_time_s {} s every {} s plans {} trajectory samples for {vehicles} vehicle(s), over the budget \
                 of {MAX_TRAJECTORY_SAMPLES}: raise trajectory_interval_s or lower max_time_s",
                s.max_time_s,
                s.trajectory_interval_s,
                samples * vehicles
            ),
        );
    }
}

/// Why a case could not be run.
#[derive(Debug, thiserror::Error)]
pub enum CaseError {
    /// The document is not valid JSON or does not match the schema (message names the pointer).
    #[error("{0}")]
    Malformed(String),
    /// Values are out of range or inconsistent.
    #[error("invalid case:\n{0}")]
    Invalid(Problems),
    /// The collision could not be computed (degenerate geometry or a failed invariant).
    #[error("collision: {0}")]
    Collision(CollisionError),
    /// A run-out failed numerically.
    #[error("vehicle {vehicle}: {source}")]
    Numeric {
        /// The vehicle whose run-out failed.
        vehicle: String,
        /// The failure.
        source: RunoutError,
    },
}

/// Parse a case from JSON text. Schema errors name the JSON pointer of the bad field.
pub fn parse_case(text: &str) -> Result<CaseSpec, CaseError> {
    crate::validate::parse_json(text).map_err(|problems| CaseError::Malformed(problems.to_string()))
}

/// A vehicle's motion inputs, validated and in SI.
#[derive(Clone, Debug, PartialEq)]
pub struct VehicleMotion {
    /// The prepared vehicle model.
    pub model: VehicleModel,
    /// State at impact (run-out case: just after impact).
    pub state: InitialState,
    /// Brakes and steering after impact.
    pub controls: Controls,
}

/// A validated collision: where, which way, and the model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CollisionSetup {
    /// Impulse point and unit normal.
    pub contact: Contact,
    /// Model and parameters.
    pub model: CollisionModel,
    /// The model of secondary vehicle–vehicle impacts during the run-out (physics.md §14): the
    /// same kind with `collision.secondary`'s parameters.
    pub secondary: CollisionModel,
}

/// A validated case, ready to simulate.
#[derive(Clone, Debug)]
pub struct Case {
    /// The submitted document, kept for reports (shared: fits clone cases per evaluation).
    pub spec: std::sync::Arc<CaseSpec>,
    /// Road friction µ.
    pub friction: f64,
    /// The collision, for a two-vehicle case.
    pub collision: Option<CollisionSetup>,
    /// Per vehicle, in `vehicles` order.
    pub motions: Vec<VehicleMotion>,
    /// Run-out settings.
    pub settings: RunoutSettings,
    /// The evidence, validated and in SI.
    pub evidence: Option<Evidence>,
    /// The fixed obstacles, in `obstacles` order.
    pub obstacles: Vec<Obstacle>,
}

impl Case {
    /// The case's run-out settings for a run that only scores the evidence (a search or a study
    /// run): the wheel paths are recorded only when a tyre mark reads them.
    pub fn scoring_settings(&self) -> RunoutSettings {
        RunoutSettings {
            record_wheel_paths: self.evidence.as_ref().is_some_and(Evidence::reads_wheel_paths),
            ..self.settings
        }
    }
}

impl Case {
    /// Validate a case document ([`validate_spec_with`], `later` checking the blocks of later
    /// stages) and build the case.
    ///
    /// `Case::try_from(spec)` is this with the `fit` block's checks (implemented in
    /// [`crate::fit`], which knows what that block means): use it for a whole document.
    pub fn new(spec: CaseSpec, later: impl FnOnce(&CaseSpec, &mut Problems)) -> Result<Self, Problems> {
        let mut problems = Problems::default();
        validate_spec_with(&spec, &mut problems, later);
        problems.into_result()?;
        let motions = spec
            .vehicles
            .iter()
            .map(|v| {
                let m = spec.motion.iter().find(|m| m.vehicle == v.id).expect("validated: every vehicle has motion");
                let at = &m.at_impact;
                let heading = at.heading_deg.to_radians();
                let course = at.course_deg.unwrap_or(at.heading_deg).to_radians();
                VehicleMotion {
                    model: VehicleModel::new(v),
                    state: InitialState {
                        position_m: Vec2::new(at.position_m[0], at.position_m[1]),
                        heading_rad: heading,
                        velocity_mps: unit(course) * at.speed_mps,
                        yaw_rate_rps: at.yaw_rate_dps.to_radians(),
                    },
                    controls: Controls {
                        brake_factors: BrakeFactors(m.after_impact.brake_factors.to_array()),
                        steering: SteeringProgramme::new(
                            m.after_impact.steering_wheel_deg.iter().map(|p| (p[0], p[1].to_radians())).collect(),
                        ),
                    },
                }
            })
            .collect::<Vec<_>>();
        let collision = spec.collision.as_ref().map(|c| collision_setup(c, &motions));
        let evidence = spec.evidence.as_ref().and_then(|e| build_evidence(&spec, e, &mut Problems::default()));
        let case = Case {
            obstacles: spec.obstacles.iter().map(obstacle_of).collect(),
            friction: spec.road.friction,
            collision,
            settings: spec.simulation.settings(),
            motions,
            evidence,
            spec: std::sync::Arc::new(spec),
        };
        let mut problems = Problems::default();
        check_poi(&case, &mut problems);
        problems.into_result()?;
        Ok(case)
    }
}

/// The obstacle of a validated `obstacles[]` entry.
pub fn obstacle_of(o: &ObstacleSpec) -> Obstacle {
    let shape = match (o.from_m, o.to_m, o.center_m, o.radius_m) {
        (Some(a), Some(b), _, _) => ObstacleShape::Segment { from_m: Vec2::from(a), to_m: Vec2::from(b) },
        (_, _, Some(c), Some(r)) => ObstacleShape::Circle { center_m: Vec2::from(c), radius_m: r },
        _ => unreachable!("validated: a segment or a circle"),
    };
    Obstacle { shape, restitution: o.restitution, impulse_ratio: o.impulse_ratio }
}

/// Every check of the `obstacles` block: finite numbers, a segment of positive length or a circle
/// of positive radius, unique ids, the impulse parameters' ranges, and (once the vehicles and
/// motions are sound, `vehicles_sound`) no vehicle's outline starting inside an obstacle.
fn validate_obstacles(spec: &CaseSpec, vehicles_sound: bool, problems: &mut Problems) {
    if spec.obstacles.len() > MAX_OBSTACLES {
        problems.push("/obstacles", format!("at most {MAX_OBSTACLES} obstacles"));
        return;
    }
    for (i, o) in spec.obstacles.iter().enumerate() {
        let base = format!("/obstacles/{i}");
        if o.id.trim().is_empty() {
            problems.push(format!("{base}/id"), "must not be empty");
        } else if spec.obstacles[..i].iter().any(|p| p.id == o.id) {
            problems.push(format!("{base}/id"), format!("duplicate obstacle id \"{}\"", o.id));
        }
        let before = problems.0.len();
        for (name, point) in [("from_m", o.from_m), ("to_m", o.to_m), ("center_m", o.center_m)] {
            if let Some(p) = point {
                problems.finite(&format!("{base}/{name}/0"), p[0]);
                problems.finite(&format!("{base}/{name}/1"), p[1]);
            }
        }
        match (o.from_m, o.to_m, o.center_m, o.radius_m) {
            (Some(a), Some(b), None, None) => {
                if problems.0.len() == before && Vec2::from(a) == Vec2::from(b) {
                    problems.push(format!("{base}/to_m"), "a segment needs two different ends (positive length)");
                }
            }
            (None, None, Some(_), Some(r)) => problems.within(&format!("{base}/radius_m"), r, OBSTACLE_RADIUS_M, "m"),
            (None, None, Some(_), None) => problems.push(format!("{base}/radius_m"), "a circle needs radius_m"),
            (None, None, None, Some(_)) => problems.push(format!("{base}/center_m"), "a circle needs center_m"),
            (Some(_), None, None, None) => problems.push(format!("{base}/to_m"), "a segment needs to_m"),
            (None, Some(_), None, None) => problems.push(format!("{base}/from_m"), "a segment needs from_m"),
            (None, None, None, None) => problems.push(
                base.clone(),
                "give from_m and to_m (a segment: wall, barrier, kerb line) or center_m and radius_m (a circle: \
                 pole, tree)",
            ),
            _ => problems.push(
                format!("{base}/center_m"),
                "an obstacle is either a segment (from_m, to_m) or a circle (center_m, radius_m), not both",
            ),
        }
        problems.within(&format!("{base}/restitution"), o.restitution, RESTITUTION, "");
        problems.within(&format!("{base}/impulse_ratio"), o.impulse_ratio, OBSTACLE_IMPULSE_RATIO, "");
    }
    if !vehicles_sound || problems.0.iter().any(|p| p.pointer.starts_with("/obstacles")) {
        return;
    }
    for (k, m) in spec.motion.iter().enumerate() {
        let Some(v) = spec.vehicles.iter().find(|v| v.id == m.vehicle) else { continue };
        let outline = Outline::of(v);
        let at = &m.at_impact;
        for (i, o) in spec.obstacles.iter().enumerate() {
            let obstacle = obstacle_of(o);
            let probe = crate::motion::obstacle::probe(
                &outline,
                &obstacle,
                i,
                Vec2::from(at.position_m),
                at.heading_deg.to_radians(),
                0.0,
            );
            if let Some(p) = probe.filter(|p| p.distance_m < -CONTACT_SLOP_M) {
                problems.push(
                    format!("/motion/{k}/at_impact/position_m"),
                    format!(
                        "vehicle \"{}\" starts {:.3} m inside obstacle \"{}\" (/obstacles/{i}): a run-out starts \
                         clear of every obstacle",
                        m.vehicle, -p.distance_m, o.id
                    ),
                );
            }
        }
    }
}

/// The contact and model of a validated collision block.
fn collision_setup(c: &CollisionSpec, motions: &[VehicleMotion]) -> CollisionSetup {
    let normal = if let Some(deg) = c.normal_deg {
        unit(deg.to_radians())
    } else if let Some(n) = c.normal {
        Vec2::new(n[0], n[1]).normalize()
    } else {
        let t = unit(c.tangent_deg.unwrap_or(0.0).to_radians());
        let n = Vec2::new(t.y, -t.x);
        let towards_2 = motions[1].state.position_m - motions[0].state.position_m;
        if n.dot(&towards_2) > 0.0 {
            n
        } else {
            -n
        }
    };
    let model = match (c.model, c.impulse_ratio) {
        (CollisionModelName::KudlichSlibar, ImpulseRatioSpec::Value(mu)) => {
            CollisionModel::KudlichSlibar { restitution: c.restitution, impulse_ratio: mu }
        }
        (CollisionModelName::Brach, ImpulseRatioSpec::Value(mu)) => {
            CollisionModel::Brach { restitution: c.restitution, ratio: BrachRatio::Signed(mu) }
        }
        (_, ImpulseRatioSpec::FractionOfCritical { fraction_of_critical }) => CollisionModel::Brach {
            restitution: c.restitution,
            ratio: BrachRatio::FractionOfCritical(fraction_of_critical),
        },
    };
    let secondary = crate::motion::joint::secondary_model(&model, c.secondary.restitution, c.secondary.impulse_ratio);
    CollisionSetup { contact: Contact { point_m: Vec2::new(c.point_m[0], c.point_m[1]), normal }, model, secondary }
}

fn validate_collision(spec: &CaseSpec, c: &CollisionSpec, problems: &mut Problems) {
    validate_secondary(c, problems);
    if spec.vehicles.len() != 2 {
        problems.push("/collision", "a collision needs exactly two vehicles");
    }
    problems.finite("/collision/point_m/0", c.point_m[0]);
    problems.finite("/collision/point_m/1", c.point_m[1]);
    let given = [c.normal_deg.is_some(), c.normal.is_some(), c.tangent_deg.is_some()];
    if given.iter().filter(|&&g| g).count() != 1 {
        problems.push("/collision/normal_deg", "give exactly one of normal_deg, normal and tangent_deg");
    }
    if let Some(d) = c.normal_deg {
        problems.within("/collision/normal_deg", d, ANGLE_DEG, "deg");
    }
    if let Some(n) = c.normal {
        if !(n[0].is_finite() && n[1].is_finite()) {
            problems.push("/collision/normal", "must be finite");
        } else if n[0].hypot(n[1]) < 1e-9 {
            problems.push("/collision/normal", "a zero-length normal has no direction");
        }
    }
    if let Some(d) = c.tangent_deg {
        problems.within("/collision/tangent_deg", d, ANGLE_DEG, "deg");
        let pos = |id: &str| spec.motion.iter().find(|m| m.vehicle == id).map(|m| Vec2::from(m.at_impact.position_m));
        if let (Some(v1), Some(v2)) = (spec.vehicles.first(), spec.vehicles.get(1)) {
            if let (Some(p1), Some(p2)) = (pos(&v1.id), pos(&v2.id)) {
                let t = unit(d.to_radians());
                let towards_2 = p2 - p1;
                if (t.y * towards_2.x - t.x * towards_2.y).abs() < 1e-6 * towards_2.norm().max(1e-9) {
                    problems.push(
                        "/collision/tangent_deg",
                        "the tangent passes through both CGs: the normal's side is undefined",
                    );
                }
            }
        }
    }
    problems.within("/collision/restitution", c.restitution, RESTITUTION, "");
    match (c.model, c.impulse_ratio) {
        (CollisionModelName::KudlichSlibar, ImpulseRatioSpec::Value(mu)) => {
            problems.within("/collision/impulse_ratio", mu, IMPULSE_RATIO_KUDLICH_SLIBAR, "")
        }
        (CollisionModelName::Brach, ImpulseRatioSpec::Value(mu)) => {
            problems.within("/collision/impulse_ratio", mu, IMPULSE_RATIO_BRACH, "")
        }
        (CollisionModelName::KudlichSlibar, ImpulseRatioSpec::FractionOfCritical { .. }) => problems.push(
            "/collision/impulse_ratio",
            "fraction_of_critical applies to the brach model; kudlich_slibar takes a number",
        ),
        (CollisionModelName::Brach, ImpulseRatioSpec::FractionOfCritical { fraction_of_critical }) => problems.within(
            "/collision/impulse_ratio/fraction_of_critical",
            fraction_of_critical,
            FRACTION_OF_CRITICAL,
            "",
        ),
    }
}

/// Valid `collision.secondary.impulse_ratio` of the Brach model: a fraction of the critical ratio.
pub const SECONDARY_IMPULSE_RATIO_BRACH: Bounds = FRACTION_OF_CRITICAL;

/// The checks of `collision.secondary`.
fn validate_secondary(c: &CollisionSpec, problems: &mut Problems) {
    problems.within("/collision/secondary/restitution", c.secondary.restitution, RESTITUTION, "");
    let bounds = match c.model {
        CollisionModelName::KudlichSlibar => IMPULSE_RATIO_KUDLICH_SLIBAR,
        CollisionModelName::Brach => SECONDARY_IMPULSE_RATIO_BRACH,
    };
    problems.within("/collision/secondary/impulse_ratio", c.secondary.impulse_ratio, bounds, "");
}

/// The evidence of a case whose vehicles and motions are valid; problems under `/evidence`.
fn build_evidence(spec: &CaseSpec, evidence: &EvidenceSpec, problems: &mut Problems) -> Option<Evidence> {
    let ids: Vec<String> = spec.vehicles.iter().map(|v| v.id.clone()).collect();
    let poses: Vec<(Vec2, f64)> = (0..spec.vehicles.len())
        .map(|i| {
            let at = &spec.motion_of(i).at_impact;
            (Vec2::from(at.position_m), at.heading_deg.to_radians())
        })
        .collect();
    Evidence::new(evidence, &ids, &poses, "/evidence", problems)
}

/// Every value check of a case document; problems are appended with their JSON pointers.
///
/// `later` checks the blocks of later stages that refer to the vehicles and motions (the `fit`
/// block: [`crate::fit::validate_document`] passes its checks); it runs after the evidence, and
/// only once the vehicles and motions are sound.
pub fn validate_spec_with(spec: &CaseSpec, problems: &mut Problems, later: impl FnOnce(&CaseSpec, &mut Problems)) {
    if spec.format != CASE_FORMAT {
        problems.push("/format", format!("must be \"{CASE_FORMAT}\""));
    }
    problems.within("/road/friction", spec.road.friction, ROAD_FRICTION, "");
    if spec.vehicles.is_empty() || spec.vehicles.len() > MAX_VEHICLES {
        problems.push("/vehicles", "a case has one or two vehicles");
    }
    for (i, v) in spec.vehicles.iter().enumerate() {
        v.validate(&format!("/vehicles/{i}"), problems);
        if spec.vehicles[..i].iter().any(|w| w.id == v.id) {
            problems.push(format!("/vehicles/{i}/id"), format!("duplicate vehicle id \"{}\"", v.id));
        }
    }
    for (i, m) in spec.motion.iter().enumerate() {
        let base = format!("/motion/{i}");
        if !spec.vehicles.iter().any(|v| v.id == m.vehicle) {
            problems.push(format!("{base}/vehicle"), format!("no vehicle with id \"{}\" in /vehicles", m.vehicle));
        }
        if spec.motion[..i].iter().any(|o| o.vehicle == m.vehicle) {
            problems.push(format!("{base}/vehicle"), format!("second motion entry for \"{}\"", m.vehicle));
        }
        let at = &m.at_impact;
        problems.finite(&format!("{base}/at_impact/position_m/0"), at.position_m[0]);
        problems.finite(&format!("{base}/at_impact/position_m/1"), at.position_m[1]);
        problems.within(&format!("{base}/at_impact/heading_deg"), at.heading_deg, ANGLE_DEG, "deg");
        problems.within(&format!("{base}/at_impact/speed_mps"), at.speed_mps, SPEED_MPS, "m/s");
        if let Some(c) = at.course_deg {
            problems.within(&format!("{base}/at_impact/course_deg"), c, ANGLE_DEG, "deg");
        }
        problems.within(&format!("{base}/at_impact/yaw_rate_dps"), at.yaw_rate_dps, YAW_RATE_DPS, "deg/s");
        let b = &m.after_impact.brake_factors;
        for (name, value) in ["front_left", "front_right", "rear_left", "rear_right"].iter().zip(b.to_array()) {
            problems.within(&format!("{base}/after_impact/brake_factors/{name}"), value, BRAKE_FACTOR, "");
        }
        let programme = &m.after_impact.steering_wheel_deg;
        if programme.len() > MAX_STEERING_POINTS {
            problems.push(
                format!("{base}/after_impact/steering_wheel_deg"),
                format!("at most {MAX_STEERING_POINTS} points"),
            );
        }
        for (j, p) in programme.iter().enumerate() {
            let pointer = format!("{base}/after_impact/steering_wheel_deg/{j}");
            problems.within(&format!("{pointer}/0"), p[0], STEERING_TIME_S, "s");
            problems.within(&format!("{pointer}/1"), p[1], ANGLE_DEG, "deg");
            if j > 0 && p[0].is_finite() && programme[j - 1][0].is_finite() && p[0] <= programme[j - 1][0] {
                problems.push(format!("{pointer}/0"), "steering times must be strictly increasing");
            }
        }
    }
    for v in &spec.vehicles {
        if !spec.motion.iter().any(|m| m.vehicle == v.id) {
            problems.push("/motion", format!("no motion entry for vehicle \"{}\"", v.id));
        }
    }
    if let Some(c) = &spec.collision {
        validate_collision(spec, c, problems);
    } else if spec.vehicles.len() == 2 {
        problems.push("/collision", "a two-vehicle case needs a collision block");
    }
    // Evidence and fit refer to vehicles and motions: check them once those are sound.
    let motions_sound = !spec.vehicles.is_empty()
        && spec.vehicles.iter().all(|v| spec.motion.iter().any(|m| m.vehicle == v.id))
        && !problems.0.iter().any(|p| p.pointer.starts_with("/vehicles") || p.pointer.starts_with("/motion"));
    validate_obstacles(spec, motions_sound, problems);
    if motions_sound {
        if let Some(e) = &spec.evidence {
            build_evidence(spec, e, problems);
        }
        later(spec, problems);
    }
    let s = &spec.simulation;
    problems.within("/simulation/max_time_s", s.max_time_s, MAX_TIME_S, "s");
    problems.within("/simulation/time_step_s", s.time_step_s, TIME_STEP_S, "s");
    problems.within("/simulation/min_brake_factor", s.min_brake_factor, BRAKE_FACTOR, "");
    let interval_min = s.time_step_s.max(TRAJECTORY_INTERVAL_S.min);
    problems.range(
        "/simulation/trajectory_interval_s",
        s.trajectory_interval_s,
        interval_min,
        TRAJECTORY_INTERVAL_S.max,
        "s",
    );
    problems.within("/simulation/tolerance_m", s.tolerance_m, TOLERANCE_M, "m");
    check_cost_budget(spec, "", problems);
}

/// One vehicle's side of the collision, as reported.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct CollisionVehicleOut {
    /// Vehicle id.
    pub vehicle: String,
    /// Pre-impact CG speed, m/s.
    pub impact_speed_mps: f64,
    /// Post-impact CG speed, m/s (also in km/h and mph).
    pub speed_mps: f64,
    /// Post-impact speed, km/h.
    pub speed_kmh: f64,
    /// Post-impact speed, mph.
    pub speed_mph: f64,
    /// Post-impact direction of the CG velocity, degrees CCW from +X.
    pub course_deg: f64,
    /// Post-impact yaw rate, deg/s, CCW positive.
    pub yaw_rate_dps: f64,
    /// |ΔV|, m/s.
    pub delta_v_mps: f64,
    /// ΔV along the vehicle's forward axis, m/s (an EDR's longitudinal ΔV).
    pub delta_v_longitudinal_mps: f64,
    /// ΔV along the vehicle's left axis, m/s (an EDR's lateral ΔV).
    pub delta_v_lateral_mps: f64,
    /// Principal direction of force: the side the force comes from, degrees **clockwise** from
    /// forward, (−180, 180]; absent when there is no impulse.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pdof_deg: Option<f64>,
    /// Clock position of the PDOF (12 = frontal).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub clock: Option<u8>,
    /// Energy-equivalent speed under the default split (deformation energy shared in proportion
    /// to the other vehicle's mass: springs in series with stiffness ∝ mass), m/s.
    pub ees_mps: f64,
}

/// The collision block of `crashfit.result/1`.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct CollisionOut {
    /// `kudlich_slibar` or `brach`.
    pub model: &'static str,
    /// `full`, `sliding`, `sliding_clamped` or `separating`.
    pub regime: Regime,
    /// Impulse on vehicle 2 [x, y], N·s, world frame (vehicle 1 receives the opposite).
    pub impulse_ns: [f64; 2],
    /// Normal component J_n, N·s (> 0 compressive).
    pub impulse_normal_ns: f64,
    /// Tangential component J_t along n̂ rotated 90° CCW, N·s.
    pub impulse_tangential_ns: f64,
    /// Kinetic energy dissipated, J (≥ 0).
    pub energy_loss_j: f64,
    /// Normal (crush) part of the loss, J.
    pub crush_energy_j: f64,
    /// Tangential (inter-vehicle sliding) part, J; may be negative in a full impact (bookkeeping).
    pub sliding_energy_j: f64,
    /// Signed ratio J_t/J_n a sticking impact would need.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub required_impulse_ratio: Option<f64>,
    /// Brach's critical ratio µ0 (no tangential slip at separation).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub critical_impulse_ratio: Option<f64>,
    /// Realised J_t/J_n.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub realised_impulse_ratio: Option<f64>,
    /// Normal and tangential relative contact velocity before impact, m/s.
    pub approach_velocity_mps: [f64; 2],
    /// The same after impact, m/s.
    pub separation_velocity_mps: [f64; 2],
    /// Per vehicle, in `vehicles` order.
    pub vehicles: Vec<CollisionVehicleOut>,
    /// Model warnings (`clamp_exceeds_mu`, `mu_sign_opposes_slip`, `slip_reversal`,
    /// `restitution_above_half`).
    pub warnings: Vec<String>,
}

/// The result of simulating a case (`crashfit.result/1`).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct CaseResult {
    /// Always `crashfit.result/1`.
    pub format: &'static str,
    /// The case's name.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The collision (two-vehicle cases).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub collision: Option<CollisionOut>,
    /// One run-out per vehicle, in `vehicles` order.
    pub vehicles: Vec<RunoutResult>,
    /// Every impact in time order: the primary impact first (two-vehicle cases), then the
    /// vehicles' impacts against the obstacles.
    pub impacts: Vec<ImpactOut>,
    /// Case-level warnings.
    pub warnings: Vec<String>,
}

/// What an entry of `impacts` is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum ImpactKind {
    /// The collision of the two vehicles (the `collision` block).
    Primary,
    /// A later contact of the two vehicles during the run-out (a secondary impact).
    Vehicle,
    /// A vehicle against a fixed obstacle.
    Obstacle,
}

/// One impact of a simulated case (`impacts[]` of `crashfit.result/1`).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ImpactOut {
    /// Time after the primary impact, s (0 for the primary impact itself).
    pub t_s: f64,
    /// `primary`, `vehicle` or `obstacle`.
    pub kind: ImpactKind,
    /// Ids of the vehicles involved: both for a vehicle–vehicle impact (`primary`, `vehicle`),
    /// one against an obstacle.
    pub vehicles: Vec<String>,
    /// Id of the obstacle (`obstacle` impacts).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub obstacle: Option<String>,
    /// Impulse point [x, y], m, world frame.
    pub point_m: [f64; 2],
    /// Direction of the contact normal, degrees CCW from +X, from the first vehicle into the other
    /// body (the second vehicle, or the obstacle).
    pub normal_deg: f64,
    /// Impulse on the other body (vehicle 2, or the obstacle) [x, y], N·s, world frame; the first
    /// vehicle receives the opposite.
    pub impulse_ns: [f64; 2],
    /// Normal and tangential relative contact velocity before the impact, m/s (normal > 0
    /// approaching).
    pub approach_velocity_mps: [f64; 2],
    /// Kinetic energy dissipated, J (≥ 0).
    pub energy_loss_j: f64,
    /// |ΔV| of each vehicle in `vehicles`, in that order, m/s.
    pub delta_v_mps: Vec<f64>,
    /// Plausibility warnings (the collision model's, and `grazing_normal`).
    pub warnings: Vec<String>,
}

fn normal_deg(n: Vec2) -> f64 {
    n.y.atan2(n.x).to_degrees()
}

/// The `impacts` list of a simulated case: the primary impact, then every secondary
/// vehicle–vehicle impact and every obstacle impact of every vehicle in time order (ties:
/// vehicle–vehicle first, then in vehicle order).
fn impacts_out(case: &Case, collision: Option<&CollisionOut>, buffers: &TrialBuffers) -> Vec<ImpactOut> {
    let mut out = Vec::new();
    if let (Some(setup), Some(c)) = (&case.collision, collision) {
        out.push(ImpactOut {
            t_s: 0.0,
            kind: ImpactKind::Primary,
            vehicles: c.vehicles.iter().map(|v| v.vehicle.clone()).collect(),
            obstacle: None,
            point_m: [setup.contact.point_m.x, setup.contact.point_m.y],
            normal_deg: normal_deg(setup.contact.normal),
            impulse_ns: c.impulse_ns,
            approach_velocity_mps: c.approach_velocity_mps,
            energy_loss_j: c.energy_loss_j,
            delta_v_mps: c.vehicles.iter().map(|v| v.delta_v_mps).collect(),
            warnings: c.warnings.clone(),
        });
    }
    let mut obstacle_impacts: Vec<(usize, &crate::motion::ObstacleImpact)> = buffers
        .runouts
        .iter()
        .enumerate()
        .take(case.motions.len())
        .flat_map(|(k, r)| r.impacts.iter().map(move |i| (k, i)))
        .collect();
    obstacle_impacts.sort_by(|a, b| a.1.t_s.total_cmp(&b.1.t_s).then(a.0.cmp(&b.0)));
    let ids: Vec<String> = case.spec.vehicles.iter().map(|v| v.id.clone()).collect();
    for i in &buffers.vehicle_impacts {
        let mut warnings: Vec<String> = i.warnings.iter().map(|w| w.as_str().to_string()).collect();
        let plane_angle = i.approach_speed_mps.abs().atan2(i.tangential_speed_mps.abs()).to_degrees();
        if plane_angle < GRAZING_ANGLE_DEG {
            warnings.push(format!(
                "grazing_normal: the relative velocity is within {plane_angle:.1}° of the contact plane"
            ));
        }
        let ke: f64 = i
            .before
            .iter()
            .zip(&case.motions)
            .map(|(b, m)| {
                0.5 * m.model.mass_kg * b.velocity_mps.norm_squared()
                    + 0.5 * m.model.yaw_inertia_kgm2 * b.yaw_rate_rps.powi(2)
            })
            .sum();
        if i.energy_loss_j > ENERGY_LOSS_LARGE_SHARE * ke {
            warnings.push(format!(
                "energy_loss_large: {:.0} J is over {:.0} % of the {ke:.0} J kinetic energy before the impact",
                i.energy_loss_j,
                100.0 * ENERGY_LOSS_LARGE_SHARE
            ));
        }
        out.push(ImpactOut {
            t_s: i.t_s,
            kind: ImpactKind::Vehicle,
            vehicles: ids.iter().take(2).cloned().collect(),
            obstacle: None,
            point_m: [i.point_m.x, i.point_m.y],
            normal_deg: normal_deg(i.normal),
            impulse_ns: [i.impulse_ns.x, i.impulse_ns.y],
            approach_velocity_mps: [i.approach_speed_mps, i.tangential_speed_mps],
            energy_loss_j: i.energy_loss_j,
            delta_v_mps: i.delta_v_mps.to_vec(),
            warnings,
        });
    }
    for (k, i) in obstacle_impacts {
        let mut warnings: Vec<String> = i.warnings.iter().map(|w| w.as_str().to_string()).collect();
        let plane_angle = i.approach_speed_mps.abs().atan2(i.tangential_speed_mps.abs()).to_degrees();
        if plane_angle < GRAZING_ANGLE_DEG {
            warnings.push(format!(
                "grazing_normal: the contact velocity is within {plane_angle:.1}° of the obstacle's surface"
            ));
        }
        out.push(ImpactOut {
            t_s: i.t_s,
            kind: ImpactKind::Obstacle,
            vehicles: vec![case.spec.vehicles[k].id.clone()],
            // A case built in code may carry obstacles its document does not list: named by index.
            obstacle: Some(
                case.spec.obstacles.get(i.obstacle).map_or_else(|| format!("#{}", i.obstacle), |o| o.id.clone()),
            ),
            point_m: [i.point_m.x, i.point_m.y],
            normal_deg: normal_deg(i.normal),
            impulse_ns: [i.impulse_ns.x, i.impulse_ns.y],
            approach_velocity_mps: [i.approach_speed_mps, i.tangential_speed_mps],
            energy_loss_j: i.energy_loss_j,
            delta_v_mps: vec![i.delta_velocity_mps.norm()],
            warnings,
        });
    }
    out
}

/// POI farther than this outside either vehicle's outline raises `poi_outside_outline`, m: the
/// same tolerance beyond which a fit penalises the evaluation.
pub use crate::evidence::POI_OUTSIDE_TOLERANCE_M;
/// Farthest the impulse point of a two-vehicle case may lie outside *both* outlines at impact, m:
/// the vehicles touch where their outlines meet, so a point this far from either body is a typing
/// or unit error, and one far enough out gives the collision a lever arm that no impulse can
/// balance. The case is refused with a problem at `/collision/point_m` (a point just outside
/// only raises the `poi_outside_outline` warning, beyond [`POI_OUTSIDE_TOLERANCE_M`]).
pub const POI_OUTSIDE_BOTH_MAX_M: f64 = 2.0;

/// The impulse point's geometry of a built two-vehicle case: a problem at `/collision/point_m`
/// when it lies more than [`POI_OUTSIDE_BOTH_MAX_M`] outside both outlines.
fn check_poi(case: &Case, problems: &mut Problems) {
    let Some(setup) = &case.collision else { return };
    let nearest = poi_outside_outlines_m(case, setup).fold(f64::INFINITY, f64::min);
    if nearest > POI_OUTSIDE_BOTH_MAX_M {
        problems.push(
            "/collision/point_m",
            format!(
                "the impulse point lies {nearest:.2} m outside the nearer vehicle's outline at impact (at most \
                 {POI_OUTSIDE_BOTH_MAX_M} m): it must be where the vehicles touch"
            ),
        );
    }
}

/// The JSON pointer (in the case document) of the input most responsible for a collision
/// failure: the named input of an invalid one; the impulse point when it lies outside an outline
/// by more than [`POI_OUTSIDE_TOLERANCE_M`] (its lever arm drives every invariant); otherwise the
/// parameter the failed invariant depends on.
pub fn collision_error_pointer(case: &Case, e: &CollisionError) -> String {
    use crate::collision::Invariant;
    let spec = &case.spec;
    let motion = |i: usize| {
        let id = spec.vehicles.get(i).map(|v| v.id.as_str()).unwrap_or("");
        spec.motion.iter().position(|m| m.vehicle == id).unwrap_or(i)
    };
    let given_normal = spec.collision.as_ref().map_or("normal_deg", |c| {
        if c.normal.is_some() {
            "normal"
        } else if c.tangent_deg.is_some() {
            "tangent_deg"
        } else {
            "normal_deg"
        }
    });
    let poi_outside = case
        .collision
        .as_ref()
        .is_some_and(|setup| poi_outside_outlines_m(case, setup).any(|d| d > POI_OUTSIDE_TOLERANCE_M));
    match e {
        CollisionError::InvalidInput { vehicle: Some(i), field, .. } => match *field {
            "mass_kg" | "yaw_inertia_kgm2" => format!("/vehicles/{i}/{field}"),
            "position_m" => format!("/motion/{}/at_impact/position_m", motion(*i)),
            "heading_rad" => format!("/motion/{}/at_impact/heading_deg", motion(*i)),
            "velocity_mps" => format!("/motion/{}/at_impact/speed_mps", motion(*i)),
            "yaw_rate_rps" => format!("/motion/{}/at_impact/yaw_rate_dps", motion(*i)),
            _ => format!("/vehicles/{i}"),
        },
        CollisionError::InvalidInput { vehicle: None, field, .. } => match *field {
            "point_m" | "restitution" | "impulse_ratio" => format!("/collision/{field}"),
            "normal" => format!("/collision/{given_normal}"),
            "fraction_of_critical" => "/collision/impulse_ratio/fraction_of_critical".into(),
            _ => "/collision".into(),
        },
        _ if poi_outside => "/collision/point_m".into(),
        CollisionError::Invalid(v) if v.contains(Invariant::NormalRestitution) => "/collision/restitution".into(),
        CollisionError::Invalid(v)
            if (v.contains(Invariant::TangentialVelocity)
                || v.contains(Invariant::NoSlipReversal)
                || v.contains(Invariant::SlidingEnergy)
                || v.contains(Invariant::EnergyGain)) =>
        {
            "/collision/impulse_ratio".into()
        }
        CollisionError::Degenerate { .. } => format!("/collision/{given_normal}"),
        _ => "/collision".into(),
    }
}

/// The checks of a valid case that need its collision computed: the impulse, and the §2.5
/// invariants. A failure is a problem at [`collision_error_pointer`]. `crashfit check` runs this,
/// so that it refuses what `simulate` would.
pub fn check_collision(case: &Case, problems: &mut Problems) {
    if let Some(setup) = &case.collision {
        if let Err(e) = crate::pipeline::apply_collision(case, setup) {
            problems.push(collision_error_pointer(case, &e), format!("collision: {e}"));
        }
    }
}

/// Contact planes within this angle of the relative velocity raise `grazing_normal`, degrees.
pub const GRAZING_ANGLE_DEG: f64 = 10.0;
/// Energy loss below this share of the most a plastic sticking impact could dissipate
/// (½·VᵀMV) raises `energy_loss_small`.
pub const ENERGY_LOSS_SMALL_SHARE: f64 = 0.05;
/// Energy loss above this share of the pre-impact kinetic energy raises `energy_loss_large`.
pub const ENERGY_LOSS_LARGE_SHARE: f64 = 0.9;

/// Plausibility warnings on the collision geometry and energy (not errors).
fn collision_warnings(case: &Case, setup: &CollisionSetup, outcome: &Outcome) -> Vec<String> {
    let mut warnings = Vec::new();
    for (spec, outside) in case.spec.vehicles.iter().zip(poi_outside_outlines_m(case, setup)) {
        if outside > POI_OUTSIDE_TOLERANCE_M {
            warnings.push(format!(
                "poi_outside_outline: the impulse point lies {outside:.2} m outside {}'s outline",
                spec.id
            ));
        }
    }
    let (vn, vt) = (outcome.normal_velocity_mps, outcome.tangential_velocity_mps);
    let plane_angle = vn.abs().atan2(vt.abs()).to_degrees();
    if vn.hypot(vt) > 0.0 && plane_angle < GRAZING_ANGLE_DEG {
        warnings.push(format!(
            "grazing_normal: the relative velocity is within {plane_angle:.1}° of the contact plane (normal nearly perpendicular to it)"
        ));
    }
    if outcome.regime == Regime::Separating {
        warnings.push("separating: the contact points are not approaching; no impulse was applied".into());
        return warnings;
    }
    let bodies = [collision_body(&case.motions[0]), collision_body(&case.motions[1])];
    let ke: f64 = bodies
        .iter()
        .map(|b| 0.5 * b.mass_kg * b.velocity_mps.norm_squared() + 0.5 * b.yaw_inertia_kgm2 * b.yaw_rate_rps.powi(2))
        .sum();
    // ½·VᵀMV = ½·S·V with S the sticking impulse MV: the plastic (e = 0) sticking loss.
    let plastic_loss = 0.5 * (outcome.sticking_normal_ns * vn + outcome.sticking_tangential_ns * vt);
    if outcome.energy_loss_j < ENERGY_LOSS_SMALL_SHARE * plastic_loss {
        warnings.push(format!(
            "energy_loss_small: {:.0} J is under {:.0} % of the {plastic_loss:.0} J a plastic sticking impact would dissipate",
            outcome.energy_loss_j,
            100.0 * ENERGY_LOSS_SMALL_SHARE
        ));
    }
    if outcome.energy_loss_j > ENERGY_LOSS_LARGE_SHARE * ke {
        warnings.push(format!(
            "energy_loss_large: {:.0} J is over {:.0} % of the {ke:.0} J kinetic energy before impact",
            outcome.energy_loss_j,
            100.0 * ENERGY_LOSS_LARGE_SHARE
        ));
    }
    warnings
}

fn collision_out(case: &Case, outcome: &Outcome) -> CollisionOut {
    let vehicles = case
        .spec
        .vehicles
        .iter()
        .zip(&case.motions)
        .zip(&outcome.vehicles)
        .map(|((spec, m), o)| {
            let speed = o.velocity_mps.norm();
            CollisionVehicleOut {
                vehicle: spec.id.clone(),
                impact_speed_mps: m.state.velocity_mps.norm(),
                speed_mps: speed,
                speed_kmh: crate::units::mps_to_kmh(speed),
                speed_mph: crate::units::mps_to_mph(speed),
                course_deg: o.velocity_mps.y.atan2(o.velocity_mps.x).to_degrees(),
                yaw_rate_dps: o.yaw_rate_rps.to_degrees(),
                delta_v_mps: o.delta_v_mps,
                delta_v_longitudinal_mps: o.delta_velocity_body_mps.x,
                delta_v_lateral_mps: o.delta_velocity_body_mps.y,
                pdof_deg: o.pdof_deg,
                clock: o.clock,
                ees_mps: o.ees_mps,
            }
        })
        .collect();
    CollisionOut {
        model: outcome.model.as_str(),
        regime: outcome.regime,
        impulse_ns: [outcome.impulse_ns.x, outcome.impulse_ns.y],
        impulse_normal_ns: outcome.impulse_normal_ns,
        impulse_tangential_ns: outcome.impulse_tangential_ns,
        energy_loss_j: outcome.energy_loss_j,
        crush_energy_j: outcome.crush_energy_j,
        sliding_energy_j: outcome.sliding_energy_j,
        required_impulse_ratio: outcome.required_ratio,
        critical_impulse_ratio: outcome.critical_ratio,
        realised_impulse_ratio: outcome.realised_ratio,
        approach_velocity_mps: [outcome.normal_velocity_mps, outcome.tangential_velocity_mps],
        separation_velocity_mps: [outcome.post_normal_velocity_mps, outcome.post_tangential_velocity_mps],
        vehicles,
        warnings: outcome.warnings.iter().map(|w| w.as_str().to_string()).collect(),
    }
}

/// Simulate a validated case at its own settings through the [pipeline](crate::pipeline) and
/// assemble `crashfit.result/1`: the collision block and its warnings, and each vehicle's run-out.
pub fn simulate_case(case: &Case) -> Result<CaseResult, CaseError> {
    let mut buffers = TrialBuffers::default();
    let trial = simulate_trial(case, &case.settings, &mut buffers).map_err(|e| match e {
        TrialError::Collision(e) => CaseError::Collision(e),
        TrialError::Runout { vehicle, source } => {
            CaseError::Numeric { vehicle: case.spec.vehicles[vehicle].id.clone(), source }
        }
    })?;
    let (collision, warnings) = match (&case.collision, &trial.collision) {
        (Some(setup), Some(outcome)) => (Some(collision_out(case, outcome)), collision_warnings(case, setup, outcome)),
        _ => (None, Vec::new()),
    };
    let mut warnings = warnings;
    for (spec, summary) in case.spec.vehicles.iter().zip(&trial.runouts) {
        if summary.impact_cap_reached {
            warnings.push(format!(
                "obstacle_impact_cap: {} reached {MAX_OBSTACLE_IMPACTS} obstacle impacts; later contacts were \
                 resolved as plastic resting contacts",
                spec.id
            ));
        }
        if summary.wheel_paths_truncated {
            warnings.push(format!(
                "wheel_path_cap: {} reached {MAX_WHEEL_PATH_POINTS} points on a wheel path; its later travel \
                 leaves no tyre marks",
                spec.id
            ));
        }
    }
    if trial.joint.is_some_and(|j| j.cap_reached) {
        warnings.push(format!(
            "vehicle_impact_cap: the vehicles reached {MAX_VEHICLE_IMPACTS} secondary impacts; later contacts \
             were resolved as plastic resting contacts"
        ));
    }
    let mut impacts = impacts_out(case, collision.as_ref(), &buffers);
    // Time order; the primary impact (t = 0) stays first.
    impacts.sort_by(|a, b| {
        a.t_s.total_cmp(&b.t_s).then((a.kind != ImpactKind::Primary).cmp(&(b.kind != ImpactKind::Primary)))
    });
    let vehicles = case
        .spec
        .vehicles
        .iter()
        .zip(&case.motions)
        .zip(trial.runouts.iter().zip(&buffers.runouts))
        .map(|((spec, m), (summary, runout))| RunoutResult::new(&spec.id, &m.model, case.friction, summary, runout))
        .collect();
    Ok(CaseResult { format: RESULT_FORMAT, name: case.spec.name.clone(), collision, vehicles, impacts, warnings })
}

/// Parse and validate a case given as JSON text, with every problem in one answer (unknown keys
/// together with the value problems of the rest), as `POST /v1/simulate` reports them.
pub fn case_from_json(text: &str) -> Result<Case, Problems> {
    let (spec, mut problems) = crate::validate::parse_collecting::<CaseSpec>(text)?;
    match Case::try_from(spec) {
        Ok(case) if problems.is_empty() => Ok(case),
        Ok(_) => Err(problems),
        Err(more) => {
            problems.0.extend(more.0);
            Err(problems)
        }
    }
}

/// Parse, validate and simulate a case given as JSON text.
pub fn simulate_case_json(text: &str) -> Result<CaseResult, CaseError> {
    let case = case_from_json(text).map_err(CaseError::Invalid)?;
    simulate_case(&case)
}
