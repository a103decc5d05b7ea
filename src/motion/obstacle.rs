//! Fixed obstacles of the run-out (physics.md §12): walls, barriers and kerb lines as segments,
//! poles and trees as circles, each of infinite mass.
//!
//! Contact between a vehicle's outline rectangle and an obstacle is found with parry's convex
//! contact query (signed distance, normal, witness points). The run-out lands a step on each
//! contact (bisection of the step on the penetration depth, [`CONTACT_SLOP_M`]) and applies there
//! the Kudlich–Slibar impulse of the collision module against a body of
//! [`OBSTACLE_MASS_KG`], the fixed-body limit in double precision. Contacts approaching slower
//! than [`RESTING_APPROACH_MPS`] are resting contacts: a plastic impulse that only removes the
//! approach, not recorded as an impact. A vehicle that sinks in is moved back out along the
//! normal, which changes no velocity.

use parry2d_f64::math::{Pose, Vector};
use parry2d_f64::query;
use parry2d_f64::shape::{Ball, Cuboid, Segment};

use crate::collision::{collide, Body, CollisionError, CollisionModel, Contact, Regime, Warnings};
use crate::geom::{perp, rotate, Vec2};
use crate::vehicle::VehicleSpec;

/// Contact tolerance, m: an outline within this distance of an obstacle (gap or penetration) is
/// in contact; a step that ends deeper than this inside an obstacle is shortened (bisection) until
/// it ends within it.
pub const CONTACT_SLOP_M: f64 = 0.005;
/// Normal approach speed of the contact point below which a contact is resting, m/s, together
/// with [`RESTING_ACCELERATION_MPS2`]: a contact approaching slower than
/// `RESTING_APPROACH_MPS + RESTING_ACCELERATION_MPS2·h` after a step of h s is resting, and its
/// approach is removed by a plastic (e = 0) impulse that is not reported as an impact.
pub const RESTING_APPROACH_MPS: f64 = 0.05;
/// The contact-point acceleration the tyre forces of a vehicle pressed against an obstacle can
/// reach, m/s² (4 g: µ up to 2 at the CG plus the yaw acceleration at a corner): over one step
/// they build up an approach of at most this times the step, which is a lasting contact's
/// force, not an impact.
pub const RESTING_ACCELERATION_MPS2: f64 = 40.0;
/// Most obstacle impacts recorded in one run-out. Later contacts are all treated as resting
/// (plastic, unrecorded) and the result carries an `obstacle_impact_cap` warning.
pub const MAX_OBSTACLE_IMPACTS: usize = 32;
/// Mass and yaw inertia of the body that stands for an obstacle in the impulse computation, kg
/// and kg·m²: 1/m = 10⁻³⁰ vanishes against any vehicle's 1/m in double precision, so the
/// compliance matrix is the fixed-body one (physics.md §12.2).
pub const OBSTACLE_MASS_KG: f64 = 1e30;
/// Most distance any outline point may travel in one step while the vehicle is near an obstacle,
/// m: the step is shortened to it, so that no corner cuts through an obstacle unseen.
pub const MAX_NEAR_TRAVEL_M: f64 = 0.02;
/// Shortest step the landing bisection takes, s: a contact that cannot be landed on by then is
/// resolved by the position correction.
pub const MIN_LANDING_STEP_S: f64 = 1e-7;
/// Bisection steps of the landing, at most.
pub const LANDING_ITERATIONS: u32 = 48;

/// The shape of a fixed obstacle, world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ObstacleShape {
    /// A wall, barrier or kerb line from `from_m` to `to_m` (positive length).
    Segment {
        /// One end, m.
        from_m: Vec2,
        /// The other end, m.
        to_m: Vec2,
    },
    /// A pole or tree.
    Circle {
        /// Centre, m.
        center_m: Vec2,
        /// Radius, m (> 0).
        radius_m: f64,
    },
}

/// A fixed, infinitely massive obstacle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obstacle {
    /// Where it is.
    pub shape: ObstacleShape,
    /// Restitution e of an impact against it, [0, 1].
    pub restitution: f64,
    /// Kudlich–Slibar impulse ratio (friction bound µ ≥ 0 on |J_t|/J_n) of an impact against it.
    pub impulse_ratio: f64,
}

