//! The joint run-out of the two vehicles of a collision (physics.md §14): both advanced on one
//! clock, with contact between their outlines and a secondary impulse at each new contact.
//!
//! Each vehicle is a [`RunoutStepper`] with its own clock. While a bound proves that no contact is
//! possible before a time t_safe (a lower bound of the gap over an upper bound of the closing
//! speed: the sum of the outline-point speeds, or, with no obstacles, the relative speed and a
//! bound on its growth under tyre forces), the lagging vehicle takes its own steps, cut only where
//! they would pass t_safe; near contact both take one common short step at a time, and a step
//! ending with the outlines overlapping by more than [`CONTACT_SLOP_M`] is landed on the contact
//! by bisection. At a contact the case's collision model is applied at the contact point with the
//! normal of parry's contact geometry. The overlap the primary impact leaves (the crush zone) is
//! not a contact until the outlines have been apart by more than the slop at a common step; until
//! then only a penetration deeper than the crush is.

use parry2d_f64::math::{Pose, Vector};
use parry2d_f64::query;
use parry2d_f64::shape::Cuboid;

use crate::collision::{collide, Body, BrachRatio, CollisionModel, Contact, Regime, Warnings};
use crate::geom::{perp, rotate, Vec2};
use crate::motion::controls::Controls;
use crate::motion::model::VehicleModel;
use crate::motion::obstacle::{
    Obstacle, Outline, CONTACT_SLOP_M, LANDING_ITERATIONS, MAX_NEAR_TRAVEL_M, MIN_LANDING_STEP_S,
    RESTING_ACCELERATION_MPS2, RESTING_APPROACH_MPS,
};
use crate::motion::runout::{InitialState, ProposedStep, RunoutBuffers, RunoutError, RunoutSettings, RunoutStepper};
use crate::motion::summary::RunoutSummary;

/// Most vehicle–vehicle impacts recorded in one joint run-out. Later contacts are resolved as
/// resting (plastic, unrecorded) and the result carries a `vehicle_impact_cap` warning.
pub const MAX_VEHICLE_IMPACTS: usize = 32;
/// Default `collision.secondary.restitution`: a low-speed re-contact of already deformed
/// structure is nearly plastic (physics.md §14.5).
pub const DEFAULT_SECONDARY_RESTITUTION: f64 = 0.1;
/// Default `collision.secondary.impulse_ratio`: the Kudlich–Slibar friction bound of sheet metal
/// sliding on sheet metal, or Brach's fraction of the critical ratio (physics.md §14.5).
pub const DEFAULT_SECONDARY_IMPULSE_RATIO: f64 = 0.5;
/// The closing-speed bound of the horizon is the outline-point speed bound of both vehicles times
/// this: the bound |v| + |ω|·r is taken at the horizon's start, and an obstacle impulse inside the
/// horizon may turn rotation into translation.
pub const CLOSING_SPEED_SAFETY: f64 = 1.5;
/// A proved-safe time at least this far ahead, s, lets the lagging vehicle step on its own even
/// when its next trial step is longer (the step is cut there); nearer, both take common steps.
pub const FREE_HORIZON_MIN_S: f64 = 0.02;
/// Longest free horizon, s: the speed bound is refreshed at least this often.
pub const FREE_HORIZON_MAX_S: f64 = 2.0;
/// Most iterations of the joint loop (free horizons and common steps together): a lasting contact
/// that stops the clock from advancing ends the simulation with
/// [`RunoutError::VehicleImpact`] instead of running on.
pub const MAX_JOINT_ITERATIONS: u64 = 1_000_000;
/// The tyre-force bound of the relative-speed horizon is the tyre model's largest peak force per
/// unit load times this, covering the aligning moments and the sampled loads (physics.md §14.1).
pub const TYRE_FORCE_SAFETY: f64 = 1.25;
/// Clocks closer than this, s, are one time: the vehicles take a common step rather than the
/// lagging one a sliver of a step to catch up by a rounding difference (at 50 m/s a nanosecond is
/// 50 nm of travel).
const SAME_TIME_S: f64 = 1e-9;
/// Beyond this bounding-circle gap, m, the horizon uses the circles alone (no contact query).
const EXACT_GAP_BELOW_M: f64 = 2.0;

