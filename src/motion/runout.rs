//! The run-out integrator: fixed-step RK4 from the post-impact state to rest (physics.md §7), or
//! an error-controlled embedded Runge–Kutta pair for searches and studies (physics.md §7).

use crate::geom::{rotate, Vec2};
use crate::motion::controls::Controls;
use crate::motion::model::{
    derivative, idx, StageInputs, StageReport, State, Steer, VehicleModel, LOAD_CONVERGENCE_MPS2, LOAD_ITERATIONS,
    N_STATES,
};
use crate::motion::obstacle::{
    clearance_bound_m, contact_impulse, deepest_m, probe, vehicle_body, Obstacle, ObstacleImpact, CONTACT_SLOP_M,
    LANDING_ITERATIONS, MAX_NEAR_TRAVEL_M, MAX_OBSTACLE_IMPACTS, MIN_LANDING_STEP_S, RESTING_ACCELERATION_MPS2,
    RESTING_APPROACH_MPS,
};
use crate::motion::summary::{RunoutState, RunoutSummary};

/// Rest threshold v_rest on the CG speed and on |ω|·ρ_max, m/s.
pub const REST_SPEED_MPS: f64 = 0.01;
/// Consecutive accepted steps below [`REST_SPEED_MPS`] that declare rest.
pub const REST_STEPS: u32 = 5;
/// Wheel-path sampling distance, m of that wheel's travel.
pub const WHEEL_PATH_SPACING_M: f64 = 0.05;
/// Most points one wheel's path may hold in one run-out: 2.5 km of travel at
/// [`WHEEL_PATH_SPACING_M`], far beyond any run-out to rest, and about 2 MB. A trial whose wheels
/// slide or spin through more (a pathological vehicle in a fit's search, say) stops recording
/// there rather than growing without bound; [`RunoutSummary::wheel_paths_truncated`] says so.
pub const MAX_WHEEL_PATH_POINTS: usize = 50_000;

/// Numerical settings of a run-out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunoutSettings {
    /// RK4 step dt, s. Default 0.001 (1 ms); valid [1e-5, 0.002]. Steps are shortened to end on
    /// steering-programme breakpoints.
    pub time_step_s: f64,
    /// Simulated-time limit t_max, s; a vehicle still moving then is reported as not at rest.
    /// Default 30; valid (0, 120].
    pub max_time_s: f64,
    /// Quasi-static load transfer from CG height (true, default) or static loads (false).
    pub load_transfer: bool,
    /// Rolling-resistance floor b_min applied to every brake factor. Default 0.01; valid [0, 1].
    pub min_brake_factor: f64,
    /// Interval between stored trajectory samples, s. Default 0.01; valid [dt, 1].
    pub trajectory_interval_s: f64,
    /// How the run-out is integrated. Default [`Integrator::Rk4`] at `time_step_s`.
    pub integrator: Integrator,
    /// Store the wheels' contact paths (the tyre marks) in [`RunoutBuffers::wheel_paths`].
    /// Default true; searches and studies whose evidence has no tyre marks turn it off, as the
    /// paths are then never read (the paths stay empty).
    pub record_wheel_paths: bool,
    /// Run the two vehicles of a collision out together, with secondary impacts between them
    /// (physics.md §14). Default true; false runs them out independently, each as if the other
    /// were not there. A run-out of one vehicle ignores it.
    pub secondary_impacts: bool,
}

/// The run-out's time integration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Integrator {
    /// Classical RK4 at the fixed step `time_step_s` (physics.md §7; the reference).
    Rk4,
    /// Bogacki–Shampine 3(2) with step-size control: each step's local error estimate must stay
    /// below `tolerance_m` in position (and the matching heading, velocity and yaw-rate bounds,
    /// see [`adaptive_error_scale`]). Steps run from [`ADAPTIVE_MIN_STEP_S`] to
    /// [`ADAPTIVE_MAX_STEP_S`]; the first is `time_step_s`. Trajectory samples and wheel paths
    /// between step ends come from cubic Hermite interpolation.
    Adaptive {
        /// Local error bound per step on the CG position, m.
        tolerance_m: f64,
    },
}

/// Shortest adaptive step, s: a step this short is accepted whatever its error estimate (it only
/// binds at force discontinuities such as a wheel locking).
pub const ADAPTIVE_MIN_STEP_S: f64 = 1e-4;
/// Safety factors of the step-size rule h·safety·error^(−1/3): after an accepted step 0.8, which
/// keeps the next step clear of rejection (fewer rejected steps than 0.9 for the same accuracy),
/// and after a rejected one the customary 0.9.
const ACCEPT_SAFETY: f64 = 0.8;
const REJECT_SAFETY: f64 = 0.9;
/// Longest adaptive step, s.
pub const ADAPTIVE_MAX_STEP_S: f64 = 0.05;
/// The adaptive integrator converges the loads of every stage (physics.md §6.2), stopping once a
/// pass moves the accelerations by less than this, m/s² (the loads by about 0.3 N).
pub const ADAPTIVE_LOAD_TOLERANCE_MPS2: f64 = 1e-3;

impl Default for RunoutSettings {
    fn default() -> Self {
        Self {
            time_step_s: 0.001,
            max_time_s: 30.0,
            load_transfer: true,
            min_brake_factor: 0.01,
            trajectory_interval_s: 0.01,
            integrator: Integrator::Rk4,
            record_wheel_paths: true,
            secondary_impacts: true,
        }
    }
}

/// A vehicle's state just after impact, world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InitialState {
    /// CG position, m.
    pub position_m: Vec2,
    /// Heading ψ, rad, CCW from +X.
    pub heading_rad: f64,
    /// CG velocity, m/s.
    pub velocity_mps: Vec2,
    /// Yaw rate ω, rad/s, CCW positive.
    pub yaw_rate_rps: f64,
}

/// One stored trajectory sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrajectorySample {
    /// Time after impact, s.
    pub t_s: f64,
    /// CG position, m.
    pub position_m: Vec2,
    /// Heading, rad, unwrapped.
    pub heading_rad: f64,
    /// CG velocity, m/s.
    pub velocity_mps: Vec2,
    /// Yaw rate, rad/s.
    pub yaw_rate_rps: f64,
    /// Front road-wheel angle, rad (left positive).
    pub road_wheel_rad: f64,
    /// Cumulative friction work at this instant, J.
    pub friction_work_j: f64,
}