impl Obstacle {
    /// Distance from a point to the obstacle's boundary region (0 inside a circle), m.
    pub fn point_distance_m(&self, p: Vec2) -> f64 {
        match self.shape {
            ObstacleShape::Segment { from_m, to_m } => {
                let d = to_m - from_m;
                let s = ((p - from_m).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
                (p - (from_m + s * d)).norm()
            }
            ObstacleShape::Circle { center_m, radius_m } => ((p - center_m).norm() - radius_m).max(0.0),
        }
    }
}

/// A vehicle's outline rectangle in its body frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outline {
    /// Centre of the rectangle relative to the CG, body frame, m.
    pub center_body_m: Vec2,
    /// Half length and half width, m.
    pub half_extents_m: Vec2,
}

impl Outline {
    /// The outline of a vehicle description.
    pub fn of(spec: &VehicleSpec) -> Self {
        let front = spec.cg_to_front_axle_m + spec.front_overhang_m;
        let rear = front - spec.length_m;
        Self {
            center_body_m: Vec2::new(0.5 * (front + rear), 0.0),
            half_extents_m: Vec2::new(0.5 * spec.length_m, 0.5 * spec.width_m),
        }
    }

    /// Farthest outline point from the CG, m.
    pub fn radius_m(&self) -> f64 {
        (self.center_body_m.x.abs() + self.half_extents_m.x).hypot(self.half_extents_m.y)
    }

    /// The four corners, world frame, for the CG at `position_m` and heading `heading_rad`.
    pub fn corners_m(&self, position_m: Vec2, heading_rad: f64) -> [Vec2; 4] {
        let (sin, cos) = heading_rad.sin_cos();
        let (c, h) = (self.center_body_m, self.half_extents_m);
        [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)]
            .map(|(sx, sy)| position_m + rotate(Vec2::new(c.x + sx * h.x, c.y + sy * h.y), sin, cos))
    }
}

/// A contact (or near contact) between an outline and one obstacle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Probe {
    /// Index of the obstacle.
    pub obstacle: usize,
    /// Signed distance, m: positive a gap, negative a penetration.
    pub distance_m: f64,
    /// Impulse point on the vehicle, world frame, m (the middle of the touching stretch of a face
    /// lying along a wall).
    pub point_m: Vec2,
    /// Unit contact normal, world frame, from the vehicle into the obstacle.
    pub normal: Vec2,
}

fn vector(v: Vec2) -> Vector {
    Vector::new(v.x, v.y)
}

fn vec2(v: Vector) -> Vec2 {
    Vec2::new(v.x, v.y)
}

/// The contact of the outline at (`position_m`, `heading_rad`) with `obstacle` when their signed
/// distance is at most `prediction_m`.
pub fn probe(
    outline: &Outline,
    obstacle: &Obstacle,
    index: usize,
    position_m: Vec2,
    heading_rad: f64,
    prediction_m: f64,
) -> Option<Probe> {
    let (sin, cos) = heading_rad.sin_cos();
    let centre = position_m + rotate(outline.center_body_m, sin, cos);
    let body_pose = Pose::new(vector(centre), heading_rad);
    let cuboid = Cuboid::new(vector(outline.half_extents_m));
    match obstacle.shape {
        ObstacleShape::Segment { from_m, to_m } => {
            let segment = Segment::new(vector(from_m), vector(to_m));
            let hit = query::contact(&body_pose, &cuboid, &Pose::IDENTITY, &segment, prediction_m).ok()??;
            let normal = vec2(hit.normal1);
            let mut point = vec2(hit.point1);
            // A face lying along the wall touches over a stretch: the impulse acts at its middle.
            let corners = outline.corners_m(position_m, heading_rad);
            let depth = corners.map(|c| c.dot(&normal));
            let deepest = depth.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let mut support = (0..4).filter(|&k| depth[k] >= deepest - CONTACT_SLOP_M);
            if let (Some(a), Some(b), None) = (support.next(), support.next(), support.next()) {
                let (pa, pb) = (corners[a], corners[b]);
                let face = pb - pa;
                let along = |p: Vec2| (p - pa).dot(&face) / face.norm_squared();
                let (s0, s1) = (along(from_m), along(to_m));
                let (lo, hi) = (s0.min(s1).max(0.0), s0.max(s1).min(1.0));
                if lo <= hi {
                    // The middle of the stretch, on the line of the face's deeper end.
                    let mid = pa + 0.5 * (lo + hi) * face;
                    point = mid + (deepest - mid.dot(&normal)) * normal;
                }
            }
            Some(Probe { obstacle: index, distance_m: hit.dist, point_m: point, normal })
        }
        ObstacleShape::Circle { center_m, radius_m } => {
            let ball = Ball::new(radius_m);
            let hit =
                query::contact(&body_pose, &cuboid, &Pose::new(vector(center_m), 0.0), &ball, prediction_m).ok()??;
            Some(Probe { obstacle: index, distance_m: hit.dist, point_m: vec2(hit.point1), normal: vec2(hit.normal1) })
        }
    }
}