/// One vehicle of a joint run-out.
#[derive(Clone, Copy)]
pub struct JointVehicle<'a> {
    /// Its model.
    pub model: &'a VehicleModel,
    /// Its state just after the primary impact.
    pub initial: InitialState,
    /// Brakes and steering.
    pub controls: &'a Controls,
}

/// One secondary impact between the two vehicles.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleImpact {
    /// Time after the primary impact, s.
    pub t_s: f64,
    /// Impulse point, world frame, m.
    pub point_m: Vec2,
    /// Unit contact normal from vehicle 1 into vehicle 2.
    pub normal: Vec2,
    /// Impulse on vehicle 2, N·s, world frame (vehicle 1 receives the opposite).
    pub impulse_ns: Vec2,
    /// Normal approach speed of the contact points before the impact, m/s (> 0).
    pub approach_speed_mps: f64,
    /// Tangential relative speed of the contact points before, m/s (along n̂ rotated 90° CCW).
    pub tangential_speed_mps: f64,
    /// Normal relative speed after, m/s (≤ 0: separating).
    pub post_normal_speed_mps: f64,
    /// Kinetic energy dissipated, J (≥ 0).
    pub energy_loss_j: f64,
    /// Each vehicle's state just before the impulse.
    pub before: [InitialState; 2],
    /// Each vehicle's state just after it (same poses).
    pub after: [InitialState; 2],
    /// |ΔV| of each vehicle, m/s.
    pub delta_v_mps: [f64; 2],
    /// The impact's regime.
    pub regime: Regime,
    /// The collision model's warnings.
    pub warnings: Warnings,
}

/// What the joint run-out found besides the two run-outs.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointReport {
    /// Time the outlines were first apart by more than the slop, s (`None`: never).
    pub separated_at_s: Option<f64>,
    /// A secondary impact was resolved as resting because [`MAX_VEHICLE_IMPACTS`] were recorded.
    pub cap_reached: bool,
    /// Common steps at whose end a resting vehicle–vehicle contact's approach was removed.
    pub resting_contact_steps: u64,
    /// Kinetic energy dissipated by every vehicle–vehicle impulse (impacts and resting), J.
    pub energy_loss_j: f64,
    /// Common (synchronous) steps taken.
    pub common_steps: u64,
    /// Steps one vehicle took on its own while a bound proved no contact possible (or to catch up
    /// with the other's clock).
    pub free_steps: u64,
}

/// The contact of two outlines.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairContact {
    /// Signed distance, m: positive a gap, negative an overlap.
    pub distance_m: f64,
    /// Impulse point, world frame (the middle of the touching stretch when two faces touch).
    pub point_m: Vec2,
    /// Unit normal from the first outline into the second.
    pub normal: Vec2,
}

fn vector(v: Vec2) -> Vector {
    Vector::new(v.x, v.y)
}

fn vec2(v: Vector) -> Vec2 {
    Vec2::new(v.x, v.y)
}

fn outline_pose(outline: &Outline, position_m: Vec2, heading_rad: f64) -> Pose {
    let (sin, cos) = heading_rad.sin_cos();
    Pose::new(vector(position_m + rotate(outline.center_body_m, sin, cos)), heading_rad)
}

