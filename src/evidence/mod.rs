//! Scene evidence, its normalisation and the fit error (physics.md §9.1), and the penalties a fit
//! adds to unphysical evaluations (§9.2).
//!
//! [`EvidenceSpec`] is the case's `evidence` block as submitted (degrees, JSON names).
//! [`Evidence::new`] validates it into SI form, resolves vehicle ids, resamples tyre marks and fixes
//! the normalisation scales S_v and Ψ_v from the evidence and the nominal impact poses, so the
//! scales never depend on fitted parameters. [`Evidence::error_percent`] is the optimizer's inner
//! loop: with a reused [`EvidenceScratch`] it does not allocate once the scratch has grown.
//! [`Evidence::residuals`] gives the per-term report of `crashfit.fit/1`.
//!
//! Here: the validated targets and their scales. Scoring (`score.rs`), the tyre-mark geometry
//! (`marks.rs`) and the penalties (`penalty.rs`) are submodules whose items are re-exported here.

mod likelihood;
mod marks;
mod penalty;
mod score;

pub use crate::document::evidence::{
    EdrEvidence, EdrQuantity, EvidenceSpec, IntermediateEvidence, RestEvidence, TireMarkEvidence,
    DEFAULT_SIGMA_EDR_MPS, DEFAULT_SIGMA_HEADING_DEG, DEFAULT_SIGMA_MARK_M, DEFAULT_SIGMA_POSITION_M,
};
use crate::geom::{wrap_angle, Vec2};
use crate::validate::Problems;
use crate::vehicle::Wheel;
pub use likelihood::{StandardResidual, LOG_LIKELIHOOD_NOT_AT_REST};
pub use penalty::{
    penalty_not_at_rest, penalty_poi_outside, penalty_separating, PENALTY_DEGENERATE, PENALTY_INVALID_NUMERIC,
    POI_OUTSIDE_TOLERANCE_M,
};
pub use score::{EvidenceScratch, Residual, ResidualComponent, ResidualKind, SimulatedVehicle};

/// Spacing of the resampled tyre-mark points, m of mark length.
pub const MARK_RESAMPLE_SPACING_M: f64 = 0.25;
/// Distance within which a mark point counts as matched in `share_within_0_3_m`, m.
pub const MARK_MATCH_DISTANCE_M: f64 = 0.3;
/// Longest accepted tyre mark, m (bounds the inner-loop work).
pub const MAX_MARK_LENGTH_M: f64 = 1000.0;
/// Floor of the position scale S_v, m.
pub const MIN_POSITION_SCALE_M: f64 = 1.0;
/// Floor of the heading scale Ψ_v, rad (30°).
pub const MIN_HEADING_SCALE_RAD: f64 = std::f64::consts::PI / 6.0;
/// Floor of an EDR target's scale, m/s.
pub const MIN_EDR_SCALE_MPS: f64 = 1.0;
/// Largest accepted evidence weight.
pub const MAX_WEIGHT: f64 = 1000.0;
/// Weight of the heading term relative to the position term when matching intermediate poses (c_ψ).
pub const INTERMEDIATE_HEADING_FACTOR: f64 = 1.0;

/// Largest |coordinate| of an evidence position or mark point, m.
pub const MAX_COORDINATE_M: f64 = 1.0e6;
/// Largest |heading| of an evidence pose, deg (unwrapped).
pub const MAX_HEADING_DEG: f64 = 7200.0;
/// Largest |value| and tolerance of an EDR target, m/s.
pub const MAX_EDR_MPS: f64 = 100.0;
/// Largest accepted position, mark or EDR σ, in its unit.
pub const MAX_SIGMA: f64 = 100.0;
/// Largest accepted heading σ, degrees.
pub const MAX_SIGMA_HEADING_DEG: f64 = 180.0;
// ---------------------------------------------------------------------------------------------
// Validated evidence
// ---------------------------------------------------------------------------------------------

#[derive(Clone, Debug)]
struct PoseTarget {
    vehicle: usize,
    position_m: Vec2,
    heading_rad: Option<f64>,
    wrap: bool,
    weight: f64,
    /// Measurement σ per position coordinate, m.
    sigma_position_m: f64,
    /// Measurement σ of the heading, rad.
    sigma_heading_rad: f64,
}

#[derive(Clone, Debug)]
struct MarkTarget {
    vehicle: Option<usize>,
    wheel: Option<Wheel>,
    points_m: Vec<Vec2>,
    scale_m: f64,
    weight: f64,
    /// Measurement σ of the RMS distance, m.
    sigma_m: f64,
}

