//! The Gaussian measurement model of the evidence (physics.md §13.1): the log-likelihood of a
//! simulation given each item's measurement σ, and each term's residual in σ units.
//!
//! Every term is an independent Gaussian in physical units: a pose position is two coordinates of
//! σ_p each, a heading one wrapped angle of σ_ψ, a tyre mark its RMS distance to the matched wheel
//! path with σ_m, an EDR value its difference with σ in the value's unit. Intermediate poses are
//! matched to the trajectory by the same Mahalanobis cost (ordered when the evidence is), then
//! refined to the closest approach on the neighbouring trajectory segments. A vehicle with a rest
//! pose that has not reached rest by t_max has zero likelihood. Weights and tolerances belong to
//! the least-squares fit and do not enter; a weight of 0 still drops the item.

use serde::Serialize;

use super::{EdrQuantity, Evidence, PoseTarget, ResidualComponent, ResidualKind};
use crate::geom::{wrap_angle, Vec2};
use crate::motion::TrajectorySample;

use super::score::{EvidenceScratch, SimulatedVehicle};

/// Log-likelihood of a simulation in which a vehicle with a rest pose has not come to rest.
pub const LOG_LIKELIHOOD_NOT_AT_REST: f64 = f64::NEG_INFINITY;

/// One evidence term measured in its σ (the report's list of items the model cannot explain).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StandardResidual {
    /// Evidence kind.
    pub kind: ResidualKind,
    /// Scored component.
    pub component: ResidualComponent,
    /// The evidence's vehicle id; null for a tyre mark of unknown vehicle.
    pub vehicle: Option<String>,
    /// Index of the item in its evidence list.
    pub index: usize,
    /// Simulated minus measured, in the component's unit: m (position distance, mark RMS),
    /// degrees (wrapped heading), m/s (EDR).
    pub residual: f64,
    /// The item's measurement σ, same unit.
    pub sigma: f64,
    /// |residual| / σ.
    pub z: f64,
}

/// One likelihood term before it is summed or reported: (kind, component, vehicle, index,
/// residual in SI, σ in SI, χ² contribution).
struct Term {
    kind: ResidualKind,
    component: ResidualComponent,
    vehicle: Option<usize>,
    index: usize,
    residual: f64,
    sigma: f64,
    chi2: f64,
}