/// One point of a wheel's contact path.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelPathPoint {
    /// Contact position, m, world frame.
    pub position_m: Vec2,
    /// Time after impact, s.
    pub t_s: f64,
    /// Whether the wheel is leaving a tyre mark here (physics.md §7 mark rule).
    pub marking: bool,
    /// Mark intensity, 0..2 (1 for a locked wheel at static load).
    pub intensity: f64,
}

/// Reusable output storage for run-outs. Kept between runs so that the integration loop does not
/// allocate once the buffers have grown to size (the optimizer reuses one per thread).
#[derive(Clone, Debug, Default)]
pub struct RunoutBuffers {
    /// Decimated trajectory, including the first and last state.
    pub trajectory: Vec<TrajectorySample>,
    /// Per wheel ([`crate::vehicle::Wheel::ALL`] order): contact path sampled every
    /// [`WHEEL_PATH_SPACING_M`] of travel and at every change of mark state.
    pub wheel_paths: [Vec<WheelPathPoint>; 4],
    /// The impacts against fixed obstacles, in time order.
    pub impacts: Vec<ObstacleImpact>,
}

impl RunoutBuffers {
    fn reset(&mut self, settings: &RunoutSettings) {
        let samples = (settings.max_time_s / settings.trajectory_interval_s).ceil() as usize + 3;
        self.trajectory.clear();
        self.trajectory.reserve(samples);
        for path in &mut self.wheel_paths {
            path.clear();
        }
        self.impacts.clear();
    }
}

/// The run-out failed numerically.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum RunoutError {
    /// A state became NaN or infinite.
    #[error("the run-out produced a non-finite state at t = {time_s} s (invalid_numeric)")]
    InvalidNumeric {
        /// Simulated time of the failure, s.
        time_s: f64,
    },
    /// A secondary impulse between the two vehicles failed a §2.5 invariant or was degenerate.
    #[error("the secondary impact between the vehicles at t = {time_s} s could not be resolved")]
    VehicleImpact {
        /// Simulated time of the failure, s.
        time_s: f64,
    },
    /// An impulse against an obstacle failed a §2.5 invariant or was degenerate.
    #[error("the impact against obstacle {obstacle} at t = {time_s} s could not be resolved")]
    ObstacleImpact {
        /// Simulated time of the failure, s.
        time_s: f64,
        /// Index of the obstacle.
        obstacle: usize,
    },
}

/// Simulate one vehicle from its post-impact state to rest or t_max.
///
/// Pure function of its arguments; `buffers` only receives the trajectory and wheel paths. Each
/// accepted step is taken by the integrator's stepper (`rk4_step` or `AdaptiveStepper`);
/// sampling (`TrajectorySampler`, `PathRecorder`) and the rest rule (`RestDetector`) are the
/// same for both.
pub fn simulate_runout(
    vehicle: &VehicleModel,
    friction: f64,
    initial: &InitialState,
    controls: &Controls,
    settings: &RunoutSettings,
    buffers: &mut RunoutBuffers,
) -> Result<RunoutSummary, RunoutError> {
    simulate_runout_with(vehicle, friction, initial, controls, settings, &[], buffers)
}

/// As [`simulate_runout`], among fixed `obstacles` (physics.md §12): steps are landed on each
/// contact and the contact's impulse applied there; the impacts go to
/// [`RunoutBuffers::impacts`]. With no obstacles this is exactly [`simulate_runout`].
pub fn simulate_runout_with(
    vehicle: &VehicleModel,
    friction: f64,
    initial: &InitialState,
    controls: &Controls,
    settings: &RunoutSettings,
    obstacles: &[Obstacle],
    buffers: &mut RunoutBuffers,
) -> Result<RunoutSummary, RunoutError> {
    let mut stepper = RunoutStepper::new(vehicle, friction, initial, controls, settings, obstacles, buffers)?;
    while stepper.advance(f64::INFINITY, buffers)? {}
    Ok(stepper.finish(buffers))
}

/// One vehicle's run-out taken one accepted step at a time (physics.md §7, §14): the state, the
/// step clock, the integrator's step control, the trajectory sampler, the wheel-path recorder,
/// the rest rule and the obstacle contacts. [`simulate_runout_with`] is a loop over
/// [`RunoutStepper::advance`]; the joint run-out of two vehicles ([`crate::motion::joint`])
/// drives two of them on one clock with [`RunoutStepper::propose`], [`RunoutStepper::retake_to`]
/// and [`RunoutStepper::commit`].
pub struct RunoutStepper<'a> {
    vehicle: &'a VehicleModel,
    settings: &'a RunoutSettings,
    inputs: StageInputs<'a>,
    steering: RoadWheel<'a>,
    y: State,
    start: RunoutState,
    clock: StepClock<'a>,
    adaptive: Option<AdaptiveStepper>,
    recorder: PathRecorder,
    sampler: TrajectorySampler,
    rest: RestDetector,
    accelerations: AccelerationHistory,
    report: StageReport,
    t: f64,
    steps: u64,
    rest_reached: bool,
    ended: bool,
    peak_yaw: f64,
    wheel_lift: bool,
    contacts: Contacts<'a>,
    /// The current step's first stage and extrapolation, once [`Self::begin`] ran at this state.
    begun: Option<StepStart>,
}

/// What the start of a step fixed: its first stage and the accelerations' extrapolation.
struct StepStart {
    k1: State,
    extrapolation: Extrapolation,
}

/// A step proposed by [`RunoutStepper::propose`] (or retaken shorter by
/// [`RunoutStepper::retake_to`]), not yet taken: [`RunoutStepper::commit`] takes it.
#[derive(Clone, Copy)]
pub struct ProposedStep {
    y: State,
    t_next: f64,
    trial: Option<TrialStep>,
    report: StageReport,
    near: bool,
}

impl ProposedStep {
    /// Time at the step's end, s.
    pub fn end_time_s(&self) -> f64 {
        self.t_next
    }

    /// CG position and heading at the step's end.
    pub fn pose(&self) -> (Vec2, f64) {
        (Vec2::new(self.y[idx::X], self.y[idx::Y]), self.y[idx::PSI])
    }
}