#[derive(Clone, Debug)]
struct EdrTarget {
    vehicle: usize,
    quantity: EdrQuantity,
    value: f64,
    tolerance: f64,
    weight: f64,
    /// Measurement σ, m/s.
    sigma_mps: f64,
}

/// A σ given or defaulted, checked in (0, `max`] at `pointer`.
fn sigma(problems: &mut Problems, pointer: &str, given: Option<f64>, default: f64, max: f64, unit: &str) -> f64 {
    if let Some(v) = given {
        problems.above(pointer, v, 0.0, max, unit);
    }
    given.unwrap_or(default)
}

/// Validated evidence in SI form, with its normalisation scales (physics.md §9.1).
#[derive(Clone, Debug)]
pub struct Evidence {
    vehicle_ids: Vec<String>,
    position_scale_m: Vec<f64>,
    heading_scale_rad: Vec<f64>,
    rest: Vec<PoseTarget>,
    intermediate: Vec<PoseTarget>,
    /// Per vehicle, its intermediate indices in listed order.
    intermediate_by_vehicle: Vec<Vec<usize>>,
    ordered: bool,
    marks: Vec<MarkTarget>,
    edr: Vec<EdrTarget>,
    weight_sum: f64,
    term_count: usize,
}

fn vec(p: [f64; 2]) -> Vec2 {
    Vec2::new(p[0], p[1])
}

fn check_point(problems: &mut Problems, pointer: &str, p: [f64; 2]) {
    problems.range(&format!("{pointer}/0"), p[0], -MAX_COORDINATE_M, MAX_COORDINATE_M, "m");
    problems.range(&format!("{pointer}/1"), p[1], -MAX_COORDINATE_M, MAX_COORDINATE_M, "m");
}

fn resolve(problems: &mut Problems, pointer: &str, id: &str, vehicle_ids: &[String]) -> Option<usize> {
    let found = vehicle_ids.iter().position(|v| v == id);
    if found.is_none() {
        let known = vehicle_ids.iter().map(|v| format!("\"{v}\"")).collect::<Vec<_>>().join(", ");
        problems.push(pointer, format!("unknown vehicle \"{id}\"; the case's vehicles are {known}"));
    }
    found
}