/// The smallest signed distance from the outline to any obstacle within `prediction_m`, m
/// (+∞ when none is that close).
pub fn deepest_m(
    outline: &Outline,
    obstacles: &[Obstacle],
    position_m: Vec2,
    heading_rad: f64,
    prediction_m: f64,
) -> f64 {
    obstacles
        .iter()
        .enumerate()
        .filter_map(|(i, o)| probe(outline, o, i, position_m, heading_rad, prediction_m))
        .map(|p| p.distance_m)
        .fold(f64::INFINITY, f64::min)
}

/// A lower bound on the distance from the outline to the nearest obstacle, m: the CG's distance
/// less the outline's radius (cheap; no contact query).
pub fn clearance_bound_m(outline: &Outline, obstacles: &[Obstacle], position_m: Vec2) -> f64 {
    let r = outline.radius_m();
    obstacles.iter().map(|o| o.point_distance_m(position_m) - r).fold(f64::INFINITY, f64::min)
}

/// One impact of a vehicle against an obstacle, as recorded by the run-out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObstacleImpact {
    /// Time after the primary impact, s.
    pub t_s: f64,
    /// Index of the obstacle.
    pub obstacle: usize,
    /// Impulse point, world frame, m.
    pub point_m: Vec2,
    /// The vehicle's CG at the impact, m.
    pub position_m: Vec2,
    /// Its CG velocity just before the impact, m/s.
    pub velocity_before_mps: Vec2,
    /// Its yaw rate just before the impact, rad/s.
    pub yaw_rate_before_rps: f64,
    /// Unit contact normal from the vehicle into the obstacle.
    pub normal: Vec2,
    /// Impulse on the obstacle, N·s, world frame (the vehicle receives the opposite).
    pub impulse_ns: Vec2,
    /// Normal approach speed of the contact point before the impact, m/s (> 0).
    pub approach_speed_mps: f64,
    /// Tangential speed of the contact point before the impact, m/s (along n̂ rotated 90° CCW).
    pub tangential_speed_mps: f64,
    /// Kinetic energy dissipated, J (≥ 0).
    pub energy_loss_j: f64,
    /// Change of the vehicle's CG velocity, m/s, world frame.
    pub delta_velocity_mps: Vec2,
    /// Change of its yaw rate, rad/s.
    pub delta_yaw_rate_rps: f64,
    /// The Kudlich–Slibar regime of the impact.
    pub regime: Regime,
    /// The collision model's warnings.
    pub warnings: Warnings,
}

/// The vehicle's rigid body at an instant, for the impulse computation.
pub fn vehicle_body(
    mass_kg: f64,
    yaw_inertia_kgm2: f64,
    position_m: Vec2,
    heading_rad: f64,
    velocity_mps: Vec2,
    yaw_rate_rps: f64,
) -> Body {
    Body { mass_kg, yaw_inertia_kgm2, position_m, heading_rad, velocity_mps, yaw_rate_rps }
}

/// The impulse of a contact `probe` on `vehicle` against `obstacle` with restitution `e`
/// (physics.md §12.2): the collision module's Kudlich–Slibar solution against a fixed body at the
/// contact point (every §2.5 invariant checked, energy never gained). `Ok(None)` when the contact
/// point is not approaching.
pub fn contact_impulse(
    vehicle: &Body,
    obstacle: &Obstacle,
    probe: &Probe,
    restitution: f64,
) -> Result<Option<crate::collision::Outcome>, CollisionError> {
    let r = probe.point_m - vehicle.position_m;
    let v_c = vehicle.velocity_mps + vehicle.yaw_rate_rps * perp(r);
    if v_c.dot(&probe.normal) <= 0.0 {
        return Ok(None);
    }
    let fixed = Body {
        mass_kg: OBSTACLE_MASS_KG,
        yaw_inertia_kgm2: OBSTACLE_MASS_KG,
        position_m: probe.point_m,
        heading_rad: 0.0,
        velocity_mps: Vec2::zeros(),
        yaw_rate_rps: 0.0,
    };
    let contact = Contact { point_m: probe.point_m, normal: probe.normal.normalize() };
    let model = CollisionModel::KudlichSlibar { restitution, impulse_ratio: obstacle.impulse_ratio };
    collide(vehicle, &fixed, &contact, &model).map(Some)
}
