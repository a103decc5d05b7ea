//! Scene evidence, its normalisation and the fit error (physics.md §9.1), and the penalties a fit
//! adds to unphysical evaluations (§9.2).
//!
//! [`EvidenceSpec`] is the case's `evidence` block as submitted (degrees, JSON names).
//! [`Evidence::new`] validates it into SI form, resolves vehicle ids, resamples tyre marks and fixes
//! the normalisation scales S_v and Ψ_v from the evidence and the nominal impact poses, so the
//! scales never depend on fitted parameters. [`Evidence::error_percent`] is the optimizer's inner
//! loop: with a reused [`EvidenceScratch`] it does not allocate once the scratch has grown.
//! [`Evidence::residuals`] gives the per-term report of `crashfit.fit/1`.

use serde::{Deserialize, Serialize};

pub use crate::document::evidence::{
    EdrEvidence, EdrQuantity, EvidenceSpec, IntermediateEvidence, RestEvidence, TireMarkEvidence,
};
use crate::geom::{wrap_angle, Vec2};
use crate::motion::runout::REST_SPEED_MPS;
use crate::motion::{TrajectorySample, WheelPathPoint};
use crate::validate::Problems;
use crate::vehicle::Wheel;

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

const MAX_COORDINATE_M: f64 = 1.0e6;
const MAX_HEADING_DEG: f64 = 7200.0;
const MAX_EDR_MPS: f64 = 100.0;
/// Wheel-path segments per bounding box in the mark distance search.
const CHUNK_SEGMENTS: usize = 16;

// ---------------------------------------------------------------------------------------------
// Penalties (§9.2)
// ---------------------------------------------------------------------------------------------

/// Penalty for a `separating` contact, percentage points: 1000 + 100·|V_n| (V_n in m/s).
pub fn penalty_separating(vn_mps: f64) -> f64 {
    1000.0 + 100.0 * vn_mps.abs()
}

/// Penalty for a `degenerate` or otherwise `invalid` collision, percentage points.
pub const PENALTY_DEGENERATE: f64 = 1000.0;

/// Distance the impulse point may lie outside either outline before it is penalised, m.
pub const POI_OUTSIDE_TOLERANCE_M: f64 = 0.3;

/// Penalty for an impulse point outside a vehicle outline, percentage points.
///
/// `excess_m` is how far the point lies outside the outline, m (≤ 0 inside). Up to
/// [`POI_OUTSIDE_TOLERANCE_M`] it costs nothing; beyond, 200 + 100·(excess_m − 0.3).
pub fn penalty_poi_outside(excess_m: f64) -> f64 {
    if excess_m > POI_OUTSIDE_TOLERANCE_M {
        200.0 + 100.0 * (excess_m - POI_OUTSIDE_TOLERANCE_M)
    } else {
        0.0
    }
}

/// Penalty for a vehicle not at rest by t_max, percentage points: 100·(speed at t_max / post-impact
/// speed), both in m/s. The denominator is floored at the rest speed (0.01 m/s).
pub fn penalty_not_at_rest(speed_at_tmax: f64, post_impact_speed: f64) -> f64 {
    100.0 * speed_at_tmax.abs() / post_impact_speed.abs().max(REST_SPEED_MPS)
}

/// Penalty for a run-out aborted with `invalid_numeric`, percentage points.
pub const PENALTY_INVALID_NUMERIC: f64 = 10_000.0;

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
}

#[derive(Clone, Debug)]
struct MarkTarget {
    vehicle: Option<usize>,
    wheel: Option<Wheel>,
    points_m: Vec<Vec2>,
    scale_m: f64,
    weight: f64,
}

#[derive(Clone, Debug)]
struct EdrTarget {
    vehicle: usize,
    quantity: EdrQuantity,
    value: f64,
    tolerance: f64,
    weight: f64,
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

/// One vehicle's simulated run-out, as the scorer reads it. All values SI, world frame.
#[derive(Clone, Copy, Debug)]
pub struct SimulatedVehicle<'a> {
    /// Stored trajectory samples (t_s, CG position, unwrapped heading, …).
    pub trajectory: &'a [TrajectorySample],
    /// Contact paths per wheel in [`Wheel::ALL`] order.
    pub wheel_paths: &'a [Vec<WheelPathPoint>; 4],
    /// CG position at rest (or at t_max), m.
    pub rest_position_m: Vec2,
    /// Heading at rest (or at t_max), rad, unwrapped.
    pub rest_heading_rad: f64,
    /// Pre-impact CG speed, m/s.
    pub impact_speed_mps: f64,
    /// Magnitude of the CG velocity change, m/s.
    pub delta_v_mps: f64,
    /// CG velocity change in the vehicle frame at impact (x longitudinal, y lateral), m/s.
    pub delta_v_body_mps: Vec2,
}