impl<'a> RunoutStepper<'a> {
    /// A run-out from `initial`; `buffers` are cleared for its record.
    pub fn new(
        vehicle: &'a VehicleModel,
        friction: f64,
        initial: &InitialState,
        controls: &'a Controls,
        settings: &'a RunoutSettings,
        obstacles: &'a [Obstacle],
        buffers: &mut RunoutBuffers,
    ) -> Result<Self, RunoutError> {
        buffers.reset(settings);
        let inputs = StageInputs {
            vehicle,
            friction,
            brake_factors: controls.brake_factors.with_floor(settings.min_brake_factor).0,
            load_transfer: settings.load_transfer,
            rolling_hints: [f64::NAN; 4],
            load_tolerance_mps2: match settings.integrator {
                Integrator::Rk4 => LOAD_CONVERGENCE_MPS2,
                Integrator::Adaptive { .. } => ADAPTIVE_LOAD_TOLERANCE_MPS2,
            },
            exact_loads: matches!(settings.integrator, Integrator::Adaptive { .. }),
        };
        let y = state_vector(initial);
        let start = RunoutState::from_state(&y);
        if !y.iter().all(|v| v.is_finite()) {
            return Err(RunoutError::InvalidNumeric { time_s: 0.0 });
        }
        let dt = settings.time_step_s;
        Ok(Self {
            vehicle,
            settings,
            inputs,
            steering: RoadWheel { vehicle, controls },
            y,
            start,
            clock: StepClock { breakpoints: controls.steering.points(), next: 0, dt, t_max: settings.max_time_s },
            adaptive: match settings.integrator {
                Integrator::Adaptive { tolerance_m } => Some(AdaptiveStepper::new(tolerance_m, vehicle, dt)),
                Integrator::Rk4 => None,
            },
            recorder: PathRecorder::default(),
            sampler: TrajectorySampler {
                next_t_s: 0.0,
                interval_s: settings.trajectory_interval_s,
                slack_s: 1e-9 * dt,
            },
            rest: RestDetector { radius_m: vehicle.max_wheel_radius_m, count: 0 },
            accelerations: AccelerationHistory::default(),
            report: StageReport::default(),
            t: 0.0,
            steps: 0,
            rest_reached: false,
            ended: false,
            peak_yaw: y[idx::OMEGA].abs(),
            wheel_lift: false,
            contacts: Contacts {
                obstacles,
                resting: 0,
                resting_steps: 0,
                touching: 0,
                cap_reached: false,
                energy_loss_j: 0.0,
            },
            begun: None,
        })
    }

    /// Take one accepted step ending no later than `t_cap` (also shortened to land on obstacle
    /// contacts, steering breakpoints and t_max). Returns whether the run-out goes on: false once
    /// the vehicle is at rest or t_max is reached.
    pub fn advance(&mut self, t_cap: f64, buffers: &mut RunoutBuffers) -> Result<bool, RunoutError> {
        if !self.begin(buffers) {
            return Ok(false);
        }
        let step = self.propose(t_cap);
        self.commit(step, buffers)?;
        Ok(!self.rest_reached)
    }

    /// Start a step at the current state (first stage, the samples due here); false when the
    /// run-out has ended (at rest, or t_max reached). Idempotent until the step is committed.
    pub fn begin(&mut self, buffers: &mut RunoutBuffers) -> bool {
        if self.ended || self.rest_reached {
            return false;
        }
        if self.begun.is_some() {
            return true;
        }
        let (t, y) = (self.t, self.y);
        let delta0 = self.steering.angle_at(t);
        let first_stage = self.adaptive.as_mut().and_then(|a| a.first_stage.take());
        let (k1, a_start) = match first_stage {
            Some(k) => k,
            None => derivative(
                &self.inputs,
                &y,
                Steer::new(delta0),
                self.accelerations.guess,
                LOAD_ITERATIONS,
                Some(&mut self.report),
            ),
        };
        let extrapolation = self.accelerations.extrapolate_from(a_start);
        // Warm-start the rolling-speed solves of this step's later stages and of the next step's
        // first stage from the solution at this accepted state (physics.md §5.2).
        self.inputs.rolling_hints = self.report.rolling_ratio;
        self.wheel_lift |= self.report.wheel_lift;
        if self.settings.record_wheel_paths {
            self.recorder.record(self.vehicle, &y, t, &self.report, buffers);
        }
        if self.sampler.due(t) {
            buffers.trajectory.push(sample(&y, t, delta0));
            self.sampler.advance();
        }
        let dt = self.settings.time_step_s;
        if t >= self.settings.max_time_s - 1e-9 * dt {
            self.ended = true;
            return false;
        }
        self.clock.pass_breakpoints_up_to(t);
        self.begun = Some(StepStart { k1, extrapolation });
        true
    }

    /// The step the integrator takes from the current state, ending no later than `t_cap`, not
    /// yet taken. [`Self::begin`] must have returned true.
    pub fn propose(&mut self, t_cap: f64) -> ProposedStep {
        let start = self.begun.as_ref().expect("begin() before propose()");
        let (vehicle, obstacles) = (self.vehicle, self.contacts.obstacles);
        let (inputs, steering, clock, t, y) = (&self.inputs, &self.steering, &self.clock, self.t, &self.y);
        let (k1, extrapolation) = (&start.k1, &start.extrapolation);
        let dt = self.settings.time_step_s;
        // Near an obstacle, steps are short enough that no outline point travels more than
        // MAX_NEAR_TRAVEL_M, and each is landed on the contact it would step through.
        let near_limit = self.contacts.step_limit(vehicle, y, self.adaptive.as_ref().map_or(dt, |a| a.h_trial));
        let deepest = |y: &State| {
            deepest_m(&vehicle.outline, obstacles, Vec2::new(y[idx::X], y[idx::Y]), y[idx::PSI], CONTACT_SLOP_M)
        };
        let mut report = self.report;
        let (y_next, t_next, trial) = match self.adaptive.as_mut() {
            None => {
                let t_end = clock.step_end(t, near_limit.map_or(dt, |h| h.min(dt))).min(t_cap);
                let first = rk4_step(inputs, y, k1, t, t_end, steering, extrapolation);
                if near_limit.is_some() {
                    let retake = |h: f64| rk4_step(inputs, y, k1, t, t + h, steering, extrapolation);
                    let (y_end, h) = land(t_end - t, first, |s| s, retake, deepest);
                    (y_end, if h == t_end - t { t_end } else { t + h }, None)
                } else {
                    (first, t_end, None)
                }
            }
            Some(stepper) => {
                let start_report = self.report;
                let (mut accepted, mut t_next) = stepper.step(
                    inputs,
                    y,
                    k1,
                    t,
                    clock,
                    steering,
                    extrapolation,
                    near_limit.unwrap_or(f64::INFINITY),
                    t_cap,
                    &mut report,
                );
                if near_limit.is_some() {
                    let scale = stepper.error_scale;
                    let retake = |h: f64| {
                        let mut scratch = start_report;
                        bogacki_shampine_step(inputs, y, k1, h, steering, t, extrapolation, &scale, &mut scratch)
                    };
                    let h0 = t_next - t;
                    let (_, h) = land(h0, accepted, |s| &s.y, retake, deepest);
                    if h != h0 {
                        // Take the landed step once more, filling the report the next step reads.
                        accepted =
                            bogacki_shampine_step(inputs, y, k1, h, steering, t, extrapolation, &scale, &mut report);
                        t_next = t + h;
                    }
                }
                (accepted.y, t_next, Some(accepted))
            }
        };
        ProposedStep { y: y_next, t_next, trial, report, near: near_limit.is_some() }
    }

