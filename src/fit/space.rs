//! The fit's parameter space: `fit.vary` entries, each mapped from x ∈ [0, 1] to
//! p = min + x·(max − min); everything not varied keeps the case's value.

use crate::case::Case;
use crate::collision::{BrachRatio, CollisionModel};
use crate::document::{CaseSpec, ImpulseRatioSpec};
use crate::document::{ParamKind, VarySpec};
use crate::geom::{perp, unit};
use crate::motion::SteeringProgramme;
use crate::validate::Problems;
use crate::vehicle::Wheel;

/// What resolving a parameter entry (`param`, `vehicle`, `wheel`) against a case needs to know
/// about its kind; shared by `fit.vary` and the study parameters built on [`ParamKind`].
pub trait ParamTarget: Copy {
    /// The JSON name.
    fn name(self) -> &'static str;
    /// True when an entry names a `vehicle`.
    fn per_vehicle(self) -> bool;
    /// True when an entry names a `wheel` (brake factors).
    fn takes_wheel(self) -> bool;
    /// True when the case needs a `collision` block.
    fn needs_collision(self) -> bool;
}

impl ParamTarget for ParamKind {
    fn name(self) -> &'static str {
        ParamKind::name(self)
    }
    fn per_vehicle(self) -> bool {
        ParamKind::per_vehicle(self)
    }
    fn takes_wheel(self) -> bool {
        self == ParamKind::BrakeFactor
    }
    fn needs_collision(self) -> bool {
        ParamKind::needs_collision(self)
    }
}

/// Resolve the `vehicle` and `wheel` of a parameter entry at JSON pointer `base` against the
/// case; `vehicles_at` is the pointer of the case's vehicle list in the submitted document.
/// Returns `Some` of the vehicle index (itself `None` for a parameter that is not per vehicle),
/// or `None` after adding the entry's problems.
pub fn resolve_entry(
    kind: impl ParamTarget,
    vehicle: Option<&str>,
    wheel: Option<Wheel>,
    spec: &CaseSpec,
    base: &str,
    vehicles_at: &str,
    problems: &mut Problems,
) -> Option<Option<usize>> {
    let before = problems.0.len();
    let index = match (vehicle, kind.per_vehicle()) {
        (Some(id), true) => match spec.vehicles.iter().position(|veh| veh.id == id) {
            Some(index) => Some(index),
            None => {
                problems.push(format!("{base}/vehicle"), format!("no vehicle with id \"{id}\" in {vehicles_at}"));
                None
            }
        },
        (None, true) => {
            problems.push(format!("{base}/vehicle"), format!("{} needs a vehicle", kind.name()));
            None
        }
        (Some(_), false) => {
            problems.push(format!("{base}/vehicle"), format!("{} is not per vehicle", kind.name()));
            None
        }
        (None, false) => None,
    };
    match (kind.takes_wheel(), wheel) {
        (true, None) => problems.push(format!("{base}/wheel"), format!("{} needs a wheel", kind.name())),
        (false, Some(_)) => problems.push(format!("{base}/wheel"), "only brake_factor takes a wheel"),
        _ => {}
    }
    if kind.needs_collision() && spec.collision.is_none() {
        problems.push(format!("{base}/param"), format!("{} needs a collision block", kind.name()));
    }
    (problems.0.len() == before).then_some(index)
}

/// One resolved, validated parameter.
#[derive(Clone, Debug, PartialEq)]
pub struct Param {
    /// What it varies.
    pub kind: ParamKind,
    /// Vehicle index (per-vehicle parameters).
    pub vehicle: Option<usize>,
    /// Wheel (brake factors).
    pub wheel: Option<Wheel>,
    /// Obstacle index (obstacle parameters).
    pub obstacle: Option<usize>,
    /// Bounds in physical units.
    pub min: f64,
    /// Upper bound.
    pub max: f64,
}

impl Param {
    /// Physical value of normalised coordinate `x` (clipped to [0, 1]).
    pub fn value(&self, x: f64) -> f64 {
        self.min + x.clamp(0.0, 1.0) * (self.max - self.min)
    }

    /// Normalised coordinate of physical value `v`.
    pub fn normalise(&self, v: f64) -> f64 {
        ((v - self.min) / (self.max - self.min)).clamp(0.0, 1.0)
    }
}

/// Most `fit.vary` entries of one fit.
pub const MAX_VARY: usize = 64;