impl Evidence {
    /// ln L up to a constant: −½ Σ χ²_i over every term with a weight above 0;
    /// [`LOG_LIKELIHOOD_NOT_AT_REST`] when a vehicle with a rest pose has `at_rest[v]` false.
    /// `sims` and `at_rest` hold one entry per vehicle.
    pub fn log_likelihood(
        &self,
        sims: &[SimulatedVehicle<'_>],
        at_rest: &[bool],
        scratch: &mut EvidenceScratch,
    ) -> f64 {
        self.partial_log_likelihood(sims, at_rest, None, scratch)
    }

    /// [`Self::log_likelihood`] from the vehicles already simulated (`done[v]`; `None`: all):
    /// the terms of those vehicles alone, an upper bound on the whole (every term is ≤ 0). Tyre
    /// marks of unknown vehicle are left out of a partial sum; `sims` and `at_rest` entries of
    /// vehicles not done are not read.
    pub fn partial_log_likelihood(
        &self,
        sims: &[SimulatedVehicle<'_>],
        at_rest: &[bool],
        done: Option<&[bool]>,
        scratch: &mut EvidenceScratch,
    ) -> f64 {
        let is_done = |v: usize| done.is_none_or(|d| d[v]);
        if self.rest.iter().any(|r| r.weight > 0.0 && is_done(r.vehicle) && !at_rest[r.vehicle]) {
            return LOG_LIKELIHOOD_NOT_AT_REST;
        }
        let mut chi2 = 0.0;
        self.likelihood_terms(sims, done, scratch, |t| chi2 += t.chi2);
        -0.5 * chi2
    }

    /// Every likelihood term as a residual in σ units, in report order (rest, intermediate, tyre
    /// marks, EDR; position before heading).
    pub fn standard_residuals(
        &self,
        sims: &[SimulatedVehicle<'_>],
        scratch: &mut EvidenceScratch,
    ) -> Vec<StandardResidual> {
        let mut out = Vec::new();
        self.likelihood_terms(sims, None, scratch, |t| {
            let degrees = t.component == ResidualComponent::Heading;
            let unit = |x: f64| if degrees { x.to_degrees() } else { x };
            out.push(StandardResidual {
                kind: t.kind,
                component: t.component,
                vehicle: t.vehicle.map(|v| self.vehicle_ids[v].clone()),
                index: t.index,
                residual: unit(t.residual),
                sigma: unit(t.sigma),
                z: t.residual.abs() / t.sigma,
            })
        });
        out
    }

    fn likelihood_terms(
        &self,
        sims: &[SimulatedVehicle<'_>],
        done: Option<&[bool]>,
        scratch: &mut EvidenceScratch,
        mut sink: impl FnMut(&Term),
    ) {
        assert!(sims.len() >= self.vehicle_ids.len(), "one simulated vehicle per case vehicle");
        let is_done = |v: usize| done.is_none_or(|d| d[v]);
        for (i, r) in self.rest.iter().enumerate().filter(|(_, r)| r.weight > 0.0 && is_done(r.vehicle)) {
            let sim = &sims[r.vehicle];
            pose_terms(ResidualKind::Rest, i, r, sim.rest_position_m, sim.rest_heading_rad, &mut sink);
        }
        if !self.intermediate.is_empty() {
            self.match_intermediate_by(sims, done, scratch, chi2_of_sample);
            for (i, t) in self.intermediate.iter().enumerate().filter(|(_, t)| t.weight > 0.0 && is_done(t.vehicle)) {
                let sim = &sims[t.vehicle];
                let (p, h) = closest_approach(t, sim, scratch.matched[i]);
                pose_terms(ResidualKind::Intermediate, i, t, p, h, &mut sink);
            }
        }
        if !self.marks.is_empty() {
            let paths = 4 * self.vehicle_ids.len();
            scratch.chunks.resize_with(paths, Vec::new);
            scratch.chunks_ready.clear();
            scratch.chunks_ready.resize(paths, false);
            let counted = |m: &&super::MarkTarget| m.weight > 0.0 && (done.is_none() || m.vehicle.is_some_and(is_done));
            for (i, m) in self.marks.iter().enumerate().filter(|(_, m)| counted(m)) {
                let fit = self.fit_mark(m, sims, scratch);
                sink(&Term {
                    kind: ResidualKind::TireMark,
                    component: ResidualComponent::Rms,
                    vehicle: m.vehicle,
                    index: i,
                    residual: fit.rms_m,
                    sigma: m.sigma_m,
                    chi2: (fit.rms_m / m.sigma_m).powi(2),
                });
            }
        }
        for (i, e) in self.edr.iter().enumerate().filter(|(_, e)| e.weight > 0.0 && is_done(e.vehicle)) {
            let sim = &sims[e.vehicle];
            let x = match e.quantity {
                EdrQuantity::ImpactSpeedMps => sim.impact_speed_mps,
                EdrQuantity::DeltaVMps => sim.delta_v_mps,
                EdrQuantity::DeltaVLongitudinalMps => sim.delta_v_body_mps.x,
                EdrQuantity::DeltaVLateralMps => sim.delta_v_body_mps.y,
            };
            let d = x - e.value;
            sink(&Term {
                kind: ResidualKind::Edr,
                component: e.quantity.into(),
                vehicle: Some(e.vehicle),
                index: i,
                residual: d,
                sigma: e.sigma_mps,
                chi2: (d / e.sigma_mps).powi(2),
            });
        }
    }
}

/// The position term (a 2-D Gaussian: χ² = |Δp|²/σ²) and, with a heading, the heading term
/// (wrapped) of one pose.
fn pose_terms(kind: ResidualKind, index: usize, t: &PoseTarget, p: Vec2, heading: f64, sink: &mut impl FnMut(&Term)) {
    let d = (p - t.position_m).norm();
    sink(&Term {
        kind,
        component: ResidualComponent::Position,
        vehicle: Some(t.vehicle),
        index,
        residual: d,
        sigma: t.sigma_position_m,
        chi2: (d / t.sigma_position_m).powi(2),
    });
    if let Some(h) = t.heading_rad {
        let dh = wrap_angle(heading - h);
        sink(&Term {
            kind,
            component: ResidualComponent::Heading,
            vehicle: Some(t.vehicle),
            index,
            residual: dh,
            sigma: t.sigma_heading_rad,
            chi2: (dh / t.sigma_heading_rad).powi(2),
        });
    }
}

/// χ² of a pose target at position `p` and heading `heading`.
#[inline]
fn chi2_at(t: &PoseTarget, p: Vec2, heading: f64) -> f64 {
    let mut c = (p - t.position_m).norm_squared() / (t.sigma_position_m * t.sigma_position_m);
    if let Some(h) = t.heading_rad {
        c += (wrap_angle(heading - h) / t.sigma_heading_rad).powi(2);
    }
    c
}

fn chi2_of_sample(t: &PoseTarget, s: &TrajectorySample) -> f64 {
    chi2_at(t, s.position_m, s.heading_rad)
}

/// The pose of least χ² on the two trajectory segments either side of matched sample `j`: the
/// position projected onto each segment, the heading interpolated along it. Without a
/// trajectory, the rest pose.
fn closest_approach(t: &PoseTarget, sim: &SimulatedVehicle<'_>, j: usize) -> (Vec2, f64) {
    let traj = sim.trajectory;
    let Some(s) = traj.get(j) else {
        return (sim.rest_position_m, sim.rest_heading_rad);
    };
    let mut best = (s.position_m, s.heading_rad);
    let mut best_chi2 = chi2_at(t, best.0, best.1);
    let neighbours = [j.checked_sub(1).map(|i| (i, j)), (j + 1 < traj.len()).then_some((j, j + 1))];
    for (a, b) in neighbours.into_iter().flatten() {
        let (pa, pb) = (traj[a].position_m, traj[b].position_m);
        let ab = pb - pa;
        let len2 = ab.norm_squared();
        if len2 <= 0.0 {
            continue;
        }
        let u = ((t.position_m - pa).dot(&ab) / len2).clamp(0.0, 1.0);
        let p = pa + ab * u;
        let h = traj[a].heading_rad + u * (traj[b].heading_rad - traj[a].heading_rad);
        let c = chi2_at(t, p, h);
        if c < best_chi2 {
            best_chi2 = c;
            best = (p, h);
        }
    }
    best
}