    /// The step `step` taken once more, ending at `t_end_s` (before its own end: landing on a
    /// contact, or on the other vehicle's step end).
    pub fn retake_to(&self, step: &ProposedStep, t_end_s: f64) -> ProposedStep {
        let start = self.begun.as_ref().expect("begin() before retake_to()");
        let (t, y) = (self.t, &self.y);
        match self.adaptive.as_ref() {
            None => {
                let y_end = rk4_step(&self.inputs, y, &start.k1, t, t_end_s, &self.steering, &start.extrapolation);
                ProposedStep { y: y_end, t_next: t_end_s, ..*step }
            }
            Some(stepper) => {
                let mut report = self.report;
                let accepted = bogacki_shampine_step(
                    &self.inputs,
                    y,
                    &start.k1,
                    t_end_s - t,
                    &self.steering,
                    t,
                    &start.extrapolation,
                    &stepper.error_scale,
                    &mut report,
                );
                ProposedStep { y: accepted.y, t_next: t_end_s, trial: Some(accepted), report, near: step.near }
            }
        }
    }

    /// Take `step`: the samples and wheel-path points inside it, the obstacle contacts at its
    /// end, the rest rule.
    pub fn commit(&mut self, step: ProposedStep, buffers: &mut RunoutBuffers) -> Result<(), RunoutError> {
        let start = self.begun.take().expect("begin() before commit()");
        let (t, t_next) = (self.t, step.t_next);
        if let (Some(stepper), Some(accepted)) = (self.adaptive.as_mut(), step.trial.as_ref()) {
            let start_report = self.report;
            let h = t_next - t;
            let dense = Hermite { y0: &self.y, f0: &start.k1, y1: &accepted.y, f1: &accepted.f_end, t0: t, h };
            while self.sampler.due_before(t_next) {
                let ts = self.sampler.next_t_s;
                buffers.trajectory.push(sample(&dense.at(ts), ts, self.steering.angle_at(ts)));
                self.sampler.advance();
            }
            // Wheel paths between the step ends: candidates every quarter spacing, so that a
            // point is stored within a quarter spacing of where the fixed step would store it.
            if self.settings.record_wheel_paths && !self.recorder.truncated {
                let travel =
                    (0..4).map(|k| accepted.y[idx::S_WHEEL + k] - self.y[idx::S_WHEEL + k]).fold(0.0f64, f64::max);
                let pieces = (4.0 * travel / WHEEL_PATH_SPACING_M).ceil().min(4000.0) as usize;
                for j in 1..pieces {
                    let tj = t + h * j as f64 / pieces as f64;
                    self.recorder.record(self.vehicle, &dense.at(tj), tj, &start_report, buffers);
                }
            }
            stepper.first_stage = Some((accepted.f_end, accepted.a_end));
            self.report = step.report;
        }
        self.accelerations.accept_step(&start.extrapolation, t_next - t);
        let t_prev = t;
        self.y = step.y;
        self.t = t_next;
        self.steps += 1;
        let y = &mut self.y;
        if !y.iter().all(|v| v.is_finite()) {
            return Err(RunoutError::InvalidNumeric { time_s: t_next });
        }
        if step.near && self.contacts.resolve(self.vehicle, y, t_next, t_next - t_prev, &mut buffers.impacts)? {
            // The impulse changed the state: the next step starts from a fresh first stage.
            if let Some(stepper) = self.adaptive.as_mut() {
                stepper.first_stage = None;
            }
        }
        self.peak_yaw = self.peak_yaw.max(y[idx::OMEGA].abs());
        if self.rest.at_rest_after(y) {
            y[idx::VX] = 0.0;
            y[idx::VY] = 0.0;
            y[idx::OMEGA] = 0.0;
            self.rest_reached = true;
        }
        Ok(())
    }

    /// Time of the current state, s.
    pub fn time_s(&self) -> f64 {
        self.t
    }

    /// The run-out is over for good: t_max was reached.
    pub fn ended(&self) -> bool {
        self.ended
    }

    /// The vehicle is at rest (it may still be struck and resume, [`Self::resume_at`]).
    pub fn at_rest(&self) -> bool {
        self.rest_reached
    }

    /// The vehicle moves on: neither at rest nor past t_max.
    pub fn moving(&self) -> bool {
        !self.ended && !self.rest_reached
    }

    /// The current rigid-body state: CG position, heading, CG velocity, yaw rate.
    pub fn body_state(&self) -> InitialState {
        let y = &self.y;
        InitialState {
            position_m: Vec2::new(y[idx::X], y[idx::Y]),
            heading_rad: y[idx::PSI],
            velocity_mps: Vec2::new(y[idx::VX], y[idx::VY]),
            yaw_rate_rps: y[idx::OMEGA],
        }
    }

    /// The length of the step the integrator tries next, s (the adaptive trial step, or the fixed
    /// RK4 step): a step taken now ends no later than this after [`Self::time_s`].
    pub fn next_step_s(&self) -> f64 {
        self.adaptive.as_ref().map_or(self.settings.time_step_s, |a| a.h_trial)
    }

    /// An upper bound on the speed of any outline point now, m/s: |v| + |ω|·(outline radius).
    pub fn outline_speed_bound_mps(&self) -> f64 {
        let y = &self.y;
        y[idx::VX].hypot(y[idx::VY]) + y[idx::OMEGA].abs() * self.vehicle.outline.radius_m()
    }

    /// A vehicle at rest since an earlier time is set going again at `t_s` (it is struck there):
    /// its trajectory is filled with the resting pose up to `t_s`, the rest rule restarts, and
    /// the run-out goes on from `t_s`. Nothing happens to a vehicle not at rest or past t_max.
    pub fn resume_at(&mut self, t_s: f64, buffers: &mut RunoutBuffers) {
        if !self.rest_reached || self.ended {
            return;
        }
        let delta = self.steering.angle_at(self.t);
        while self.sampler.due_before(t_s) {
            buffers.trajectory.push(sample(&self.y, self.sampler.next_t_s, delta));
            self.sampler.advance();
        }
        self.t = self.t.max(t_s);
        self.rest_reached = false;
        self.rest.count = 0;
        self.begun = None;
        if let Some(stepper) = self.adaptive.as_mut() {
            stepper.first_stage = None;
        }
    }