/// The validated parameter space.
#[derive(Clone, Debug, PartialEq)]
pub struct ParameterSpace {
    /// Parameters in `fit.vary` order.
    pub params: Vec<Param>,
}

impl ParameterSpace {
    /// Resolve and check `fit.vary` against the case (`base` is the pointer of the list).
    pub fn new(vary: &[VarySpec], spec: &CaseSpec, base: &str, problems: &mut Problems) -> Option<Self> {
        if vary.is_empty() {
            problems.push(base, "a fit needs at least one vary entry");
            return None;
        }
        if vary.len() > MAX_VARY {
            problems.push(base, format!("at most {MAX_VARY} vary entries"));
            return None;
        }
        let before = problems.0.len();
        let mut params = Vec::with_capacity(vary.len());
        for (i, v) in vary.iter().enumerate() {
            let p = format!("{base}/{i}");
            let vehicle =
                resolve_entry(v.param, v.vehicle.as_deref(), v.wheel, spec, &p, "/vehicles", problems).flatten();
            let obstacle = match (&v.obstacle, v.param.per_obstacle()) {
                (Some(id), true) => {
                    let index = spec.obstacles.iter().position(|o| &o.id == id);
                    if index.is_none() {
                        problems.push(format!("{p}/obstacle"), format!("no obstacle with id \"{id}\" in /obstacles"));
                    }
                    index
                }
                (None, true) => {
                    problems.push(format!("{p}/obstacle"), format!("{} needs an obstacle", v.param.name()));
                    None
                }
                (Some(_), false) => {
                    problems.push(format!("{p}/obstacle"), format!("{} is not per obstacle", v.param.name()));
                    None
                }
                (None, false) => None,
            };
            let (lo, hi) = v.param.limits_for(spec);
            problems.range(&format!("{p}/min"), v.min, lo, hi, "");
            problems.range(&format!("{p}/max"), v.max, lo, hi, "");
            if v.min.is_finite() && v.max.is_finite() && v.max <= v.min {
                problems.push(format!("{p}/max"), format!("empty bounds: max {} must exceed min {}", v.max, v.min));
            }
            if params.iter().any(|q: &Param| {
                q.kind == v.param && q.vehicle == vehicle && q.wheel == v.wheel && q.obstacle == obstacle
            }) {
                problems.push(format!("{p}/param"), "this parameter is varied twice");
            }
            params.push(Param { kind: v.param, vehicle, wheel: v.wheel, obstacle, min: v.min, max: v.max });
        }
        (problems.0.len() == before).then_some(Self { params })
    }

    /// Number of parameters d.
    pub fn dim(&self) -> usize {
        self.params.len()
    }

    /// Physical values of a normalised point.
    pub fn values(&self, x: &[f64]) -> Vec<f64> {
        self.params.iter().zip(x).map(|(p, &xi)| p.value(xi)).collect()
    }