/// Reusable working storage for [`Evidence::error_percent`]; keep one per thread.
#[derive(Clone, Debug, Default)]
pub struct EvidenceScratch {
    /// Ordered-matching DP table, K×N.
    dp: Vec<f64>,
    /// Matched trajectory sample per intermediate target (`usize::MAX`: empty trajectory).
    matched: Vec<usize>,
    /// Bounding boxes per (vehicle, wheel) path, index 4·v + k.
    chunks: Vec<Vec<Chunk>>,
    /// Whether `chunks[i]` has been built for the current call.
    chunks_ready: Vec<bool>,
}

#[derive(Clone, Copy, Debug)]
struct Chunk {
    min: Vec2,
    max: Vec2,
    /// First point index; the chunk covers segments first..last (points first..=last).
    first: usize,
    last: usize,
}

/// What a residual row describes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum ResidualKind {
    /// A rest pose.
    Rest,
    /// An intermediate pose.
    Intermediate,
    /// A tyre mark.
    TireMark,
    /// An EDR target.
    Edr,
}

/// Which part of an evidence item a residual row scores.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum ResidualComponent {
    /// Position of a pose.
    Position,
    /// Heading of a pose.
    Heading,
    /// RMS distance of a tyre mark.
    Rms,
    /// EDR pre-impact speed.
    ImpactSpeedMps,
    /// EDR ΔV magnitude.
    DeltaVMps,
    /// EDR longitudinal ΔV.
    DeltaVLongitudinalMps,
    /// EDR lateral ΔV.
    DeltaVLateralMps,
}

impl From<EdrQuantity> for ResidualComponent {
    fn from(q: EdrQuantity) -> Self {
        match q {
            EdrQuantity::ImpactSpeedMps => ResidualComponent::ImpactSpeedMps,
            EdrQuantity::DeltaVMps => ResidualComponent::DeltaVMps,
            EdrQuantity::DeltaVLongitudinalMps => ResidualComponent::DeltaVLongitudinalMps,
            EdrQuantity::DeltaVLateralMps => ResidualComponent::DeltaVLateralMps,
        }
    }
}

/// One term of the fit error, as reported in `crashfit.fit/1` `residuals`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Residual {
    /// Evidence kind.
    pub kind: ResidualKind,
    /// Scored component.
    pub component: ResidualComponent,
    /// The evidence's vehicle id; null for a tyre mark of unknown vehicle.
    pub vehicle: Option<String>,
    /// Index of the item in its evidence list.
    pub index: usize,
    /// Simulated minus target x, m (position terms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dx_m: Option<f64>,
    /// Simulated minus target y, m (position terms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dy_m: Option<f64>,
    /// Distance between simulated and target position, m (position terms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance_m: Option<f64>,
    /// Signed Δψ = ψ_sim − ψ_target, degrees; wrapped for intermediate poses and wrapped rest
    /// headings (heading terms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading_deg: Option<f64>,
    /// RMS distance of the resampled mark points to the chosen wheel path, m (tyre marks).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rms_m: Option<f64>,
    /// Time after impact of the matched trajectory sample, s (intermediate poses).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub matched_time_s: Option<f64>,
    /// Vehicle whose wheel the mark was matched to (tyre marks).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub matched_vehicle: Option<String>,
    /// Wheel the mark was matched to (tyre marks).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wheel: Option<Wheel>,
    /// Share of the resampled mark points within 0.3 m of the chosen wheel path, 0..1 (tyre marks).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub share_within_0_3_m: Option<f64>,
    /// Simulated value, m/s (EDR).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub simulated: Option<f64>,
    /// Target value, m/s (EDR).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<f64>,
    /// Normalised error e_i, dimensionless.
    pub error: f64,
    /// Weight w_i, dimensionless.
    pub weight: f64,
    /// 100·w_i·e_i/Σw, percentage points; the rows sum to the error %.
    pub contribution_percent: f64,
}

/// One scored term, before it is summed or reported.
#[derive(Clone, Copy, Debug)]
struct Term {
    kind: ResidualKind,
    component: ResidualComponent,
    vehicle: Option<usize>,
    index: usize,
    delta_m: Option<Vec2>,
    heading_rad: Option<f64>,
    rms_m: Option<f64>,
    matched_time_s: Option<f64>,
    matched: Option<(usize, Wheel)>,
    share: Option<f64>,
    simulated: Option<f64>,
    target: Option<f64>,
    error: f64,
    weight: f64,
}