    /// Set the velocity and yaw rate (an impulse between steps). The rest rule reads the new
    /// state at the next step's end, so a plastic impulse that only removes an approach does not
    /// keep a vehicle pressed against the other from coming to rest.
    pub fn set_velocity(&mut self, velocity_mps: Vec2, yaw_rate_rps: f64) {
        self.y[idx::VX] = velocity_mps.x;
        self.y[idx::VY] = velocity_mps.y;
        self.y[idx::OMEGA] = yaw_rate_rps;
        self.peak_yaw = self.peak_yaw.max(yaw_rate_rps.abs());
        self.invalidate();
    }

    /// Move the CG by `offset_m` (a position correction between steps; no velocity changes).
    pub fn translate(&mut self, offset_m: Vec2) {
        self.y[idx::X] += offset_m.x;
        self.y[idx::Y] += offset_m.y;
        self.invalidate();
    }

    fn invalidate(&mut self) {
        debug_assert!(self.begun.is_none(), "state changed inside a step");
        if let Some(stepper) = self.adaptive.as_mut() {
            stepper.first_stage = None;
        }
    }

    /// Close the record with the final state and summarise the run-out.
    pub fn finish(mut self, buffers: &mut RunoutBuffers) -> RunoutSummary {
        let (t, y) = (self.t, self.y);
        let delta_end = self.steering.angle_at(t);
        derivative(
            &self.inputs,
            &y,
            Steer::new(delta_end),
            self.accelerations.guess,
            LOAD_ITERATIONS,
            Some(&mut self.report),
        );
        if self.settings.record_wheel_paths {
            self.recorder.finish(self.vehicle, &y, t, &self.report, buffers);
        }
        if buffers.trajectory.last().is_none_or(|s| s.t_s < t) {
            buffers.trajectory.push(sample(&y, t, delta_end));
        }
        RunoutSummary {
            rest_reached: self.rest_reached,
            end_time_s: t,
            start: self.start,
            end: RunoutState::from_state(&y),
            peak_yaw_rate_rps: self.peak_yaw,
            wheel_lift: self.wheel_lift,
            steps: self.steps,
            obstacle_impacts: buffers.impacts.len(),
            resting_contacts: self.contacts.resting,
            resting_contact_steps: self.contacts.resting_steps,
            impact_cap_reached: self.contacts.cap_reached,
            wheel_paths_truncated: self.recorder.truncated,
            obstacle_energy_loss_j: self.contacts.energy_loss_j,
        }
    }
}

/// The run-out's contacts with the fixed obstacles (physics.md §12).
struct Contacts<'a> {
    obstacles: &'a [Obstacle],
    /// Resting contacts: spells of steps in contact with one obstacle during which its approach
    /// was removed (plastic impulses, not recorded as impacts).
    resting: u64,
    /// Steps at whose end a resting contact's approach was removed (the wall's normal force,
    /// discretised).
    resting_steps: u64,
    /// Bit i: the vehicle ended the last step in contact with obstacle i (within the slop).
    touching: u128,
    /// An impact was resolved as resting because [`MAX_OBSTACLE_IMPACTS`] were recorded.
    cap_reached: bool,
    /// Kinetic energy dissipated by every obstacle impulse, J.
    energy_loss_j: f64,
}

impl Contacts<'_> {
    /// The longest step from `y` when an obstacle may be reached within `h` s (a step then moves
    /// no outline point by more than [`MAX_NEAR_TRAVEL_M`]); `None` when none can be, or there are
    /// no obstacles.
    fn step_limit(&self, vehicle: &VehicleModel, y: &State, h: f64) -> Option<f64> {
        if self.obstacles.is_empty() {
            return None;
        }
        let outline = &vehicle.outline;
        let speed = y[idx::VX].hypot(y[idx::VY]) + y[idx::OMEGA].abs() * outline.radius_m();
        let clearance = clearance_bound_m(outline, self.obstacles, Vec2::new(y[idx::X], y[idx::Y]));
        // Tyre forces cannot add speed: the travel over h is at most speed·h.
        if clearance > speed * h + 2.0 * CONTACT_SLOP_M {
            return None;
        }
        Some(if speed > 0.0 { (MAX_NEAR_TRAVEL_M / speed).max(MIN_LANDING_STEP_S) } else { h })
    }

    /// Resolve every contact of the state `y` at `t`, after a step of `h` s: the impulse of an
    /// approaching contact (recorded in `impacts` unless resting) and the position correction of
    /// a penetration. Returns whether the state changed.
    fn resolve(
        &mut self,
        vehicle: &VehicleModel,
        y: &mut State,
        t: f64,
        h: f64,
        impacts: &mut Vec<ObstacleImpact>,
    ) -> Result<bool, RunoutError> {
        let resting_below = RESTING_APPROACH_MPS + RESTING_ACCELERATION_MPS2 * h;
        let mut changed = false;
        let was_touching = self.touching;
        self.touching = 0;
        for (i, obstacle) in self.obstacles.iter().enumerate() {
            let position = Vec2::new(y[idx::X], y[idx::Y]);
            let Some(p) = probe(&vehicle.outline, obstacle, i, position, y[idx::PSI], CONTACT_SLOP_M) else {
                continue;
            };
            let bit = 1u128 << i.min(127);
            self.touching |= bit;
            let body = vehicle_body(
                vehicle.mass_kg,
                vehicle.yaw_inertia_kgm2,
                position,
                y[idx::PSI],
                Vec2::new(y[idx::VX], y[idx::VY]),
                y[idx::OMEGA],
            );
            let r = p.point_m - position;
            let v_c = body.velocity_mps + body.yaw_rate_rps * crate::geom::perp(r);
            let approach = v_c.dot(&p.normal);
            if approach > 0.0 {
                let impact = approach > resting_below && impacts.len() < MAX_OBSTACLE_IMPACTS;
                if approach > resting_below && !impact {
                    self.cap_reached = true;
                }
                let e = if impact { obstacle.restitution } else { 0.0 };
                let outcome = contact_impulse(&body, obstacle, &p, e)
                    .map_err(|_| RunoutError::ObstacleImpact { time_s: t, obstacle: i })?;
                if let Some(o) = outcome {
                    let after = &o.vehicles[0];
                    y[idx::VX] = after.velocity_mps.x;
                    y[idx::VY] = after.velocity_mps.y;
                    y[idx::OMEGA] = after.yaw_rate_rps;
                    self.energy_loss_j += o.energy_loss_j;
                    changed = true;
                    if impact {
                        impacts.push(ObstacleImpact {
                            t_s: t,
                            obstacle: i,
                            point_m: p.point_m,
                            position_m: position,
                            velocity_before_mps: body.velocity_mps,
                            yaw_rate_before_rps: body.yaw_rate_rps,
                            normal: p.normal,
                            impulse_ns: o.impulse_ns,
                            approach_speed_mps: o.normal_velocity_mps,
                            tangential_speed_mps: o.tangential_velocity_mps,
                            energy_loss_j: o.energy_loss_j,
                            delta_velocity_mps: after.delta_velocity_mps,
                            delta_yaw_rate_rps: after.delta_yaw_rate_rps,
                            regime: o.regime,
                            warnings: o.warnings,
                        });
                    } else {
                        // One resting contact lasts while the vehicle stays in contact.
                        if was_touching & bit == 0 || self.resting == 0 {
                            self.resting += 1;
                        }
                        self.resting_steps += 1;
                    }
                }
            }
            if p.distance_m < 0.0 {
                // Back out along the normal: a translation, no velocity added.
                y[idx::X] += p.distance_m * p.normal.x;
                y[idx::Y] += p.distance_m * p.normal.y;
                changed = true;
            }
        }
        Ok(changed)
    }
}