    /// The base case with physical `values` applied.
    pub fn apply(&self, base: &Case, values: &[f64]) -> Case {
        let mut case = base.clone();
        // The tangent for the POI offset is the nominal one, so offset and normal stay independent.
        let nominal_tangent = base.collision.map(|c| perp(c.contact.normal));
        // Speed and course as given; the velocity is rebuilt from both once all values are in.
        let mut speed_course: Vec<(f64, f64)> = (0..base.motions.len())
            .map(|i| {
                let at = &base.spec.motion_of(i).at_impact;
                (at.speed_mps, at.course_deg.unwrap_or(at.heading_deg).to_radians())
            })
            .collect();
        for (p, &v) in self.params.iter().zip(values) {
            match p.kind {
                ParamKind::SpeedMps => speed_course[p.vehicle.expect("resolved")].0 = v,
                ParamKind::CourseDeg => speed_course[p.vehicle.expect("resolved")].1 = v.to_radians(),
                ParamKind::YawRateDps => case.motions[p.vehicle.expect("resolved")].state.yaw_rate_rps = v.to_radians(),
                ParamKind::Restitution | ParamKind::ImpulseRatio => {
                    let c = case.collision.as_mut().expect("validated: collision present");
                    c.model = with_model_value(c.model, p.kind, v);
                }
                ParamKind::CollisionPointOffsetM => {
                    let c = case.collision.as_mut().expect("validated");
                    let base_point = base.collision.expect("validated").contact.point_m;
                    c.contact.point_m = base_point + nominal_tangent.expect("validated") * v;
                }
                ParamKind::NormalDeg => {
                    case.collision.as_mut().expect("validated").contact.normal = unit(v.to_radians());
                }
                ParamKind::SteeringWheelDeg | ParamKind::SteeringRiseS => {
                    let m = &mut case.motions[p.vehicle.expect("resolved")];
                    m.controls.steering = reshape_programme(&m.controls.steering, p.kind, v);
                }
                ParamKind::BrakeFactor => {
                    let m = &mut case.motions[p.vehicle.expect("resolved")];
                    m.controls.brake_factors.0[p.wheel.expect("validated").index()] = v;
                }
                ParamKind::Friction => case.friction = v,
                ParamKind::ObstacleRestitution => case.obstacles[p.obstacle.expect("resolved")].restitution = v,
                ParamKind::ObstacleImpulseRatio => case.obstacles[p.obstacle.expect("resolved")].impulse_ratio = v,
                ParamKind::SecondaryRestitution | ParamKind::SecondaryImpulseRatio => {
                    let c = case.collision.as_mut().expect("validated: collision present");
                    c.secondary = with_model_value(
                        c.secondary,
                        if p.kind == ParamKind::SecondaryRestitution {
                            ParamKind::Restitution
                        } else {
                            ParamKind::ImpulseRatio
                        },
                        v,
                    );
                }
            }
        }
        for (m, (speed, course)) in case.motions.iter_mut().zip(speed_course) {
            m.state.velocity_mps = unit(course) * speed;
        }
        case
    }

    /// Write physical `values` into a copy of the submitted case document (the report's `case`).
    pub fn write_back(&self, spec: &CaseSpec, applied: &Case, values: &[f64]) -> CaseSpec {
        let mut out = spec.clone();
        for (p, &v) in self.params.iter().zip(values) {
            let vehicle_id = p.vehicle.map(|i| spec.vehicles[i].id.clone());
            let motion = vehicle_id.as_ref().and_then(|id| out.motion.iter_mut().find(|m| &m.vehicle == id));
            match (p.kind, motion) {
                (ParamKind::SpeedMps, Some(m)) => m.at_impact.speed_mps = v,
                (ParamKind::CourseDeg, Some(m)) => m.at_impact.course_deg = Some(v),
                (ParamKind::YawRateDps, Some(m)) => m.at_impact.yaw_rate_dps = v,
                (ParamKind::SteeringWheelDeg | ParamKind::SteeringRiseS, Some(m)) => {
                    let steering = &applied.motions[p.vehicle.expect("resolved")].controls.steering;
                    m.after_impact.steering_wheel_deg =
                        steering.points().iter().map(|&(t, a)| [t, a.to_degrees()]).collect();
                }
                (ParamKind::BrakeFactor, Some(m)) => {
                    let b = &mut m.after_impact.brake_factors;
                    match p.wheel.expect("validated") {
                        Wheel::FrontLeft => b.front_left = v,
                        Wheel::FrontRight => b.front_right = v,
                        Wheel::RearLeft => b.rear_left = v,
                        Wheel::RearRight => b.rear_right = v,
                    }
                }
                (ParamKind::Friction, _) => out.road.friction = v,
                (ParamKind::ObstacleRestitution, _) => out.obstacles[p.obstacle.expect("resolved")].restitution = v,
                (ParamKind::ObstacleImpulseRatio, _) => out.obstacles[p.obstacle.expect("resolved")].impulse_ratio = v,
                (ParamKind::Restitution, _) => out.collision.as_mut().expect("validated").restitution = v,
                (ParamKind::SecondaryRestitution, _) => {
                    out.collision.as_mut().expect("validated").secondary.restitution = v
                }
                (ParamKind::SecondaryImpulseRatio, _) => {
                    out.collision.as_mut().expect("validated").secondary.impulse_ratio = v
                }
                (ParamKind::ImpulseRatio, _) => {
                    let c = out.collision.as_mut().expect("validated");
                    c.impulse_ratio = match c.impulse_ratio {
                        ImpulseRatioSpec::Value(_) => ImpulseRatioSpec::Value(v),
                        ImpulseRatioSpec::FractionOfCritical { .. } => {
                            ImpulseRatioSpec::FractionOfCritical { fraction_of_critical: v }
                        }
                    };
                }
                (ParamKind::CollisionPointOffsetM, _) => {
                    let point = applied.collision.expect("validated").contact.point_m;
                    out.collision.as_mut().expect("validated").point_m = [point.x, point.y];
                }
                (ParamKind::NormalDeg, _) => {
                    let c = out.collision.as_mut().expect("validated");
                    c.normal_deg = Some(v);
                    c.normal = None;
                    c.tangent_deg = None;
                }
                (_, None) => {}
            }
        }
        out
    }
}