/// The contact of outline `a` at pose `pa` with outline `b` at `pb` when their signed distance is
/// at most `prediction_m` (parry's convex contact query).
pub fn pair_contact(
    a: &Outline,
    pa: (Vec2, f64),
    b: &Outline,
    pb: (Vec2, f64),
    prediction_m: f64,
) -> Option<PairContact> {
    let hit = query::contact(
        &outline_pose(a, pa.0, pa.1),
        &Cuboid::new(vector(a.half_extents_m)),
        &outline_pose(b, pb.0, pb.1),
        &Cuboid::new(vector(b.half_extents_m)),
        prediction_m,
    )
    .ok()??;
    let n = vec2(hit.normal1);
    if !(hit.dist.is_finite() && n.x.is_finite() && n.y.is_finite()) {
        return None;
    }
    let mut point = 0.5 * (vec2(hit.point1) + vec2(hit.point2));
    // Two faces lying along each other touch over a stretch: the impulse acts at its middle.
    let ca = a.corners_m(pa.0, pa.1);
    let cb = b.corners_m(pb.0, pb.1);
    let da = ca.map(|c| c.dot(&n));
    let db = cb.map(|c| c.dot(&n));
    let a_front = da.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let b_back = db.iter().copied().fold(f64::INFINITY, f64::min);
    let t = perp(n);
    let face = |corners: &[Vec2; 4], depth: &[f64; 4], on: &dyn Fn(f64) -> bool| {
        let mut k = (0..4).filter(|&k| on(depth[k]));
        match (k.next(), k.next(), k.next()) {
            (Some(i), Some(j), None) => {
                let (s, u) = (corners[i].dot(&t), corners[j].dot(&t));
                Some((s.min(u), s.max(u)))
            }
            _ => None,
        }
    };
    let fa = face(&ca, &da, &|d| d >= a_front - CONTACT_SLOP_M);
    let fb = face(&cb, &db, &|d| d <= b_back + CONTACT_SLOP_M);
    if let (Some((a0, a1)), Some((b0, b1))) = (fa, fb) {
        let (lo, hi) = (a0.max(b0), a1.min(b1));
        if lo <= hi {
            point = 0.5 * (lo + hi) * t + 0.5 * (a_front + b_back) * n;
        }
    }
    Some(PairContact { distance_m: hit.dist, point_m: point, normal: n })
}

/// The secondary model: the case's collision model kind with the secondary restitution and
/// impulse ratio (Kudlich–Slibar: the friction bound; Brach: the fraction of the critical ratio).
pub fn secondary_model(primary: &CollisionModel, restitution: f64, impulse_ratio: f64) -> CollisionModel {
    match primary {
        CollisionModel::KudlichSlibar { .. } => CollisionModel::KudlichSlibar { restitution, impulse_ratio },
        CollisionModel::Brach { .. } => {
            CollisionModel::Brach { restitution, ratio: BrachRatio::FractionOfCritical(impulse_ratio) }
        }
    }
}

fn with_restitution(model: &CollisionModel, e: f64) -> CollisionModel {
    match *model {
        CollisionModel::KudlichSlibar { impulse_ratio, .. } => {
            CollisionModel::KudlichSlibar { restitution: e, impulse_ratio }
        }
        CollisionModel::Brach { ratio, .. } => CollisionModel::Brach { restitution: e, ratio },
    }
}

/// An upper bound on the rate at which vehicle `model`'s outline-point speed relative to any
/// other body can change under its tyre forces on a road of `friction`, m/s²: the translational
/// acceleration bound κ·g plus the yaw acceleration bound κ·g·m·d/I times the outline radius, with
/// κ the tyre's largest peak force per unit load (sampled over wheel loads up to the vehicle's
/// weight) times [`TYRE_FORCE_SAFETY`] and d the farthest wheel from the CG.
pub fn point_acceleration_bound_mps2(model: &VehicleModel, friction: f64) -> f64 {
    let weight = model.mass_kg * crate::units::G;
    let ratio = match &model.tire {
        crate::tire::TireModel::TmEasy(p) => (1..=40)
            .map(|i| {
                let fz = weight * i as f64 / 40.0;
                p.at_load(fz, friction).peak_force_bound_n() / fz
            })
            .fold(friction, f64::max),
        crate::tire::TireModel::Linear => friction,
    };
    let a = TYRE_FORCE_SAFETY * ratio * crate::units::G;
    let d = model.wheel_body_m.iter().map(|r| r.norm()).fold(0.0, f64::max);
    a * (1.0 + model.mass_kg * d * model.outline.radius_m() / model.yaw_inertia_kgm2)
}