/// Shorten a step of length `h` whose end `first` lies deeper than [`CONTACT_SLOP_M`] inside an
/// obstacle (`deepest` of its state) by bisection, until it ends within the slop of the contact.
/// Returns the step and its length; a contact not landed on within [`LANDING_ITERATIONS`] keeps
/// the longest step that ended outside, or the full step (the position correction then acts).
fn land<T>(
    h: f64,
    first: T,
    state: impl Fn(&T) -> &State,
    mut retake: impl FnMut(f64) -> T,
    deepest: impl Fn(&State) -> f64,
) -> (T, f64) {
    if deepest(state(&first)) >= -CONTACT_SLOP_M {
        return (first, h);
    }
    let (mut lo, mut hi) = (0.0, h);
    let mut best = None;
    for _ in 0..LANDING_ITERATIONS {
        let mid = 0.5 * (lo + hi);
        if mid < MIN_LANDING_STEP_S {
            break;
        }
        let trial = retake(mid);
        let d = deepest(state(&trial));
        if d < -CONTACT_SLOP_M {
            hi = mid;
        } else {
            best = Some((trial, mid));
            lo = mid;
            if d <= CONTACT_SLOP_M {
                break;
            }
        }
    }
    best.unwrap_or((first, h))
}

/// The integrator's state vector at the start of a run-out (path lengths and work zero).
fn state_vector(initial: &InitialState) -> State {
    let mut y: State = [0.0; N_STATES];
    y[idx::X] = initial.position_m.x;
    y[idx::Y] = initial.position_m.y;
    y[idx::PSI] = initial.heading_rad;
    y[idx::VX] = initial.velocity_mps.x;
    y[idx::VY] = initial.velocity_mps.y;
    y[idx::OMEGA] = initial.yaw_rate_rps;
    y
}

/// The front road-wheel angle the steering programme asks for, clamped to the vehicle's lock.
struct RoadWheel<'a> {
    vehicle: &'a VehicleModel,
    controls: &'a Controls,
}

impl RoadWheel<'_> {
    fn angle_at(&self, t: f64) -> f64 {
        (self.controls.steering.angle_at(t) / self.vehicle.steering_ratio)
            .clamp(-self.vehicle.max_road_wheel_rad, self.vehicle.max_road_wheel_rad)
    }
}

/// Where steps end: a trial length, shortened to land on the next steering breakpoint or on t_max.
struct StepClock<'a> {
    breakpoints: &'a [(f64, f64)],
    next: usize,
    dt: f64,
    t_max: f64,
}

impl StepClock<'_> {
    /// Skip the breakpoints at or before `t` (the step starting at `t` aims for the next one).
    fn pass_breakpoints_up_to(&mut self, t: f64) {
        while self.next < self.breakpoints.len() && self.breakpoints[self.next].0 <= t + 1e-9 * self.dt {
            self.next += 1;
        }
    }

    /// End of a step of trial length `h` from `t`.
    fn step_end(&self, t: f64, h: f64) -> f64 {
        let mut t_next = t + h;
        if self.next < self.breakpoints.len() && self.breakpoints[self.next].0 <= t + h * (1.0 + 1e-6) {
            t_next = self.breakpoints[self.next].0;
        }
        t_next.min(self.t_max)
    }
}

/// The body accelerations each stage's load fixed point starts from: the first stage's value,
/// extrapolated linearly along the step with the rate of change over the last step.
#[derive(Default)]
struct AccelerationHistory {
    /// Start of the next step's first-stage fixed point.
    guess: (f64, f64),
    /// First-stage accelerations at the start of the step the rate is measured from.
    anchor: Option<(f64, f64)>,
    /// Time since the anchor, s.
    since_anchor_s: f64,
    /// The latest rate ȧ, m/s³.
    rate: (f64, f64),
}

/// Shortest span, s, over which the rate ȧ of the first-stage accelerations is measured. A step
/// cut to a sliver (one vehicle's clock catching up with the other's by rounding, a steering
/// breakpoint a rounding error away) would divide the loads' fixed-point residual by nearly
/// nothing; the rate then holds its last value until the span is long enough. Every step of
/// either integrator is longer than this except such slivers, so ordinary steps are unaffected.
const MIN_RATE_SPAN_S: f64 = 1e-6;

/// a(t + τ) ≈ a(t) + τ·ȧ across one step.
struct Extrapolation {
    start: (f64, f64),
    rate: (f64, f64),
}

impl Extrapolation {
    fn at(&self, tau: f64) -> (f64, f64) {
        (self.start.0 + tau * self.rate.0, self.start.1 + tau * self.rate.1)
    }
}

impl AccelerationHistory {
    fn extrapolate_from(&mut self, start: (f64, f64)) -> Extrapolation {
        match self.anchor {
            None => {
                self.anchor = Some(start);
                self.rate = (0.0, 0.0);
            }
            Some(anchor) if self.since_anchor_s >= MIN_RATE_SPAN_S => {
                let h = self.since_anchor_s;
                self.rate = ((start.0 - anchor.0) / h, (start.1 - anchor.1) / h);
                self.anchor = Some(start);
                self.since_anchor_s = 0.0;
            }
            Some(_) => {}
        }
        Extrapolation { start, rate: self.rate }
    }

