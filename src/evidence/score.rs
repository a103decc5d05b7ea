//! Scoring a simulation against validated [`Evidence`]: the fit error (physics.md §9.1), its
//! lower bound from the vehicles simulated so far, and the per-term residuals of the report.

use serde::{Deserialize, Serialize};

use super::marks::{build_chunks, path_distance_sq, Chunk};
use super::{
    EdrQuantity, Evidence, MarkTarget, PoseTarget, INTERMEDIATE_HEADING_FACTOR, MARK_MATCH_DISTANCE_M,
    MIN_EDR_SCALE_MPS,
};
use crate::geom::{wrap_angle, Vec2};
use crate::motion::{TrajectorySample, WheelPathPoint};
use crate::vehicle::Wheel;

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
    pub(super) matched: Vec<usize>,
    /// Bounding boxes per (vehicle, wheel) path, index 4·v + k.
    pub(super) chunks: Vec<Vec<Chunk>>,
    /// Whether `chunks[i]` has been built for the current call.
    pub(super) chunks_ready: Vec<bool>,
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

pub(super) struct MarkFit {
    pub(super) rms_m: f64,
    pub(super) matched: Option<(usize, Wheel)>,
    pub(super) share: f64,
}

impl Evidence {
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
        self.match_intermediate_by(sims, done, scratch, |t, s| self.match_cost(t, s));
    }

    /// [`Self::match_intermediate`] with another matching cost (the likelihood's).
    pub(super) fn match_intermediate_by(
        &self,
        sims: &[SimulatedVehicle<'_>],
        done: Option<&[bool]>,
        scratch: &mut EvidenceScratch,
        cost: impl Fn(&PoseTarget, &TrajectorySample) -> f64,
    ) {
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
                    scratch.matched[i] = argmin((0..n).map(|j| cost(t, &traj[j])));
                }
                continue;
            }
            let k_count = targets.len();
            scratch.dp.clear();
            scratch.dp.resize(k_count * n, 0.0);
            let dp = &mut scratch.dp;
            let first = &self.intermediate[targets[0]];
            for (j, s) in traj.iter().enumerate() {
                dp[j] = cost(first, s);
            }
            for k in 1..k_count {
                let t = &self.intermediate[targets[k]];
                let (prev, cur) = dp[(k - 1) * n..(k + 1) * n].split_at_mut(n);
                let mut running = f64::INFINITY;
                for (j, s) in traj.iter().enumerate() {
                    running = running.min(prev[j]);
                    cur[j] = cost(t, s) + running;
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
    pub(super) fn fit_mark(
        &self,
        m: &MarkTarget,
        sims: &[SimulatedVehicle<'_>],
        scratch: &mut EvidenceScratch,
    ) -> MarkFit {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::document::{EvidenceSpec, IntermediateEvidence};
    use crate::validate::Problems;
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

    fn straight_evidence(intermediate: &[([f64; 2], Option<f64>)], ordered: bool) -> Evidence {
        let spec = EvidenceSpec {
            intermediate: intermediate
                .iter()
                .map(|(p, h)| IntermediateEvidence {
                    vehicle: "a".into(),
                    position_m: *p,
                    heading_deg: *h,
                    weight: 1.0,
                    sigma_position_m: None,
                    sigma_heading_deg: None,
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
}