/// The time before which two outlines `gap_m` apart cannot touch when the speed of any outline
/// point of one relative to the other is at most `speed_mps` now and changes by at most
/// `acceleration_mps2`: the root of v·H + a·H²/2 = gap − 2·slop (0 when the gap is within it).
fn relative_horizon_s(gap_m: f64, speed_mps: f64, acceleration_mps2: f64) -> f64 {
    let g = gap_m - 2.0 * CONTACT_SLOP_M;
    if g <= 0.0 {
        return 0.0;
    }
    let root = (speed_mps * speed_mps + 2.0 * acceleration_mps2 * g).sqrt();
    if speed_mps + root > 0.0 {
        2.0 * g / (speed_mps + root)
    } else {
        f64::INFINITY
    }
}

/// A bound on how fast any point of one outline moves relative to the other: the CG relative
/// speed plus each vehicle's |ω|·r (a vehicle not moving counts as still), m/s.
fn relative_outline_speed_mps(s: &[RunoutStepper<'_>; 2], moving: [bool; 2], outlines: &[Outline; 2]) -> f64 {
    let state = |m: usize| {
        let b = s[m].body_state();
        if moving[m] {
            (b.velocity_mps, b.yaw_rate_rps)
        } else {
            (Vec2::zeros(), 0.0)
        }
    };
    let ((v0, w0), (v1, w1)) = (state(0), state(1));
    (v0 - v1).norm() + w0.abs() * outlines[0].radius_m() + w1.abs() * outlines[1].radius_m()
}

fn body(model: &VehicleModel, s: &InitialState) -> Body {
    Body {
        mass_kg: model.mass_kg,
        yaw_inertia_kgm2: model.yaw_inertia_kgm2,
        position_m: s.position_m,
        heading_rad: s.heading_rad,
        velocity_mps: s.velocity_mps,
        yaw_rate_rps: s.yaw_rate_rps,
    }
}

/// Run the two vehicles out together from their post-impact states (physics.md §14), with
/// secondary impacts of model `secondary` (see [`secondary_model`]). The secondary impacts go to
/// `impacts` (cleared first), the run-outs to `buffers[0]` and `buffers[1]`. An error names the
/// vehicle it concerns (0 for a failed vehicle–vehicle impulse).
#[allow(clippy::too_many_arguments)]
pub fn simulate_joint_runout(
    vehicles: [JointVehicle<'_>; 2],
    friction: f64,
    settings: &RunoutSettings,
    obstacles: &[Obstacle],
    secondary: &CollisionModel,
    buffers: &mut [RunoutBuffers],
    impacts: &mut Vec<VehicleImpact>,
) -> Result<([RunoutSummary; 2], JointReport), (usize, RunoutError)> {
    impacts.clear();
    let (first, rest) = buffers.split_at_mut(1);
    let mut bufs = [&mut first[0], &mut rest[0]];
    let models = [vehicles[0].model, vehicles[1].model];
    let outlines = [models[0].outline, models[1].outline];
    let new = |k: usize, b: &mut RunoutBuffers| {
        let v = &vehicles[k];
        RunoutStepper::new(v.model, friction, &v.initial, v.controls, settings, obstacles, b).map_err(|e| (k, e))
    };
    let mut s = [new(0, bufs[0])?, new(1, bufs[1])?];
    let mut report = JointReport::default();
    let mut separated = false;
    let mut t = 0.0f64;
    let pose = |st: &RunoutStepper<'_>| {
        let b = st.body_state();
        (b.position_m, b.heading_rad)
    };
    let mut iterations = 0u64;
    // No contact is possible before t_safe (a bound proved it at an earlier configuration).
    let mut t_safe = 0.0f64;
    // Each vehicle's outline-speed bound over its last step (the larger of the bounds at its ends).
    let mut recent = [s[0].outline_speed_bound_mps(), s[1].outline_speed_bound_mps()];
    // The overlap at the impact pose (the crush zone), m.
    let crush_m = {
        let (pa, pb) = (pose(&s[0]), pose(&s[1]));
        pair_contact(&outlines[0], pa, &outlines[1], pb, 0.0).map_or(0.0, |c| (-c.distance_m).max(0.0))
    };
    let point_accel =
        [point_acceleration_bound_mps2(models[0], friction), point_acceleration_bound_mps2(models[1], friction)];
    loop {
        let moving = [s[0].moving(), s[1].moving()];
        if !moving[0] && !moving[1] {
            break;
        }
        iterations += 1;
        if iterations > MAX_JOINT_ITERATIONS {
            return Err((0, RunoutError::VehicleImpact { time_s: t }));
        }
        // The lagging vehicle k: the moving one with the earlier clock. The other, j, is ahead of
        // it by `ahead` s (or at rest or past t_max, where its pose holds at any time).
        let k = if moving[0] && (!moving[1] || s[0].time_s() <= s[1].time_s()) { 0 } else { 1 };
        let j = 1 - k;
        t = s[k].time_s();
        let ahead = if moving[j] { s[j].time_s() - t } else { 0.0 };
        let closing = CLOSING_SPEED_SAFETY * (0..2).filter(|&m| moving[m]).map(|m| recent[m]).sum::<f64>();
        if separated {
            let (pa, pb) = (pose(&s[0]), pose(&s[1]));
            let circles = (pa.0 - pb.0).norm() - outlines[0].radius_m() - outlines[1].radius_m();
            let gap = if circles > EXACT_GAP_BELOW_M {
                circles
            } else {
                pair_contact(&outlines[0], pa, &outlines[1], pb, EXACT_GAP_BELOW_M + 1.0)
                    .map_or(circles.max(0.0), |c| c.distance_m)
            };
            // The vehicle ahead was at most its speed bound times `ahead` from its pose at t.
            let gap = gap - ahead * CLOSING_SPEED_SAFETY * recent[j];
            let mut horizon = if closing > 0.0 { (gap - 2.0 * CONTACT_SLOP_M) / closing } else { f64::INFINITY };
            if obstacles.is_empty() {
                // Without obstacles only tyre forces act between contacts: the relative speed of
                // the outlines grows by at most `relative_acceleration` (physics.md §14.1).
                let accel = |m: usize| if moving[m] { point_accel[m] } else { 0.0 };
                let speed = relative_outline_speed_mps(&s, moving, &outlines) + accel(j) * ahead;
                horizon = horizon.max(relative_horizon_s(gap, speed, accel(0) + accel(1)));
            }
            t_safe = t_safe.max(t + horizon.min(FREE_HORIZON_MAX_S));
        }
        let free = t_safe - t;
        let step_k = |st: &mut RunoutStepper<'_>, cap: f64, b: &mut RunoutBuffers, r: &mut f64| {
            let before = st.outline_speed_bound_mps();
            st.advance(cap, b).map_err(|e| (k, e))?;
            *r = before.max(st.outline_speed_bound_mps());
            Ok::<(), (usize, RunoutError)>(())
        };
        if separated && (free >= s[k].next_step_s() || free >= FREE_HORIZON_MIN_S) {
            // No contact is possible before t_safe: the lagging vehicle takes its own step, cut
            // only where it would pass t_safe.
            step_k(&mut s[k], t_safe, bufs[k], &mut recent[k])?;
            report.free_steps += 1;
            continue;
        }
        if ahead > SAME_TIME_S {
            // Contact may be near: the lagging vehicle catches up with the other (no contact is
            // possible before the other's time, which is at most t_safe) for a common step.
            let t_j = s[j].time_s();
            step_k(&mut s[k], t_j, bufs[k], &mut recent[k])?;
            report.free_steps += 1;
            continue;
        }
        let horizon = free;

        // One common step.
        let near_h = if separated {
            if closing > 0.0 {
                (MAX_NEAR_TRAVEL_M / closing).max(horizon).max(MIN_LANDING_STEP_S)
            } else {
                f64::INFINITY
            }
        } else {
            // Still in the crush zone, the outlines slide along each other: a step in which they
            // move past each other by more than the near travel could step over a re-contact
            // (or find it late, deeper), so the common step is cut to that relative travel
            // whatever the integrator's step. Vehicles moving together keep their long steps.
            let relative = relative_outline_speed_mps(&s, moving, &outlines);
            if relative > 0.0 {
                (MAX_NEAR_TRAVEL_M / relative).max(MIN_LANDING_STEP_S)
            } else {
                f64::INFINITY
            }
        };
        let mut t_end = t + near_h;
        let mut props: [Option<ProposedStep>; 2] = [None, None];
        for k in 0..2 {
            if moving[k] && s[k].begin(bufs[k]) {
                let p = s[k].propose(t_end);
                t_end = p.end_time_s();
                props[k] = Some(p);
            }
        }
        if props[0].is_none() && props[1].is_none() {
            continue; // Both reached t_max.
        }
        if let (Some(p0), Some(p1)) = (props[0], props[1]) {
            if p1.end_time_s() < p0.end_time_s() {
                props[0] = Some(s[0].retake_to(&p0, p1.end_time_s()));
            }
        }
        // Before the outlines have separated, the crush overlap is allowed: only a penetration
        // deeper than it is a contact.
        let allow = if separated { 0.0 } else { crush_m };
        {
            let end_pose =
                |props: &[Option<ProposedStep>; 2], k: usize| props[k].map_or_else(|| pose(&s[k]), |p| p.pose());
            let depth = |props: &[Option<ProposedStep>; 2]| {
                pair_contact(&outlines[0], end_pose(props, 0), &outlines[1], end_pose(props, 1), CONTACT_SLOP_M)
                    .map_or(f64::INFINITY, |c| c.distance_m + allow)
            };
            if depth(&props) < -CONTACT_SLOP_M {
                // Land on the contact: bisection of the common step on the overlap.
                let (mut lo, mut hi) = (t, t_end);
                let mut best = None;
                for _ in 0..LANDING_ITERATIONS {
                    let mid = 0.5 * (lo + hi);
                    if mid - t < MIN_LANDING_STEP_S {
                        break;
                    }
                    let trial: [Option<ProposedStep>; 2] =
                        std::array::from_fn(|k| props[k].map(|p| s[k].retake_to(&p, mid)));
                    let d = depth(&trial);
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
                if let Some((trial, mid)) = best {
                    props = trial;
                    t_end = mid;
                }
            }
        }
        let h = t_end - t;
        for k in 0..2 {
            if let Some(p) = props[k] {
                let before = s[k].outline_speed_bound_mps();
                s[k].commit(p, bufs[k]).map_err(|e| (k, e))?;
                recent[k] = before.max(s[k].outline_speed_bound_mps());
            }
        }
        t = t_end;
        report.common_steps += 1;
        let (pa, pb) = (pose(&s[0]), pose(&s[1]));
        let Some(c) = pair_contact(&outlines[0], pa, &outlines[1], pb, CONTACT_SLOP_M) else {
            if !separated {
                separated = true;
                report.separated_at_s = Some(t);
            }
            continue;
        };
        // Before separation the outlines meet again where they overlap by more than the crush:
        // the contact is the penetration beyond it (a pair pushed together after a plastic or
        // nearly plastic impact is held apart there instead of passing into each other).
        let c = PairContact { distance_m: c.distance_m + allow, ..c };
        if c.distance_m <= CONTACT_SLOP_M {
            resolve_pair(&mut s, &mut bufs, models, c, t, h, secondary, impacts, &mut report)?;
        }
    }
    let [a, b] = s;
    let summaries = [a.finish(bufs[0]), b.finish(bufs[1])];
    Ok((summaries, report))
}

/// The impulse of an approaching contact `c` between the vehicles at `t` (after a common step of
/// `h` s) and the position correction of an overlap.
#[allow(clippy::too_many_arguments)]
fn resolve_pair(
    s: &mut [RunoutStepper<'_>; 2],
    bufs: &mut [&mut RunoutBuffers; 2],
    models: [&VehicleModel; 2],
    c: PairContact,
    t: f64,
    h: f64,
    secondary: &CollisionModel,
    impacts: &mut Vec<VehicleImpact>,
    report: &mut JointReport,
) -> Result<(), (usize, RunoutError)> {
    let before = [s[0].body_state(), s[1].body_state()];
    let bodies = [body(models[0], &before[0]), body(models[1], &before[1])];
    let vc = |k: usize| bodies[k].velocity_mps + bodies[k].yaw_rate_rps * perp(c.point_m - bodies[k].position_m);
    let v_rel = vc(0) - vc(1);
    let approach = v_rel.dot(&c.normal);
    // Two vehicles pressed together: the tyre forces of both build up the approach.
    let resting_below = RESTING_APPROACH_MPS + 2.0 * RESTING_ACCELERATION_MPS2 * h;
    let mut moved = [false; 2];
    // Approaches below this are no approach at all (the vehicles' velocities have decayed to
    // rounding), m/s.
    const NO_APPROACH_MPS: f64 = 1e-9;
    if approach > NO_APPROACH_MPS {
        let impact = approach > resting_below && impacts.len() < MAX_VEHICLE_IMPACTS;
        if approach > resting_below && !impact {
            report.cap_reached = true;
        }
        let model = if impact { *secondary } else { with_restitution(secondary, 0.0) };
        let contact = Contact { point_m: c.point_m, normal: c.normal };
        let outcome = match collide(&bodies[0], &bodies[1], &contact, &model) {
            Ok(o) => Some(o),
            Err(_) if impact => return Err((0, RunoutError::VehicleImpact { time_s: t })),
            // A resting contact's plastic impulse on a vanishing approach that fails a §2.5 check
            // to rounding is left out; the position correction below still holds the vehicles apart.
            Err(_) => None,
        };
        if let Some(o) = outcome {
            let after: [InitialState; 2] = std::array::from_fn(|k| InitialState {
                velocity_mps: o.vehicles[k].velocity_mps,
                yaw_rate_rps: o.vehicles[k].yaw_rate_rps,
                ..before[k]
            });
            for k in 0..2 {
                if after[k].velocity_mps != before[k].velocity_mps || after[k].yaw_rate_rps != before[k].yaw_rate_rps {
                    s[k].resume_at(t, bufs[k]);
                    s[k].set_velocity(after[k].velocity_mps, after[k].yaw_rate_rps);
                    moved[k] = true;
                }
            }
            report.energy_loss_j += o.energy_loss_j;
            if impact {
                impacts.push(VehicleImpact {
                    t_s: t,
                    point_m: c.point_m,
                    normal: c.normal,
                    impulse_ns: o.impulse_ns,
                    approach_speed_mps: o.normal_velocity_mps,
                    tangential_speed_mps: o.tangential_velocity_mps,
                    post_normal_speed_mps: o.post_normal_velocity_mps,
                    energy_loss_j: o.energy_loss_j,
                    before,
                    after,
                    delta_v_mps: [o.vehicles[0].delta_v_mps, o.vehicles[1].delta_v_mps],
                    regime: o.regime,
                    warnings: o.warnings,
                });
            } else {
                report.resting_contact_steps += 1;
            }
        }
    }
    if c.distance_m < 0.0 {
        // Push the outlines apart along the normal, each in inverse proportion to its mass: a
        // translation about the common centre of mass, no velocity (momentum, energy) changed.
        let (ma, mb) = (models[0].mass_kg, models[1].mass_kg);
        let d = c.distance_m * c.normal;
        for (k, share) in [(0, mb / (ma + mb)), (1, -ma / (ma + mb))] {
            // A vehicle at rest pushed by more than a tenth of the slop moves on (and is
            // recorded moving); less only nudges its resting pose.
            if !moved[k] && (share * d).norm() > 0.1 * CONTACT_SLOP_M {
                s[k].resume_at(t, bufs[k]);
            }
            s[k].translate(share * d);
        }
    }
    Ok(())
}
