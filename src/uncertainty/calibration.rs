//! Synthetic collisions for calibrating the posterior (physics.md §13.5): a truth case of random
//! geometry, vehicles, brake and steering pattern and road friction, its surveyed evidence with
//! Gaussian measurement noise of the stated σ, and the case a user would submit (nominal
//! friction, friction uncertain, speeds unknown), secondary impacts on (the default). Used by
//! `cargo run --release --example calibration` and the integration tests.
//!
//! Everything derives from the seed and the case index, so a suite is reproducible.

use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde_json::json;

use crate::case::{simulate_case, Case, CaseResult, CaseSpec, ImpactKind};
use crate::collision::Regime;
use crate::fit::search::stream_rng;
use crate::geom::Vec2;
use crate::uncertainty::prior::standard_normal;
use crate::units::MPS_PER_MPH;
use crate::vehicle::VehicleSpec;

/// Random-stream tag of the calibration cases.
pub const CALIBRATION_STREAM: u64 = 0x4341_4c49;
/// The road friction every generated case states, µ.
pub const NOMINAL_FRICTION: f64 = 0.75;
/// Half-width of the uniform friction distribution around the nominal, as a share (±7 %).
pub const FRICTION_HALF_WIDTH: f64 = 0.07;
/// Measurement σ of every surveyed position coordinate, m.
pub const SIGMA_POSITION_M: f64 = 0.15;
/// Measurement σ of every surveyed heading, degrees.
pub const SIGMA_HEADING_DEG: f64 = 1.5;
/// Speed search ranges of the submitted case, mph: vehicle 1 and vehicle 2.
pub const SPEED_RANGE_MPH: [(f64, f64); 2] = [(10.0, 90.0), (5.0, 70.0)];
/// Depth of the impulse point inside an outline (crush), m.
const INSET_M: f64 = 0.15;
/// Draws of a truth before giving up on a case index.
const MAX_ATTEMPTS: u64 = 50;

/// The support of the uniform friction distribution: the nominal ± [`FRICTION_HALF_WIDTH`].
pub fn friction_range() -> (f64, f64) {
    (NOMINAL_FRICTION * (1.0 - FRICTION_HALF_WIDTH), NOMINAL_FRICTION * (1.0 + FRICTION_HALF_WIDTH))
}

/// Brake patterns [front_left, front_right, rear_left, rear_right].
const BRAKES: [[f64; 4]; 6] = [
    [1.0, 1.0, 1.0, 1.0],
    [0.5, 0.5, 0.05, 0.05],
    [0.02, 0.02, 0.02, 0.02],
    [0.01, 0.01, 0.01, 1.0],
    [0.01, 0.01, 1.0, 1.0],
    [0.01, 0.01, 1.0, 0.25],
];

/// One synthetic collision.
#[derive(Clone, Debug)]
pub struct CalibrationCase {
    /// Short description of its geometry and patterns.
    pub name: String,
    /// The case a user would submit: nominal friction, friction uncertain, the noisy evidence,
    /// speeds, restitution and impulse ratio to fit.
    pub submitted: CaseSpec,
    /// True impact speeds of vehicles 1 and 2, m/s.
    pub true_speeds_mps: [f64; 2],
    /// True road friction.
    pub true_friction: f64,
    /// The true point in the submitted case's sampled coordinates: both speeds (m/s), restitution,
    /// impulse ratio, then friction.
    pub true_theta: Vec<f64>,
    /// Secondary impacts between the two vehicles in the true run-outs.
    pub true_secondary_impacts: usize,
}