fn with_model_value(model: CollisionModel, kind: ParamKind, v: f64) -> CollisionModel {
    match (model, kind) {
        (CollisionModel::KudlichSlibar { impulse_ratio, .. }, ParamKind::Restitution) => {
            CollisionModel::KudlichSlibar { restitution: v, impulse_ratio }
        }
        (CollisionModel::KudlichSlibar { restitution, .. }, _) => {
            CollisionModel::KudlichSlibar { restitution, impulse_ratio: v }
        }
        (CollisionModel::Brach { ratio, .. }, ParamKind::Restitution) => {
            CollisionModel::Brach { restitution: v, ratio }
        }
        (CollisionModel::Brach { restitution, ratio }, _) => CollisionModel::Brach {
            restitution,
            ratio: match ratio {
                BrachRatio::Signed(_) => BrachRatio::Signed(v),
                BrachRatio::FractionOfCritical(_) => BrachRatio::FractionOfCritical(v),
            },
        },
    }
}

/// Default rise time for a programme created by a `steering_wheel_deg` parameter, s.
pub const DEFAULT_STEERING_RISE_S: f64 = 0.25;

/// A programme with its final angle set to `v_deg` (angles scaled) or its last time set to `v_s`
/// (times scaled); a programme without a non-zero final angle becomes a ramp.
fn reshape_programme(programme: &SteeringProgramme, kind: ParamKind, v: f64) -> SteeringProgramme {
    let pts = programme.points();
    let last = pts.last().copied();
    match kind {
        ParamKind::SteeringWheelDeg => {
            let target = v.to_radians();
            match last {
                Some((_, a)) if a != 0.0 && pts.len() >= 2 => {
                    SteeringProgramme::new(pts.iter().map(|&(t, ai)| (t, ai * target / a)).collect())
                }
                Some((t, _)) if t > 0.0 => SteeringProgramme::ramp(target, t),
                _ => SteeringProgramme::ramp(target, DEFAULT_STEERING_RISE_S),
            }
        }
        _ => match last {
            Some((t, _)) if t > 0.0 && pts.len() >= 2 => {
                SteeringProgramme::new(pts.iter().map(|&(ti, a)| (ti * v / t, a)).collect())
            }
            // No programme yet: a zero ramp whose rise time a steering_wheel_deg parameter keeps.
            Some((_, a)) => SteeringProgramme::ramp(a, v),
            None => SteeringProgramme::ramp(0.0, v),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn programme_reshaping_keeps_the_shape() {
        let p = SteeringProgramme::new(vec![(0.0, 0.0), (0.1, -1.0), (0.25, -2.0)]);
        let scaled = reshape_programme(&p, ParamKind::SteeringWheelDeg, -90.0);
        assert!((scaled.points()[1].1 + 45f64.to_radians()).abs() < 1e-12);
        assert!((scaled.points()[2].1 + 90f64.to_radians()).abs() < 1e-12);
        let slower = reshape_programme(&p, ParamKind::SteeringRiseS, 0.5);
        assert!((slower.points()[1].0 - 0.2).abs() < 1e-12 && (slower.points()[2].0 - 0.5).abs() < 1e-12);
        // From nothing: a ramp of the default rise time; then its rise can be varied.
        let ramp = reshape_programme(&SteeringProgramme::default(), ParamKind::SteeringWheelDeg, -180.0);
        assert_eq!(ramp.points().len(), 2);
        assert!((ramp.points()[1].0 - DEFAULT_STEERING_RISE_S).abs() < 1e-12);
        let zero_first = reshape_programme(&SteeringProgramme::default(), ParamKind::SteeringRiseS, 0.3);
        let then = reshape_programme(&zero_first, ParamKind::SteeringWheelDeg, -100.0);
        assert!((then.points()[1].0 - 0.3).abs() < 1e-12);
        assert!((then.points()[1].1 + 100f64.to_radians()).abs() < 1e-12);
    }
}