    fn accept_step(&mut self, extrapolation: &Extrapolation, h: f64) {
        self.since_anchor_s += h;
        self.guess = extrapolation.at(h);
    }
}

/// Decides when a trajectory sample is due: every `interval_s` of simulated time.
struct TrajectorySampler {
    next_t_s: f64,
    interval_s: f64,
    /// Rounding allowance on the sample times, s.
    slack_s: f64,
}

impl TrajectorySampler {
    /// A sample is due at the accepted state at `t`.
    fn due(&self, t: f64) -> bool {
        t >= self.next_t_s - self.slack_s
    }

    /// The next sample falls strictly inside the step ending at `t_end` (dense output).
    fn due_before(&self, t_end: f64) -> bool {
        self.next_t_s < t_end - self.slack_s
    }

    fn advance(&mut self) {
        self.next_t_s += self.interval_s;
    }
}

/// The rest rule (physics.md §7): the CG speed and |ω|·ρ_max stay below [`REST_SPEED_MPS`] for
/// [`REST_STEPS`] consecutive accepted steps.
struct RestDetector {
    /// ρ_max, the farthest wheel's distance from the CG, m.
    radius_m: f64,
    count: u32,
}

impl RestDetector {
    fn at_rest_after(&mut self, y: &State) -> bool {
        let speed = (y[idx::VX] * y[idx::VX] + y[idx::VY] * y[idx::VY]).sqrt();
        if speed < REST_SPEED_MPS && y[idx::OMEGA].abs() * self.radius_m < REST_SPEED_MPS {
            self.count += 1;
        } else {
            self.count = 0;
        }
        self.count >= REST_STEPS
    }
}

/// One classical RK4 step from (t, y) with first stage `k1` to `t_next` (physics.md §7). The later
/// stages take one load pass from the extrapolated accelerations (docs/physics.md §6.2).
fn rk4_step(
    inputs: &StageInputs<'_>,
    y: &State,
    k1: &State,
    t: f64,
    t_next: f64,
    steering: &RoadWheel<'_>,
    at: &Extrapolation,
) -> State {
    let h = t_next - t;
    let half = Steer::new(steering.angle_at(t + 0.5 * h));
    let (k2, _) = derivative(inputs, &axpy(y, 0.5 * h, k1), half, at.at(0.5 * h), 1, None);
    let (k3, _) = derivative(inputs, &axpy(y, 0.5 * h, &k2), half, at.at(0.5 * h), 1, None);
    let (k4, _) = derivative(inputs, &axpy(y, h, &k3), Steer::new(steering.angle_at(t_next)), at.at(h), 1, None);
    let mut y_next = *y;
    for i in 0..N_STATES {
        y_next[i] += h / 6.0 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
    }
    y_next
}

/// Step-size control of the adaptive integrator.
struct AdaptiveStepper {
    /// The next trial step, s.
    h_trial: f64,
    /// Per-state error scales, fixed for the run ([`adaptive_error_scale`]).
    error_scale: [f64; 6],
    /// The first-stage derivative and accelerations of the next step: the last stage of the step
    /// just accepted, already evaluated with converged loads (first same as last).
    first_stage: Option<(State, (f64, f64))>,
}

impl AdaptiveStepper {
    fn new(tolerance_m: f64, vehicle: &VehicleModel, first_step_s: f64) -> Self {
        Self {
            h_trial: first_step_s,
            error_scale: adaptive_error_scale(tolerance_m, vehicle.max_wheel_radius_m),
            first_stage: None,
        }
    }

    /// Take one accepted step from (t, y), ending no later than `t_cap`: shrink the trial step
    /// until the error estimate passes (or the step reaches [`ADAPTIVE_MIN_STEP_S`]), then size
    /// the next trial step. Returns the accepted step and its end time.
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        inputs: &StageInputs<'_>,
        y: &State,
        k1: &State,
        t: f64,
        clock: &StepClock<'_>,
        steering: &RoadWheel<'_>,
        at: &Extrapolation,
        h_limit: f64,
        t_cap: f64,
        report: &mut StageReport,
    ) -> (TrialStep, f64) {
        let (accepted, t_next) = loop {
            let t_next = clock.step_end(t, self.h_trial.min(h_limit)).min(t_cap);
            let h = t_next - t;
            let step = bogacki_shampine_step(inputs, y, k1, h, steering, t, at, &self.error_scale, report);
            if step.error <= 1.0 || self.h_trial <= ADAPTIVE_MIN_STEP_S || h < ADAPTIVE_MIN_STEP_S {
                break (step, t_next);
            }
            self.h_trial = (h * (REJECT_SAFETY * step.error.powf(-1.0 / 3.0)).max(0.2)).max(ADAPTIVE_MIN_STEP_S);
        };
        let h = t_next - t;
        // A step cut short by a breakpoint or t_max says nothing about the step the error allows:
        // the trial step carries over.
        if h >= self.h_trial * (1.0 - 1e-9) {
            let growth = if accepted.error > 0.0 { ACCEPT_SAFETY * accepted.error.powf(-1.0 / 3.0) } else { 5.0 };
            self.h_trial = (h * growth.clamp(0.2, 5.0)).clamp(ADAPTIVE_MIN_STEP_S, ADAPTIVE_MAX_STEP_S);
        }
        (accepted, t_next)
    }
}

/// Per-state error scales of the adaptive step: the position tolerance, the heading that moves the
/// farthest wheel by as much, and the velocity and yaw rate that would do so over one second
/// (what a velocity error becomes over a typical remaining run-out). Path lengths and work are
/// integrals of the controlled states and are not controlled themselves.
pub fn adaptive_error_scale(tolerance_m: f64, max_wheel_radius_m: f64) -> [f64; 6] {
    let heading = tolerance_m / max_wheel_radius_m.max(0.1);
    [tolerance_m, tolerance_m, heading, tolerance_m, tolerance_m, heading]
}

/// One accepted-or-rejected Bogacki–Shampine step.
#[derive(Clone, Copy)]
struct TrialStep {
    /// The third-order solution at the step end.
    y: State,
    /// The derivative at the step end (the next step's first stage, first same as last).
    f_end: State,
    /// The converged accelerations at the step end.
    a_end: (f64, f64),
    /// Largest scaled local error estimate; ≤ 1 passes.
    error: f64,
}