impl Evidence {
    /// Validate `spec` against the case's vehicles and build the SI form.
    ///
    /// `vehicle_ids` are the case's vehicle ids in order; `impact_poses` give, in the same order,
    /// each vehicle's nominal CG position (m) and heading (rad) at impact, from which the scales
    /// S_v and Ψ_v are fixed. Problems name JSON pointers under `base_pointer` (normally
    /// `/evidence`). Returns `None` when this call recorded any problem.
    ///
    /// # Panics
    /// If `impact_poses` and `vehicle_ids` differ in length.
    pub fn new(
        spec: &EvidenceSpec,
        vehicle_ids: &[String],
        impact_poses: &[(Vec2, f64)],
        base_pointer: &str,
        problems: &mut Problems,
    ) -> Option<Evidence> {
        assert_eq!(vehicle_ids.len(), impact_poses.len(), "one impact pose per vehicle");
        let before = problems.0.len();
        let n = vehicle_ids.len();
        let mut rest = Vec::new();
        let mut intermediate = Vec::new();
        let mut marks = Vec::new();
        let mut edr = Vec::new();
        let mut rest_seen: Vec<Option<usize>> = vec![None; n];

        #[allow(clippy::too_many_arguments)]
        let pose = |problems: &mut Problems,
                    pointer: &str,
                    vehicle: &str,
                    position: [f64; 2],
                    heading_deg: Option<f64>,
                    wrap: bool,
                    weight: f64,
                    sigmas: (Option<f64>, Option<f64>)| {
            let v = resolve(problems, &format!("{pointer}/vehicle"), vehicle, vehicle_ids);
            check_point(problems, &format!("{pointer}/position_m"), position);
            if let Some(h) = heading_deg {
                problems.range(&format!("{pointer}/heading_deg"), h, -MAX_HEADING_DEG, MAX_HEADING_DEG, "deg");
            }
            problems.range(&format!("{pointer}/weight"), weight, 0.0, MAX_WEIGHT, "");
            let sigma_position_m = sigma(
                problems,
                &format!("{pointer}/sigma_position_m"),
                sigmas.0,
                DEFAULT_SIGMA_POSITION_M,
                MAX_SIGMA,
                "m",
            );
            let sigma_heading_deg = sigma(
                problems,
                &format!("{pointer}/sigma_heading_deg"),
                sigmas.1,
                DEFAULT_SIGMA_HEADING_DEG,
                MAX_SIGMA_HEADING_DEG,
                "deg",
            );
            v.map(|vehicle| PoseTarget {
                vehicle,
                position_m: vec(position),
                heading_rad: heading_deg.map(f64::to_radians),
                wrap,
                weight,
                sigma_position_m,
                sigma_heading_rad: sigma_heading_deg.to_radians(),
            })
        };

        for (i, r) in spec.rest.iter().enumerate() {
            let pointer = format!("{base_pointer}/rest/{i}");
            let sigmas = (r.sigma_position_m, r.sigma_heading_deg);
            let target =
                pose(problems, &pointer, &r.vehicle, r.position_m, r.heading_deg, r.heading_wrap, r.weight, sigmas);
            if let Some(t) = target {
                if let Some(first) = rest_seen[t.vehicle] {
                    problems.push(
                        format!("{pointer}/vehicle"),
                        format!("vehicle \"{}\" already has a rest pose at {base_pointer}/rest/{first}", r.vehicle),
                    );
                }
                rest_seen[t.vehicle] = Some(i);
                rest.push(t);
            }
        }
        for (i, r) in spec.intermediate.iter().enumerate() {
            let pointer = format!("{base_pointer}/intermediate/{i}");
            let sigmas = (r.sigma_position_m, r.sigma_heading_deg);
            if let Some(t) = pose(problems, &pointer, &r.vehicle, r.position_m, r.heading_deg, false, r.weight, sigmas)
            {
                intermediate.push(t);
            }
        }
        for (i, m) in spec.tire_marks.iter().enumerate() {
            let pointer = format!("{base_pointer}/tire_marks/{i}");
            // An unknown id is reported here; the mark is then dropped with the whole evidence.
            let vehicle =
                m.vehicle.as_ref().and_then(|id| resolve(problems, &format!("{pointer}/vehicle"), id, vehicle_ids));
            problems.range(&format!("{pointer}/weight"), m.weight, 0.0, MAX_WEIGHT, "");
            let sigma_m =
                sigma(problems, &format!("{pointer}/sigma_m"), m.sigma_m, DEFAULT_SIGMA_MARK_M, MAX_SIGMA, "m");
            let count = problems.0.len();
            if m.points_m.len() < 2 {
                problems
                    .push(format!("{pointer}/points_m"), format!("needs at least 2 points, got {}", m.points_m.len()));
            }
            for (k, p) in m.points_m.iter().enumerate() {
                check_point(problems, &format!("{pointer}/points_m/{k}"), *p);
            }
            if problems.0.len() == count {
                let points: Vec<Vec2> = m.points_m.iter().copied().map(vec).collect();
                let length: f64 = points.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
                if length <= 1e-9 {
                    problems.push(format!("{pointer}/points_m"), "all points coincide; a mark needs a length");
                } else if length > MAX_MARK_LENGTH_M {
                    problems.push(
                        format!("{pointer}/points_m"),
                        format!("mark is {length:.1} m long; at most {MAX_MARK_LENGTH_M} m is accepted"),
                    );
                } else {
                    marks.push(MarkTarget {
                        vehicle,
                        wheel: m.wheel,
                        points_m: marks::resample(&points, MARK_RESAMPLE_SPACING_M),
                        scale_m: 0.0,
                        weight: m.weight,
                        sigma_m,
                    });
                }
            }
        }
        for (i, e) in spec.edr.iter().enumerate() {
            let pointer = format!("{base_pointer}/edr/{i}");
            let v = resolve(problems, &format!("{pointer}/vehicle"), &e.vehicle, vehicle_ids);
            let lo = if e.quantity.is_signed() { -MAX_EDR_MPS } else { 0.0 };
            problems.range(&format!("{pointer}/value"), e.value, lo, MAX_EDR_MPS, "m/s");
            problems.range(&format!("{pointer}/tolerance"), e.tolerance, 0.0, MAX_EDR_MPS, "m/s");
            problems.range(&format!("{pointer}/weight"), e.weight, 0.0, MAX_WEIGHT, "");
            let sigma_mps =
                sigma(problems, &format!("{pointer}/sigma_mps"), e.sigma_mps, DEFAULT_SIGMA_EDR_MPS, MAX_SIGMA, "m/s");
            if let Some(vehicle) = v {
                edr.push(EdrTarget {
                    vehicle,
                    quantity: e.quantity,
                    value: e.value,
                    tolerance: e.tolerance,
                    weight: e.weight,
                    sigma_mps,
                });
            }
        }
        if problems.0.len() != before {
            return None;
        }

        // Scales from the evidence and the nominal impact poses.
        let mut s = vec![MIN_POSITION_SCALE_M; n];
        let mut psi = vec![MIN_HEADING_SCALE_RAD; n];
        for t in rest.iter().chain(&intermediate) {
            let (p0, h0) = impact_poses[t.vehicle];
            s[t.vehicle] = s[t.vehicle].max((t.position_m - p0).norm());
            if let Some(h) = t.heading_rad {
                let d = if t.wrap { wrap_angle(h - h0) } else { h - h0 };
                psi[t.vehicle] = psi[t.vehicle].max(d.abs());
            }
        }
        for m in &marks {
            if let Some(v) = m.vehicle {
                let p0 = impact_poses[v].0;
                for q in &m.points_m {
                    s[v] = s[v].max((q - p0).norm());
                }
            }
        }
        let s_max = s.iter().copied().fold(MIN_POSITION_SCALE_M, f64::max);
        for m in &mut marks {
            m.scale_m = m.vehicle.map_or(s_max, |v| s[v]);
        }

        let mut intermediate_by_vehicle = vec![Vec::new(); n];
        for (i, t) in intermediate.iter().enumerate() {
            intermediate_by_vehicle[t.vehicle].push(i);
        }
        let pose_terms = |t: &PoseTarget| if t.heading_rad.is_some() { 2 } else { 1 };
        let pose_weight = |t: &PoseTarget| t.weight * pose_terms(t) as f64;
        let term_count = rest.iter().chain(&intermediate).map(pose_terms).sum::<usize>() + marks.len() + edr.len();
        let weight_sum = rest.iter().chain(&intermediate).map(pose_weight).sum::<f64>()
            + marks.iter().map(|m| m.weight).sum::<f64>()
            + edr.iter().map(|e| e.weight).sum::<f64>();
        if term_count > 0 && weight_sum <= 0.0 {
            problems.push(base_pointer, "every evidence weight is 0; at least one weight must be > 0 (Σw must be > 0)");
            return None;
        }
        Some(Evidence {
            vehicle_ids: vehicle_ids.to_vec(),
            position_scale_m: s,
            heading_scale_rad: psi,
            rest,
            intermediate,
            intermediate_by_vehicle,
            ordered: spec.ordered,
            marks,
            edr,
            weight_sum,
            term_count,
        })
    }