fn uniform(rng: &mut Xoshiro256PlusPlus, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

fn rotate(p: [f64; 2], heading_deg: f64) -> [f64; 2] {
    let (s, c) = heading_deg.to_radians().sin_cos();
    [c * p[0] - s * p[1], s * p[0] + c * p[1]]
}

fn named(mut v: VehicleSpec, id: &str) -> VehicleSpec {
    v.id = id.into();
    v
}

fn vehicle(rng: &mut Xoshiro256PlusPlus, id: &str) -> VehicleSpec {
    match rng.random_range(0..4) {
        0 => named(VehicleSpec::passenger_car(), id),
        1 => named(VehicleSpec::full_size_suv(), id),
        2 => named(VehicleSpec::full_size_van(), id),
        _ => {
            let mut v = named(VehicleSpec::passenger_car(), id);
            (v.mass_kg, v.length_m, v.width_m, v.wheelbase_m) = (1150.0, 4.3, 1.75, 2.55);
            v.front_overhang_m = 0.85;
            v.cg_to_front_axle_m = 0.4 * v.wheelbase_m;
            (v.front_track_m, v.rear_track_m) = (1.5, 1.5);
            v.yaw_inertia_kgm2 = VehicleSpec::yaw_inertia_rule_kgm2(v.mass_kg, v.length_m, v.wheelbase_m);
            v
        }
    }
}

fn front_x(v: &VehicleSpec) -> f64 {
    v.cg_to_front_axle_m + v.front_overhang_m
}

fn steering(rng: &mut Xoshiro256PlusPlus) -> Vec<[f64; 2]> {
    if rng.random::<f64>() < 0.4 {
        let angle = uniform(rng, 45.0, 360.0) * if rng.random::<bool>() { 1.0 } else { -1.0 };
        vec![[0.0, 0.0], [uniform(rng, 0.1, 0.4), angle]]
    } else {
        Vec::new()
    }
}

/// One side of a truth: vehicle, heading, speed, the impulse point in its body frame, brakes and
/// steering.
struct Side {
    vehicle: VehicleSpec,
    heading_deg: f64,
    speed_mps: f64,
    poi_body_m: [f64; 2],
    brakes: [f64; 4],
    steering: Vec<[f64; 2]>,
}

/// A random truth (before it is checked): a side impact or an oblique frontal, impulse point at
/// the origin.
fn draw_truth(rng: &mut Xoshiro256PlusPlus) -> (String, [Side; 2], f64, f64, f64) {
    let v1 = vehicle(rng, "v1");
    let v2 = vehicle(rng, "v2");
    let side_impact = rng.random::<f64>() < 0.6;
    let (h1, h2, poi1, poi2, normal_deg, kind) = if side_impact {
        // v1's front into v2's left side; v2 northbound.
        let delta = uniform(rng, -35.0, 35.0);
        let along = uniform(rng, -1.2, 1.2);
        let poi1 = [front_x(&v1) - INSET_M, uniform(rng, -0.5, 0.5)];
        let poi2 = [along, 0.5 * v2.width_m - INSET_M];
        (delta, 90.0, poi1, poi2, uniform(rng, -10.0, 10.0), "side")
    } else {
        // Offset frontal at an angle: v1 eastbound, v2 coming from the east-north-east.
        let h2 = 180.0 + uniform(rng, 20.0, 45.0);
        let poi1 = [front_x(&v1) - INSET_M, 0.3 * v1.width_m];
        let poi2 = [front_x(&v2) - INSET_M, 0.3 * v2.width_m];
        (0.0, h2, poi1, poi2, uniform(rng, -10.0, 10.0), "oblique frontal")
    };
    let speeds_mph = [uniform(rng, 25.0, 60.0), uniform(rng, 12.0, 45.0)];
    let brakes = [BRAKES[rng.random_range(0..BRAKES.len())], BRAKES[rng.random_range(0..BRAKES.len())]];
    let steer = [steering(rng), steering(rng)];
    let restitution = uniform(rng, 0.05, 0.25);
    let impulse_ratio = uniform(rng, 0.3, 0.9);
    let [b1, b2] = brakes;
    let [s1, s2] = steer;
    let name = format!(
        "{kind}: {} into {}, {:.0}/{:.0} mph, brakes {:?}/{:?}, steer {}/{}",
        v1.mass_kg,
        v2.mass_kg,
        speeds_mph[0],
        speeds_mph[1],
        b1,
        b2,
        s1.last().map_or(0.0, |p| p[1]).round(),
        s2.last().map_or(0.0, |p| p[1]).round()
    );
    let sides = [
        Side {
            vehicle: v1,
            heading_deg: h1,
            speed_mps: speeds_mph[0] * MPS_PER_MPH,
            poi_body_m: poi1,
            brakes: b1,
            steering: s1,
        },
        Side {
            vehicle: v2,
            heading_deg: h2,
            speed_mps: speeds_mph[1] * MPS_PER_MPH,
            poi_body_m: poi2,
            brakes: b2,
            steering: s2,
        },
    ];
    (name, sides, normal_deg, restitution, impulse_ratio)
}

fn truth_spec(sides: &[Side; 2], friction: f64, normal_deg: f64, restitution: f64, impulse_ratio: f64) -> CaseSpec {
    let motion: Vec<_> = sides
        .iter()
        .map(|s| {
            let r = rotate(s.poi_body_m, s.heading_deg);
            json!({
                "vehicle": s.vehicle.id,
                "at_impact": { "position_m": [-r[0], -r[1]], "heading_deg": s.heading_deg, "speed_mps": s.speed_mps },
                "after_impact": {
                    "brake_factors": { "front_left": s.brakes[0], "front_right": s.brakes[1],
                                       "rear_left": s.brakes[2], "rear_right": s.brakes[3] },
                    "steering_wheel_deg": s.steering
                }
            })
        })
        .collect();
    serde_json::from_value(json!({
        "format": "crashfit.case/1",
        "road": { "friction": friction },
        "vehicles": [sides[0].vehicle, sides[1].vehicle],
        "collision": { "point_m": [0.0, 0.0], "normal_deg": normal_deg, "restitution": restitution,
                       "impulse_ratio": impulse_ratio },
        "motion": motion
    }))
    .expect("a generated truth is a well-formed document")
}

/// True when a simulated truth is a usable calibration case: approaching at the impulse point,
/// no warnings, both vehicles at rest after 3–80 m of travel and at most two turns.
fn usable(sides: &[Side; 2], result: &CaseResult) -> bool {
    let Some(c) = &result.collision else { return false };
    c.regime != Regime::Separating
        && c.approach_velocity_mps[0] > 1.0
        && result.warnings.is_empty()
        && sides
            .iter()
            .all(|s| s.vehicle.distance_outside_outline_m(Vec2::new(s.poi_body_m[0], s.poi_body_m[1])) <= 0.0)
        && result
            .vehicles
            .iter()
            .all(|v| v.rest_reached && (3.0..=80.0).contains(&v.travel_m) && v.rotation_deg.abs() <= 720.0)
}

/// Calibration case `index` of the suite of `seed`, or `None` when no usable truth was drawn.
pub fn calibration_case(seed: u64, index: u64) -> Option<CalibrationCase> {
    for attempt in 0..MAX_ATTEMPTS {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(stream_rng(seed, CALIBRATION_STREAM, index, attempt));
        let (name, sides, normal_deg, restitution, impulse_ratio) = draw_truth(&mut rng);
        let (lo, hi) = friction_range();
        let friction = uniform(&mut rng, lo, hi);
        let truth = truth_spec(&sides, friction, normal_deg, restitution, impulse_ratio);
        let Ok(case) = Case::try_from(truth.clone()) else { continue };
        let Ok(result) = simulate_case(&case) else { continue };
        if !usable(&sides, &result) {
            continue;
        }
        let noisy = |rng: &mut Xoshiro256PlusPlus, vehicle: &str, p: [f64; 2], heading_deg: f64| {
            json!({
                "vehicle": vehicle,
                "position_m": [p[0] + SIGMA_POSITION_M * standard_normal(rng), p[1] + SIGMA_POSITION_M * standard_normal(rng)],
                "heading_deg": heading_deg + SIGMA_HEADING_DEG * standard_normal(rng),
                "sigma_position_m": SIGMA_POSITION_M,
                "sigma_heading_deg": SIGMA_HEADING_DEG
            })
        };
        let mut rest = Vec::new();
        let mut intermediate = Vec::new();
        for v in &result.vehicles {
            rest.push(noisy(&mut rng, &v.vehicle, v.rest.position_m, v.rest.heading_deg));
            if rng.random::<f64>() < 0.5 {
                let t = uniform(&mut rng, 0.3, 0.7) * v.rest.time_s;
                if let Some(s) = v.trajectory.iter().min_by(|a, b| (a.t_s - t).abs().total_cmp(&(b.t_s - t).abs())) {
                    intermediate.push(noisy(&mut rng, &v.vehicle, s.position_m, s.heading_deg));
                }
            }
        }
        let mut submitted = truth;
        submitted.name = Some(format!("calibration {index}: {name}"));
        submitted.road.friction = NOMINAL_FRICTION;
        for (m, (lo, hi)) in submitted.motion.iter_mut().zip(SPEED_RANGE_MPH) {
            m.at_impact.speed_mps = 0.5 * (lo + hi) * MPS_PER_MPH;
        }
        let speed = |i: usize| {
            let (lo, hi) = SPEED_RANGE_MPH[i];
            json!({ "param": "speed_mps", "vehicle": sides[i].vehicle.id, "min": lo * MPS_PER_MPH, "max": hi * MPS_PER_MPH })
        };
        submitted.evidence = Some(
            serde_json::from_value(json!({ "rest": rest, "intermediate": intermediate })).expect("evidence document"),
        );
        submitted.fit = Some(
            serde_json::from_value(json!({
                "vary": [speed(0), speed(1),
                         { "param": "restitution", "min": 0.0, "max": 0.5 },
                         { "param": "impulse_ratio", "min": 0.1, "max": 1.2 }],
                "seed": seed ^ index,
                "max_evaluations": 4000,
                "time_limit_s": 60
            }))
            .expect("fit block"),
        );
        submitted.uncertainty = Some(
            serde_json::from_value(json!({
                "inputs": [{ "param": "friction", "distribution": "uniform", "min": lo, "max": hi }],
                "seed": seed ^ index,
                "time_limit_s": 120,
                "max_evaluations": 100000
            }))
            .expect("uncertainty block"),
        );
        return Some(CalibrationCase {
            name,
            submitted,
            true_speeds_mps: [sides[0].speed_mps, sides[1].speed_mps],
            true_friction: friction,
            true_theta: vec![sides[0].speed_mps, sides[1].speed_mps, restitution, impulse_ratio, friction],
            true_secondary_impacts: result.impacts.iter().filter(|i| i.kind == ImpactKind::Vehicle).count(),
        });
    }
    None
}

/// Wilson score interval of a binomial proportion k/n at z = 1.96 (95 %).
pub fn wilson_interval(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (k, n, z) = (k as f64, n as f64, 1.959_963_984_540_054);
    let p = k / n;
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_published_values() {
        // 72 of 80: 0.9, Wilson 95 % [0.8149, 0.9485] and 0 of 10: [0, 0.2775] (Wilson 1927,
        // values from an independent evaluation of the formula, to 1e-4).
        let (lo, hi) = wilson_interval(72, 80);
        assert!((lo - 0.8149).abs() < 1e-4 && (hi - 0.9485).abs() < 1e-4, "{lo} {hi}");
        let (lo, hi) = wilson_interval(0, 10);
        assert!(lo == 0.0 && (hi - 0.2775).abs() < 1e-4, "{hi}");
    }
}