/// A Bogacki–Shampine 3(2) step of length `h` from (t, y) with first stage `k1`. The last stage is
/// evaluated with converged loads and fills `report`, as it starts the next step.
#[allow(clippy::too_many_arguments)]
#[inline]
fn bogacki_shampine_step(
    inputs: &StageInputs<'_>,
    y: &State,
    k1: &State,
    h: f64,
    steering: &RoadWheel<'_>,
    t: f64,
    at: &Extrapolation,
    scale: &[f64; 6],
    report: &mut StageReport,
) -> TrialStep {
    // Each later stage starts its rolling-speed solves from the stage before it, a quarter or
    // half step away rather than the whole step from the step's start.
    let mut staged = *inputs;
    let mut stage_report = StageReport::default();
    let (k2, _) = derivative(
        &staged,
        &axpy(y, 0.5 * h, k1),
        Steer::new(steering.angle_at(t + 0.5 * h)),
        at.at(0.5 * h),
        LOAD_ITERATIONS,
        Some(&mut stage_report),
    );
    staged.rolling_hints = stage_report.rolling_ratio;
    let (k3, _) = derivative(
        &staged,
        &axpy(y, 0.75 * h, &k2),
        Steer::new(steering.angle_at(t + 0.75 * h)),
        at.at(0.75 * h),
        LOAD_ITERATIONS,
        Some(&mut stage_report),
    );
    staged.rolling_hints = stage_report.rolling_ratio;
    let mut y_end = *y;
    for i in 0..N_STATES {
        y_end[i] += h * (2.0 / 9.0 * k1[i] + 1.0 / 3.0 * k2[i] + 4.0 / 9.0 * k3[i]);
    }
    let (k4, a_end) =
        derivative(&staged, &y_end, Steer::new(steering.angle_at(t + h)), at.at(h), LOAD_ITERATIONS, Some(report));
    // Third- minus second-order weights: (2/9 − 7/24, 1/3 − 1/4, 4/9 − 1/3, −1/8).
    let error = (0..6)
        .map(|i| {
            let e = h * (-5.0 / 72.0 * k1[i] + 1.0 / 12.0 * k2[i] + 1.0 / 9.0 * k3[i] - 1.0 / 8.0 * k4[i]);
            (e / scale[i]).abs()
        })
        .fold(0.0f64, f64::max);
    TrialStep { y: y_end, f_end: k4, a_end, error: if error.is_nan() { f64::INFINITY } else { error } }
}

/// Cubic Hermite interpolation of the state across one step from its end values and derivatives.
struct Hermite<'s> {
    y0: &'s State,
    f0: &'s State,
    y1: &'s State,
    f1: &'s State,
    t0: f64,
    h: f64,
}

impl Hermite<'_> {
    fn at(&self, t: f64) -> State {
        let s = ((t - self.t0) / self.h).clamp(0.0, 1.0);
        let (s2, s3) = (s * s, s * s * s);
        let (h00, h10, h01, h11) = (2.0 * s3 - 3.0 * s2 + 1.0, s3 - 2.0 * s2 + s, 3.0 * s2 - 2.0 * s3, s3 - s2);
        std::array::from_fn(|i| {
            h00 * self.y0[i] + h10 * self.h * self.f0[i] + h01 * self.y1[i] + h11 * self.h * self.f1[i]
        })
    }
}

#[inline]
fn axpy(y: &State, h: f64, k: &State) -> State {
    let mut out = *y;
    for i in 0..N_STATES {
        out[i] += h * k[i];
    }
    out
}

fn sample(y: &State, t: f64, road_wheel_rad: f64) -> TrajectorySample {
    TrajectorySample {
        t_s: t,
        position_m: Vec2::new(y[idx::X], y[idx::Y]),
        heading_rad: y[idx::PSI],
        velocity_mps: Vec2::new(y[idx::VX], y[idx::VY]),
        yaw_rate_rps: y[idx::OMEGA],
        road_wheel_rad,
        friction_work_j: y[idx::W_FRICTION],
    }
}

/// Decides when a wheel's contact point is stored: every [`WHEEL_PATH_SPACING_M`] of its travel
/// and whenever its mark state changes, until a path holds [`MAX_WHEEL_PATH_POINTS`].
#[derive(Default)]
struct PathRecorder {
    last_s: [f64; 4],
    last_marking: [bool; 4],
    started: bool,
    /// A path reached [`MAX_WHEEL_PATH_POINTS`]: no wheel records any further point, so that the
    /// four paths end at one time.
    truncated: bool,
}

impl PathRecorder {
    fn record(&mut self, vehicle: &VehicleModel, y: &State, t: f64, report: &StageReport, buffers: &mut RunoutBuffers) {
        if self.truncated {
            return;
        }
        let mut due = [false; 4];
        let mut any = false;
        for k in 0..4 {
            let s = y[idx::S_WHEEL + k];
            due[k] = !self.started
                || s - self.last_s[k] >= WHEEL_PATH_SPACING_M
                || report.marking[k] != self.last_marking[k];
            any |= due[k];
        }
        if any {
            self.push(vehicle, y, t, report, buffers, due);
        }
        self.started = true;
    }

    fn finish(&mut self, vehicle: &VehicleModel, y: &State, t: f64, report: &StageReport, buffers: &mut RunoutBuffers) {
        if self.truncated {
            return;
        }
        let due = [0, 1, 2, 3].map(|k| buffers.wheel_paths[k].last().is_none_or(|p| p.t_s < t));
        self.push(vehicle, y, t, report, buffers, due);
    }

    fn push(
        &mut self,
        vehicle: &VehicleModel,
        y: &State,
        t: f64,
        report: &StageReport,
        buffers: &mut RunoutBuffers,
        due: [bool; 4],
    ) {
        if buffers.wheel_paths.iter().zip(due).any(|(path, due)| due && path.len() >= MAX_WHEEL_PATH_POINTS) {
            self.truncated = true;
            return;
        }
        let cg = Vec2::new(y[idx::X], y[idx::Y]);
        let (sin, cos) = y[idx::PSI].sin_cos();
        for k in 0..4 {
            if !due[k] {
                continue;
            }
            buffers.wheel_paths[k].push(WheelPathPoint {
                position_m: cg + rotate(vehicle.wheel_body_m[k], sin, cos),
                t_s: t,
                marking: report.marking[k],
                intensity: report.mark_intensity[k],
            });
            self.last_s[k] = y[idx::S_WHEEL + k];
            self.last_marking[k] = report.marking[k];
        }
    }
}