    /// True when there is no evidence term at all (then the error is 0).
    pub fn is_empty(&self) -> bool {
        self.term_count == 0
    }

    /// True when some term reads the simulated wheel paths (a tyre mark): only then must the
    /// run-outs record them ([`crate::motion::RunoutSettings::record_wheel_paths`]).
    pub fn reads_wheel_paths(&self) -> bool {
        !self.marks.is_empty()
    }

    /// Number of error terms: two per pose with a heading, one per pose without, one per tyre mark
    /// and one per EDR target.
    pub fn term_count(&self) -> usize {
        self.term_count
    }

    /// Σ w_i over all terms, dimensionless.
    pub fn weight_sum(&self) -> f64 {
        self.weight_sum
    }

    /// The case's vehicle ids, in vehicle order.
    pub fn vehicle_ids(&self) -> &[String] {
        &self.vehicle_ids
    }

    /// Position scale S_v of vehicle `v`, m.
    pub fn position_scale_m(&self, v: usize) -> f64 {
        self.position_scale_m[v]
    }

    /// Heading scale Ψ_v of vehicle `v`, rad.
    pub fn heading_scale_rad(&self, v: usize) -> f64 {
        self.heading_scale_rad[v]
    }

    /// True when vehicle `v` has a rest pose.
    pub fn has_rest(&self, v: usize) -> bool {
        self.rest.iter().any(|r| r.vehicle == v)
    }

    /// The resampled points of tyre mark `index` (every 0.25 m, endpoints included), m.
    pub fn mark_points(&self, index: usize) -> &[Vec2] {
        &self.marks[index].points_m
    }
}