impl Term {
    fn new(kind: ResidualKind, component: ResidualComponent, vehicle: Option<usize>, index: usize) -> Self {
        Self {
            kind,
            component,
            vehicle,
            index,
            delta_m: None,
            heading_rad: None,
            rms_m: None,
            matched_time_s: None,
            matched: None,
            share: None,
            simulated: None,
            target: None,
            error: 0.0,
            weight: 0.0,
        }
    }
}

struct MarkFit {
    rms_m: f64,
    matched: Option<(usize, Wheel)>,
    share: f64,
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

/// Points every `spacing` m of arc length along `points`, first and last included.
fn resample(points: &[Vec2], spacing: f64) -> Vec<Vec2> {
    let mut out = vec![points[0]];
    let mut next = spacing; // arc length of the next sample
    let mut s0 = 0.0; // arc length at the start of the current segment
    for w in points.windows(2) {
        let len = (w[1] - w[0]).norm();
        while len > 0.0 && next < s0 + len {
            out.push(w[0] + (w[1] - w[0]) * ((next - s0) / len));
            next += spacing;
        }
        s0 += len;
    }
    let last = points[points.len() - 1];
    if (last - out[out.len() - 1]).norm() > 1e-9 {
        out.push(last);
    }
    out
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

        let pose = |problems: &mut Problems,
                    pointer: &str,
                    vehicle: &str,
                    position: [f64; 2],
                    heading_deg: Option<f64>,
                    wrap: bool,
                    weight: f64| {
            let v = resolve(problems, &format!("{pointer}/vehicle"), vehicle, vehicle_ids);
            check_point(problems, &format!("{pointer}/position_m"), position);
            if let Some(h) = heading_deg {
                problems.range(&format!("{pointer}/heading_deg"), h, -MAX_HEADING_DEG, MAX_HEADING_DEG, "deg");
            }
            problems.range(&format!("{pointer}/weight"), weight, 0.0, MAX_WEIGHT, "");
            v.map(|vehicle| PoseTarget {
                vehicle,
                position_m: vec(position),
                heading_rad: heading_deg.map(f64::to_radians),
                wrap,
                weight,
            })
        };

        for (i, r) in spec.rest.iter().enumerate() {
            let pointer = format!("{base_pointer}/rest/{i}");
            let target = pose(problems, &pointer, &r.vehicle, r.position_m, r.heading_deg, r.heading_wrap, r.weight);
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
            if let Some(t) = pose(problems, &pointer, &r.vehicle, r.position_m, r.heading_deg, false, r.weight) {
                intermediate.push(t);
            }
        }
        for (i, m) in spec.tire_marks.iter().enumerate() {
            let pointer = format!("{base_pointer}/tire_marks/{i}");
            // An unknown id is reported here; the mark is then dropped with the whole evidence.
            let vehicle =
                m.vehicle.as_ref().and_then(|id| resolve(problems, &format!("{pointer}/vehicle"), id, vehicle_ids));
            problems.range(&format!("{pointer}/weight"), m.weight, 0.0, MAX_WEIGHT, "");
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
                        points_m: resample(&points, MARK_RESAMPLE_SPACING_M),
                        scale_m: 0.0,
                        weight: m.weight,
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
            if let Some(vehicle) = v {
                edr.push(EdrTarget {
                    vehicle,
                    quantity: e.quantity,
                    value: e.value,
                    tolerance: e.tolerance,
                    weight: e.weight,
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

    /// The resampled points of tyre mark `index` (every 0.25 m, endpoints included), m.
    pub fn mark_points(&self, index: usize) -> &[Vec2] {
        &self.marks[index].points_m
    }

    /// The fit error, percent: 100·Σ w_i e_i / Σ w_i (physics.md §9.1); 0 without evidence.
    ///
    /// `sims` holds one entry per vehicle, in vehicle order. Does not allocate once `scratch` has
    /// grown to the evidence's size. Non-finite simulated values give a non-finite error.
    ///
    /// # Panics
    /// If `sims` has fewer entries than the case has vehicles (also for [`Self::residuals`]).
    pub fn error_percent(&self, sims: &[SimulatedVehicle<'_>], scratch: &mut EvidenceScratch) -> f64 {
        if self.is_empty() {
            return 0.0;
        }
        let mut sum = 0.0;
        self.evaluate(sims, None, scratch, |t| sum += t.weight * t.error);
        100.0 * sum / self.weight_sum
    }

    /// A lower bound on [`Self::error_percent`] from the vehicles already simulated (`done[v]`):
    /// the terms of those vehicles alone (every term is ≥ 0). Terms of other vehicles, and tyre
    /// marks whose vehicle is unknown, are left out; `sims` entries of vehicles not done are not
    /// read.
    pub fn partial_error_percent(
        &self,
        sims: &[SimulatedVehicle<'_>],
        done: &[bool],
        scratch: &mut EvidenceScratch,
    ) -> f64 {
        if self.is_empty() {
            return 0.0;
        }
        let mut sum = 0.0;
        self.evaluate(sims, Some(done), scratch, |t| sum += t.weight * t.error);
        100.0 * sum / self.weight_sum
    }

    /// Every term with its raw residuals, in the order rest, intermediate, tyre marks, EDR (pose
    /// position before heading). The `contribution_percent` values sum to [`Self::error_percent`].
    pub fn residuals(&self, sims: &[SimulatedVehicle<'_>], scratch: &mut EvidenceScratch) -> Vec<Residual> {
        let mut out = Vec::with_capacity(self.term_count);
        let id = |v: usize| self.vehicle_ids[v].clone();
        self.evaluate(sims, None, scratch, |t| {
            out.push(Residual {
                kind: t.kind,
                component: t.component,
                vehicle: t.vehicle.map(id),
                index: t.index,
                dx_m: t.delta_m.map(|d| d.x),
                dy_m: t.delta_m.map(|d| d.y),
                distance_m: t.delta_m.map(|d| d.norm()),
                heading_deg: t.heading_rad.map(f64::to_degrees),
                rms_m: t.rms_m,
                matched_time_s: t.matched_time_s,
                matched_vehicle: t.matched.map(|(v, _)| id(v)),
                wheel: t.matched.map(|(_, w)| w),
                share_within_0_3_m: t.share,
                simulated: t.simulated,
                target: t.target,
                error: t.error,
                weight: t.weight,
                contribution_percent: 100.0 * t.weight * t.error / self.weight_sum,
            })
        });
        out
    }

    /// Score every term and hand it to `sink`, in report order; with `done`, only the terms of
    /// the vehicles marked done (see [`Self::partial_error_percent`]).
    fn evaluate(
        &self,
        sims: &[SimulatedVehicle<'_>],
        done: Option<&[bool]>,
        scratch: &mut EvidenceScratch,
        mut sink: impl FnMut(&Term),
    ) {
        assert!(sims.len() >= self.vehicle_ids.len(), "one simulated vehicle per case vehicle");
        let is_done = |v: usize| done.is_none_or(|d| d[v]);
        for (i, r) in self.rest.iter().enumerate() {
            if !is_done(r.vehicle) {
                continue;
            }
            let sim = &sims[r.vehicle];
            self.pose_terms(
                ResidualKind::Rest,
                i,
                r,
                sim.rest_position_m,
                sim.rest_heading_rad,
                None,
                r.wrap,
                &mut sink,
            );
        }
        if !self.intermediate.is_empty() {
            self.match_intermediate(sims, done, scratch);
            for (i, t) in self.intermediate.iter().enumerate() {
                if !is_done(t.vehicle) {
                    continue;
                }
                let sim = &sims[t.vehicle];
                let (p, h, time) = match sim.trajectory.get(scratch.matched[i]) {
                    Some(s) => (s.position_m, s.heading_rad, Some(s.t_s)),
                    None => (sim.rest_position_m, sim.rest_heading_rad, None),
                };
                self.pose_terms(ResidualKind::Intermediate, i, t, p, h, time, true, &mut sink);
            }
        }
        if !self.marks.is_empty() {
            let paths = 4 * self.vehicle_ids.len();
            scratch.chunks.resize_with(paths, Vec::new);
            scratch.chunks_ready.clear();
            scratch.chunks_ready.resize(paths, false);
            for (i, m) in self.marks.iter().enumerate() {
                if done.is_some() && !m.vehicle.is_some_and(is_done) {
                    continue;
                }
                let fit = self.fit_mark(m, sims, scratch);
                let mut term = Term::new(ResidualKind::TireMark, ResidualComponent::Rms, m.vehicle, i);
                term.rms_m = Some(fit.rms_m);
                term.matched = fit.matched;
                term.share = fit.matched.map(|_| fit.share);
                term.error = fit.rms_m / m.scale_m;
                term.weight = m.weight;
                sink(&term);
            }
        }
        for (i, e) in self.edr.iter().enumerate() {
            if !is_done(e.vehicle) {
                continue;
            }
            let sim = &sims[e.vehicle];
            let x = match e.quantity {
                EdrQuantity::ImpactSpeedMps => sim.impact_speed_mps,
                EdrQuantity::DeltaVMps => sim.delta_v_mps,
                EdrQuantity::DeltaVLongitudinalMps => sim.delta_v_body_mps.x,
                EdrQuantity::DeltaVLateralMps => sim.delta_v_body_mps.y,
            };
            let mut term = Term::new(ResidualKind::Edr, e.quantity.into(), Some(e.vehicle), i);
            term.simulated = Some(x);
            term.target = Some(e.value);
            term.error = ((x - e.value).abs() - e.tolerance).max(0.0) / e.value.abs().max(MIN_EDR_SCALE_MPS);
            term.weight = e.weight;
            sink(&term);
        }
    }

    /// The position term and, with a target heading, the heading term of one pose.
    #[allow(clippy::too_many_arguments)]
    fn pose_terms(
        &self,
        kind: ResidualKind,
        index: usize,
        target: &PoseTarget,
        p: Vec2,
        heading: f64,
        matched_time_s: Option<f64>,
        wrap: bool,
        sink: &mut impl FnMut(&Term),
    ) {
        let v = target.vehicle;
        let delta = p - target.position_m;
        let mut term = Term::new(kind, ResidualComponent::Position, Some(v), index);
        term.delta_m = Some(delta);
        term.matched_time_s = matched_time_s;
        term.error = delta.norm() / self.position_scale_m[v];
        term.weight = target.weight;
        sink(&term);
        if let Some(h) = target.heading_rad {
            let d = if wrap { wrap_angle(heading - h) } else { heading - h };
            let mut term = Term::new(kind, ResidualComponent::Heading, Some(v), index);
            term.heading_rad = Some(d);
            term.matched_time_s = matched_time_s;
            term.error = d.abs() / self.heading_scale_rad[v];
            term.weight = target.weight;
            sink(&term);
        }
    }

    /// Matching cost of trajectory sample `s` for intermediate target `t`.
    #[inline]
    fn match_cost(&self, t: &PoseTarget, s: &TrajectorySample) -> f64 {
        let v = t.vehicle;
        let mut c = (s.position_m - t.position_m).norm() / self.position_scale_m[v];
        if let Some(h) = t.heading_rad {
            c += INTERMEDIATE_HEADING_FACTOR * wrap_angle(s.heading_rad - h).abs() / self.heading_scale_rad[v];
        }
        c
    }

    /// Fill `scratch.matched` with each intermediate target's sample index: independent argmins,
    /// or in ordered mode the monotone assignment of least total cost (DP, O(K·N) per vehicle).
    /// Ties go to the earliest sample.
    fn match_intermediate(&self, sims: &[SimulatedVehicle<'_>], done: Option<&[bool]>, scratch: &mut EvidenceScratch) {
        scratch.matched.clear();
        scratch.matched.resize(self.intermediate.len(), usize::MAX);
        for (v, targets) in self.intermediate_by_vehicle.iter().enumerate() {
            if done.is_some_and(|d| !d[v]) {
                continue;
            }
            let traj = sims[v].trajectory;
            let n = traj.len();
            if targets.is_empty() || n == 0 {
                continue;
            }
            if !self.ordered || targets.len() == 1 {
                for &i in targets {
                    let t = &self.intermediate[i];
                    scratch.matched[i] = argmin((0..n).map(|j| self.match_cost(t, &traj[j])));
                }
                continue;
            }
            let k_count = targets.len();
            scratch.dp.clear();
            scratch.dp.resize(k_count * n, 0.0);
            let dp = &mut scratch.dp;
            let first = &self.intermediate[targets[0]];
            for (j, s) in traj.iter().enumerate() {
                dp[j] = self.match_cost(first, s);
            }
            for k in 1..k_count {
                let t = &self.intermediate[targets[k]];
                let (prev, cur) = dp[(k - 1) * n..(k + 1) * n].split_at_mut(n);
                let mut running = f64::INFINITY;
                for (j, s) in traj.iter().enumerate() {
                    running = running.min(prev[j]);
                    cur[j] = self.match_cost(t, s) + running;
                }
            }
            // Backtrack: the last target's argmin, then each earlier one's argmin up to its successor.
            let mut bound = n;
            for k in (0..k_count).rev() {
                let j = argmin(dp[k * n..k * n + bound].iter().copied());
                scratch.matched[targets[k]] = j;
                bound = j + 1;
            }
        }
    }

    /// Best wheel for a mark and its RMS distance, m.
    fn fit_mark(&self, m: &MarkTarget, sims: &[SimulatedVehicle<'_>], scratch: &mut EvidenceScratch) -> MarkFit {
        let vehicles = match m.vehicle {
            Some(v) => v..v + 1,
            None => 0..self.vehicle_ids.len(),
        };
        let limit_sq = MARK_MATCH_DISTANCE_M * MARK_MATCH_DISTANCE_M;
        let n = m.points_m.len() as f64;
        let mut best = MarkFit { rms_m: f64::INFINITY, matched: None, share: 0.0 };
        let mut best_sum = f64::INFINITY;
        for v in vehicles {
            for wheel in Wheel::ALL {
                if m.wheel.is_some_and(|w| w != wheel) {
                    continue;
                }
                let path = &sims[v].wheel_paths[wheel.index()];
                if path.is_empty() {
                    continue;
                }
                let slot = 4 * v + wheel.index();
                if !scratch.chunks_ready[slot] {
                    build_chunks(path, &mut scratch.chunks[slot]);
                    scratch.chunks_ready[slot] = true;
                }
                let chunks = &scratch.chunks[slot];
                let (mut sum, mut within, mut hint) = (0.0, 0usize, 0usize);
                let mut complete = true;
                for q in &m.points_m {
                    let d2 = path_distance_sq(*q, path, chunks, &mut hint);
                    sum += d2;
                    within += usize::from(d2 <= limit_sq);
                    if sum >= best_sum {
                        complete = false;
                        break;
                    }
                }
                if complete && sum < best_sum {
                    best_sum = sum;
                    best = MarkFit { rms_m: (sum / n).sqrt(), matched: Some((v, wheel)), share: within as f64 / n };
                }
            }
        }
        best
    }
}

/// Index of the first minimum (0 for an empty or all-NaN sequence).
#[inline]
fn argmin(values: impl Iterator<Item = f64>) -> usize {
    let (mut best, mut best_j) = (f64::INFINITY, 0);
    for (j, c) in values.enumerate() {
        if c < best {
            best = c;
            best_j = j;
        }
    }
    best_j
}

fn build_chunks(path: &[WheelPathPoint], chunks: &mut Vec<Chunk>) {
    chunks.clear();
    let last = path.len() - 1;
    let mut first = 0;
    loop {
        let end = (first + CHUNK_SEGMENTS).min(last);
        let mut min = path[first].position_m;
        let mut max = min;
        for p in &path[first + 1..=end] {
            min = min.inf(&p.position_m);
            max = max.sup(&p.position_m);
        }
        chunks.push(Chunk { min, max, first, last: end });
        if end == last {
            break;
        }
        first = end;
    }
}

#[inline]
fn segment_distance_sq(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let s = if len2 > 0.0 { ((p - a).dot(&ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
    (p - (a + ab * s)).norm_squared()
}

#[inline]
fn box_distance_sq(p: Vec2, c: &Chunk) -> f64 {
    let dx = (c.min.x - p.x).max(p.x - c.max.x).max(0.0);
    let dy = (c.min.y - p.y).max(p.y - c.max.y).max(0.0);
    dx * dx + dy * dy
}

#[inline]
fn chunk_distance_sq(p: Vec2, path: &[WheelPathPoint], c: &Chunk) -> f64 {
    if c.first == c.last {
        return (p - path[c.first].position_m).norm_squared();
    }
    let mut best = f64::INFINITY;
    for j in c.first..c.last {
        best = best.min(segment_distance_sq(p, path[j].position_m, path[j + 1].position_m));
    }
    best
}

/// Squared distance from `p` to the polyline `path`, m²; `hint` is the chunk that was nearest for
/// the previous point and is searched first so that far chunks are pruned by their boxes.
fn path_distance_sq(p: Vec2, path: &[WheelPathPoint], chunks: &[Chunk], hint: &mut usize) -> f64 {
    let start = (*hint).min(chunks.len() - 1);
    let mut best = chunk_distance_sq(p, path, &chunks[start]);
    let mut best_c = start;
    for (ci, c) in chunks.iter().enumerate() {
        if ci != start && box_distance_sq(p, c) < best {
            let d = chunk_distance_sq(p, path, c);
            if d < best {
                best = d;
                best_c = ci;
            }
        }
    }
    *hint = best_c;
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::marks::point_segment_distance;
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    /// Counts allocations made by the current thread, so the no-allocation test is not disturbed by
    /// tests running in parallel.
    struct CountingAlloc;

    thread_local! {
        static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
    }

    unsafe impl GlobalAlloc for CountingAlloc {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            ALLOCATIONS.with(|a| a.set(a.get() + 1));
            unsafe { System.alloc(layout) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            unsafe { System.dealloc(ptr, layout) }
        }
        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            ALLOCATIONS.with(|a| a.set(a.get() + 1));
            unsafe { System.realloc(ptr, layout, new_size) }
        }
    }

    #[global_allocator]
    static GLOBAL: CountingAlloc = CountingAlloc;

    fn allocations() -> usize {
        ALLOCATIONS.with(|a| a.get())
    }

    fn sample(t: f64, x: f64, y: f64, heading: f64) -> TrajectorySample {
        TrajectorySample {
            t_s: t,
            position_m: Vec2::new(x, y),
            heading_rad: heading,
            velocity_mps: Vec2::zeros(),
            yaw_rate_rps: 0.0,
            road_wheel_rad: 0.0,
            friction_work_j: 0.0,
        }
    }

    fn wp(x: f64, y: f64) -> WheelPathPoint {
        WheelPathPoint { position_m: Vec2::new(x, y), t_s: 0.0, marking: false, intensity: 0.0 }
    }

    fn close(a: Vec2, b: Vec2) -> bool {
        (a - b).norm() < 1e-12
    }

    #[test]
    fn resampling_keeps_both_ends_and_steps_along_corners() {
        // Straight [0,0]→[1,0.4]: length √1.16 = 1.0770 m → s = 0, .25, .5, .75, 1.0 and the end.
        let pts = [Vec2::new(0.0, 0.0), Vec2::new(1.0, 0.4)];
        let r = resample(&pts, 0.25);
        assert_eq!(r.len(), 6);
        let dir = Vec2::new(1.0, 0.4) / 1.16f64.sqrt();
        for (i, q) in r.iter().take(5).enumerate() {
            assert!(close(*q, dir * (0.25 * i as f64)), "{i}: {q:?}");
        }
        assert!(close(r[5], pts[1]));
        // Corner: (0,0)→(0.3,0)→(0.3,0.3), length 0.6: s = 0, 0.25, 0.5 (= (0.3, 0.2)), end.
        let pts = [Vec2::new(0.0, 0.0), Vec2::new(0.3, 0.0), Vec2::new(0.3, 0.3)];
        let r = resample(&pts, 0.25);
        assert_eq!(r.len(), 4);
        assert!(close(r[1], Vec2::new(0.25, 0.0)));
        assert!(close(r[2], Vec2::new(0.3, 0.2)));
        assert!(close(r[3], Vec2::new(0.3, 0.3)));
        // Exactly 0.5 m: the end coincides with a step and is not doubled.
        assert_eq!(resample(&[Vec2::new(0.0, 0.0), Vec2::new(0.5, 0.0)], 0.25).len(), 3);
        // Duplicate points are harmless.
        let r = resample(&[Vec2::new(0.0, 0.0), Vec2::new(0.0, 0.0), Vec2::new(0.5, 0.0)], 0.25);
        assert_eq!(r.len(), 3);
    }

    #[test]
    fn pruned_path_distance_equals_brute_force() {
        // A winding path of 500 points and query points around it; exact equality expected (same
        // segment arithmetic), checked to 1e-12 m².
        let path: Vec<WheelPathPoint> = (0..500)
            .map(|i| {
                let s = i as f64 * 0.05;
                wp(s + 2.0 * (s * 0.7).sin(), 3.0 * (s * 0.3).cos())
            })
            .collect();
        let mut chunks = Vec::new();
        build_chunks(&path, &mut chunks);
        let mut hint = 0;
        for i in 0..400 {
            let a = i as f64 * 0.173;
            let q = Vec2::new(12.0 + 14.0 * (a * 0.37).cos(), 4.0 * (a * 1.3).sin());
            let brute = path
                .windows(2)
                .map(|w| point_segment_distance(q, w[0].position_m, w[1].position_m))
                .fold(f64::INFINITY, f64::min);
            let fast = path_distance_sq(q, &path, &chunks, &mut hint).sqrt();
            assert!((fast - brute).abs() < 1e-12, "{i}: {fast} vs {brute}");
        }
        // One-point path: distance to the point.
        let single = [wp(1.0, 1.0)];
        build_chunks(&single, &mut chunks);
        let d2 = path_distance_sq(Vec2::new(4.0, 5.0), &single, &chunks, &mut hint);
        assert!((d2 - 25.0).abs() < 1e-12);
    }

    fn straight_evidence(intermediate: &[([f64; 2], Option<f64>)], ordered: bool) -> Evidence {
        let spec = EvidenceSpec {
            intermediate: intermediate
                .iter()
                .map(|(p, h)| IntermediateEvidence {
                    vehicle: "a".into(),
                    position_m: *p,
                    heading_deg: *h,
                    weight: 1.0,
                })
                .collect(),
            ordered,
            ..EvidenceSpec::default()
        };
        let mut problems = Problems::default();
        let ev = Evidence::new(&spec, &["a".to_string()], &[(Vec2::zeros(), 0.0)], "/evidence", &mut problems);
        assert!(problems.is_empty(), "{problems}");
        ev.unwrap()
    }

    #[test]
    fn ordered_dp_equals_exhaustive_search() {
        // Zig-zag path with 40 samples; 3 targets; the DP total must equal the best monotone triple
        // found by brute force (to 1e-12).
        let traj: Vec<TrajectorySample> =
            (0..40).map(|j| sample(j as f64, (j % 13) as f64, (j / 13) as f64 * 0.5, 0.3 * j as f64)).collect();
        let targets = [([9.0, 1.0], Some(20.0)), ([2.0, 0.2], None), ([6.0, 0.0], Some(-40.0))];
        let ev = straight_evidence(&targets, true);
        let paths: [Vec<WheelPathPoint>; 4] = Default::default();
        let sim = SimulatedVehicle {
            trajectory: &traj,
            wheel_paths: &paths,
            rest_position_m: Vec2::zeros(),
            rest_heading_rad: 0.0,
            impact_speed_mps: 0.0,
            delta_v_mps: 0.0,
            delta_v_body_mps: Vec2::zeros(),
        };
        let mut scratch = EvidenceScratch::default();
        ev.match_intermediate(&[sim], None, &mut scratch);
        let m = scratch.matched.clone();
        assert!(m[0] <= m[1] && m[1] <= m[2], "{m:?}");
        let cost = |k: usize, j: usize| ev.match_cost(&ev.intermediate[k], &traj[j]);
        let dp_total = cost(0, m[0]) + cost(1, m[1]) + cost(2, m[2]);
        let mut brute = f64::INFINITY;
        for a in 0..40 {
            for b in a..40 {
                for c in b..40 {
                    brute = brute.min(cost(0, a) + cost(1, b) + cost(2, c));
                }
            }
        }
        assert!((dp_total - brute).abs() < 1e-12, "{dp_total} vs {brute}");
    }

    #[test]
    fn error_percent_does_not_allocate_once_scratch_has_grown() {
        let traj: Vec<TrajectorySample> =
            (0..=1000).map(|j| sample(j as f64 * 0.01, j as f64 * 0.01, 0.0, 0.0)).collect();
        let path: Vec<WheelPathPoint> = (0..=200).map(|i| wp(i as f64 * 0.05, 0.7)).collect();
        let paths = [path.clone(), path.clone(), path.clone(), path];
        let spec: EvidenceSpec = serde_json::from_str(
            r#"{ "rest": [ { "vehicle": "a", "position_m": [10, 0.3], "heading_deg": 5 } ],
                 "intermediate": [ { "vehicle": "a", "position_m": [3, 0.1] }, { "vehicle": "a", "position_m": [6, 0] } ],
                 "tire_marks": [ { "points_m": [[1, 0.5], [8, 0.6]] }, { "vehicle": "a", "points_m": [[0, 1], [3, 1]] } ],
                 "edr": [ { "vehicle": "a", "quantity": "delta_v_mps", "value": 5 } ] }"#,
        )
        .unwrap();
        let mut problems = Problems::default();
        let ev = Evidence::new(&spec, &["a".to_string()], &[(Vec2::zeros(), 0.0)], "/evidence", &mut problems).unwrap();
        let sim = SimulatedVehicle {
            trajectory: &traj,
            wheel_paths: &paths,
            rest_position_m: Vec2::new(10.0, 0.0),
            rest_heading_rad: 0.0,
            impact_speed_mps: 10.0,
            delta_v_mps: 4.0,
            delta_v_body_mps: Vec2::new(-4.0, 0.0),
        };
        let sims = [sim];
        let mut scratch = EvidenceScratch::default();
        let first = ev.error_percent(&sims, &mut scratch);
        // The counter sees this thread's allocations.
        let probe = allocations();
        drop(std::hint::black_box(vec![1u8; 16]));
        assert!(allocations() > probe);
        let before = allocations();
        let mut again = 0.0;
        for _ in 0..10 {
            again = ev.error_percent(&sims, &mut scratch);
        }
        assert_eq!(allocations() - before, 0, "error_percent allocated");
        assert_eq!(first, again);
        assert!(first > 0.0);
    }

    #[test]
    fn penalties_follow_section_9_2() {
        assert_eq!(penalty_separating(-2.5), 1250.0);
        assert_eq!(PENALTY_DEGENERATE, 1000.0);
        assert_eq!(penalty_poi_outside(0.25), 0.0);
        assert_eq!(penalty_poi_outside(0.3), 0.0);
        assert!((penalty_poi_outside(0.8) - 250.0).abs() < 1e-9);
        assert!((penalty_not_at_rest(0.5, 10.0) - 5.0).abs() < 1e-12);
        assert!((penalty_not_at_rest(0.5, 0.0) - 5000.0).abs() < 1e-9);
        assert_eq!(PENALTY_INVALID_NUMERIC, 10_000.0);
    }
}
