//! Differential-evolution Markov chain Monte Carlo (ter Braak, *Stat. Comput.* 16, 2006; ter Braak &
//! Vrugt, *Stat. Comput.* 18, 2008) over a population of walkers, in the parallel red–blue form
//! (physics.md §13.3).
//!
//! The population is split into two halves; each half is updated in turn against the other, which
//! is fixed meanwhile, so the proposals of a half are independent and evaluated in parallel. Walker
//! k proposes y = x_k + γ·(1 + b)·(x_i − x_j) + ε with x_i ≠ x_j drawn from the other half,
//! γ = 2.38/√(2d) (the optimal scale for a Gaussian target), b uniform on ±[`GAMMA_JITTER`],
//! ε a tiny Gaussian of [`NOISE_SHARE`] of each coordinate's Laplace standard deviation, and, on a
//! share [`MODE_JUMP_SHARE`] of proposals, γ = 1, which moves a walker by the full difference of
//! two others: from one basin to another when the population spans both. The proposal is
//! symmetric given the other half, so it is accepted with probability min(1, p(y)/p(x_k)).
//! The difference vectors come from the population itself, so the proposal takes the posterior's
//! scales and correlations as the population finds them, in every unit at once.
//!
//! Determinism: walker k's draws at half-step s come from its own stream (seed, s, k), the
//! proposals are evaluated in parallel and applied in walker order, and the stopping rule reads
//! only the chains (and the limits), so a run does not depend on the thread count.

use std::ops::ControlFlow;

use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::fit::search::stream_rng;
use crate::uncertainty::prior::standard_normal;

/// Random-stream tag of the sampler's draws.
pub const SAMPLER_STREAM: u64 = 0x5354_5245;

/// Random-stream tag of the seeds of independent ensembles: ensemble g of a run with seed s
/// samples with seed `stream_rng(s, ENSEMBLE_STREAM, g, 0)`.
pub const ENSEMBLE_STREAM: u64 = 0x454e_5342;

/// The seed of independent ensemble `g` of a run seeded `seed`.
pub fn ensemble_seed(seed: u64, g: usize) -> u64 {
    stream_rng(seed, ENSEMBLE_STREAM, g as u64, 0)
}

/// Share of proposals that use γ = 1 (a jump between basins).
pub const MODE_JUMP_SHARE: f64 = 0.1;

/// Half-width of the uniform jitter b of γ·(1 + b), which keeps the move set irreducible.
pub const GAMMA_JITTER: f64 = 0.1;

/// Standard deviation of the additive noise ε, as a share of each coordinate's scale.
pub const NOISE_SHARE: f64 = 1e-3;

/// The differential-evolution scale γ = 2.38/√(2d) for `dim` coordinates.
pub fn de_gamma(dim: usize) -> f64 {
    2.38 / (2.0 * dim.max(1) as f64).sqrt()
}

/// The chains of an ensemble run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Chains {
    /// Walkers.
    pub walkers: usize,
    /// Coordinates per point.
    pub dim: usize,
    /// Positions, step-major: `positions[(t·walkers + k)·dim + i]`.
    pub positions: Vec<f64>,
    /// ln density of each stored position, `log_density[t·walkers + k]`.
    pub log_density: Vec<f64>,
    /// Accepted proposals.
    pub accepted: u64,
    /// Proposals made.
    pub proposed: u64,
}

impl Chains {
    /// Chains whose only stored step is `start` (one point per walker) with its ln densities.
    pub fn starting_at(start: &[Vec<f64>], log_density: &[f64]) -> Self {
        let dim = start.first().map_or(0, Vec::len);
        let mut chains = Chains { walkers: start.len(), dim, ..Chains::default() };
        for (x, &lp) in start.iter().zip(log_density) {
            chains.positions.extend_from_slice(x);
            chains.log_density.push(lp);
        }
        chains
    }

    /// Stored steps.
    pub fn steps(&self) -> usize {
        self.log_density.len().checked_div(self.walkers).unwrap_or(0)
    }

    /// Coordinate `i` of walker `k` at step `t`.
    pub fn at(&self, t: usize, k: usize, i: usize) -> f64 {
        self.positions[(t * self.walkers + k) * self.dim + i]
    }

    /// Coordinate `i` of walker `k` over steps `from..to`.
    pub fn trace(&self, k: usize, i: usize, from: usize, to: usize) -> Vec<f64> {
        (from..to).map(|t| self.at(t, k, i)).collect()
    }

    /// Share of proposals accepted (0 before any).
    pub fn acceptance_rate(&self) -> f64 {
        if self.proposed == 0 {
            0.0
        } else {
            self.accepted as f64 / self.proposed as f64
        }
    }
}

/// An ensemble at its current positions.
pub struct Ensemble {
    positions: Vec<Vec<f64>>,
    log_density: Vec<f64>,
    seed: u64,
    half_steps: u64,
    noise: Vec<f64>,
    /// Everything stored so far.
    pub chains: Chains,
}

impl Ensemble {
    /// An ensemble at `start` (one point per walker, an even count ≥ 6) with their ln densities;
    /// `scales` holds a standard deviation per coordinate (the noise ε is [`NOISE_SHARE`] of it).
    pub fn new(start: Vec<Vec<f64>>, log_density: Vec<f64>, scales: &[f64], seed: u64) -> Self {
        let chains = Chains::starting_at(&start, &log_density);
        Self { positions: start, log_density, seed, half_steps: 0, noise: noise_of(scales), chains }
    }

    /// One full step (both halves), storing the new positions; `log_density(y, threshold)` is
    /// evaluated in parallel and may return any value below `threshold` once it knows the density
    /// is below it (the proposal is rejected exactly then). Returns the evaluations made.
    pub fn step(&mut self, log_density: &(impl Fn(&[f64], f64) -> f64 + Sync)) -> u64 {
        let walkers = self.positions.len();
        let half = walkers / 2;
        let dim = self.chains.dim;
        for part in 0..2 {
            let (moving, other) = if part == 0 { (0..half, half..walkers) } else { (half..walkers, 0..half) };
            let stream = self.half_steps;
            let positions = &self.positions;
            let current = &self.log_density;
            let seed = self.seed;
            let noise = &self.noise;
            let gamma = de_gamma(dim);
            let proposals: Vec<(Vec<f64>, f64, bool)> = moving
                .clone()
                .into_par_iter()
                .map(|k| {
                    let mut rng = Xoshiro256PlusPlus::seed_from_u64(stream_rng(seed, SAMPLER_STREAM, stream, k as u64));
                    let n = other.len();
                    let i = rng.random_range(0..n);
                    let j = (i + 1 + rng.random_range(0..n - 1)) % n;
                    let (xi, xj) = (&positions[other.start + i], &positions[other.start + j]);
                    let jump = rng.random::<f64>() < MODE_JUMP_SHARE;
                    let b = GAMMA_JITTER * (2.0 * rng.random::<f64>() - 1.0);
                    let g = if jump { 1.0 } else { gamma * (1.0 + b) };
                    let y: Vec<f64> = (0..dim)
                        .map(|c| positions[k][c] + g * (xi[c] - xj[c]) + noise[c] * standard_normal(&mut rng))
                        .collect();
                    // Accept when ln u < ln p(y) − ln p(x_k), i.e. ln p(y) > threshold.
                    let threshold = rng.random::<f64>().ln() + current[k];
                    let lp = log_density(&y, threshold);
                    let accept = lp.is_finite() && lp > threshold;
                    (y, lp, accept)
                })
                .collect();
            for (k, (y, lp, accept)) in moving.zip(proposals) {
                self.chains.proposed += 1;
                if accept {
                    self.positions[k] = y;
                    self.log_density[k] = lp;
                    self.chains.accepted += 1;
                }
            }
            self.half_steps += 1;
        }
        for (x, &lp) in self.positions.iter().zip(&self.log_density) {
            self.chains.positions.extend_from_slice(x);
            self.chains.log_density.push(lp);
        }
        walkers as u64
    }
}

/// ln densities in JSON: finite values as numbers (serde_json writes the shortest form that reads
/// back to the same bits), −∞ (a point the posterior excludes) as `null`.
mod ln_densities {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(values: &[f64], s: S) -> Result<S::Ok, S::Error> {
        let v: Vec<Option<f64>> = values.iter().map(|&x| x.is_finite().then_some(x)).collect();
        v.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        let v: Vec<Option<f64>> = Vec::deserialize(d)?;
        Ok(v.into_iter().map(|x| x.unwrap_or(f64::NEG_INFINITY)).collect())
    }
}

/// An independent ensemble between two rounds of a run with several (`uncertainty.ensembles`):
/// everything its next steps depend on, losslessly serializable (a chunk task's input).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnsembleState {
    /// Current position of each walker.
    pub positions: Vec<Vec<f64>>,
    /// ln density of each walker's position (−∞, `null` in JSON, where the posterior excludes it).
    #[serde(with = "ln_densities")]
    pub log_density: Vec<f64>,
    /// The ensemble's own seed ([`ensemble_seed`]).
    pub seed: u64,
    /// Half-steps made so far (the stream index of the next one).
    pub half_steps: u64,
    /// Standard deviation of the additive noise ε per coordinate.
    pub noise: Vec<f64>,
}

/// What [`advance_ensemble`] made of an [`EnsembleState`]: the stored steps and the state after
/// them, losslessly serializable (a chunk task's result).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnsembleSegment {
    /// Steps made.
    pub steps: usize,
    /// Positions after each step, step-major: `positions[(t·walkers + k)·dim + i]`.
    pub positions: Vec<f64>,
    /// ln density after each step, `log_density[t·walkers + k]` (−∞ as `null`).
    #[serde(with = "ln_densities")]
    pub log_density: Vec<f64>,
    /// Proposals accepted.
    pub accepted: u64,
    /// Proposals made.
    pub proposed: u64,
    /// The state after the last step.
    pub end: EnsembleState,
}

impl Ensemble {
    /// An ensemble resumed at `state`, with no stored steps yet.
    pub fn resume(state: &EnsembleState) -> Self {
        let walkers = state.positions.len();
        let dim = state.positions.first().map_or(0, Vec::len);
        Self {
            positions: state.positions.clone(),
            log_density: state.log_density.clone(),
            seed: state.seed,
            half_steps: state.half_steps,
            noise: state.noise.clone(),
            chains: Chains { walkers, dim, ..Chains::default() },
        }
    }

    /// The ensemble's current state.
    pub fn state(&self) -> EnsembleState {
        EnsembleState {
            positions: self.positions.clone(),
            log_density: self.log_density.clone(),
            seed: self.seed,
            half_steps: self.half_steps,
            noise: self.noise.clone(),
        }
    }
}

/// The state of an ensemble at `start` (one point per walker, an even count ≥ 6) with their ln
/// densities, seeded `seed`, with the noise of `scales` as in [`Ensemble::new`].
pub fn initial_state(start: Vec<Vec<f64>>, log_density: Vec<f64>, scales: &[f64], seed: u64) -> EnsembleState {
    EnsembleState { positions: start, log_density, seed, half_steps: 0, noise: noise_of(scales) }
}

/// The standard deviation of the additive noise ε per coordinate: [`NOISE_SHARE`] of each scale.
fn noise_of(scales: &[f64]) -> Vec<f64> {
    scales.iter().map(|s| NOISE_SHARE * s).collect()
}

/// Advance an independent ensemble from `state` by `steps` steps of [`Ensemble::step`]; before
/// each step `before_step(steps made so far)` is called, and once it answers `Break` the segment
/// ends with the steps made. A pure function of its arguments otherwise: the same state and steps
/// give the same segment on any thread count, in any process.
pub fn advance_ensemble(
    log_density: &(impl Fn(&[f64], f64) -> f64 + Sync),
    state: &EnsembleState,
    steps: usize,
    before_step: &mut dyn FnMut(usize) -> ControlFlow<()>,
) -> EnsembleSegment {
    let mut ensemble = Ensemble::resume(state);
    let mut made = 0;
    while made < steps && before_step(made).is_continue() {
        ensemble.step(log_density);
        made += 1;
    }
    let end = ensemble.state();
    let Chains { positions, log_density, accepted, proposed, .. } = ensemble.chains;
    EnsembleSegment { steps: made, positions, log_density, accepted, proposed, end }
}

/// Append one round of `segments` (one per ensemble, each of the same steps) to `chains`, walker
/// by walker in ensemble order: ensemble g's walker k is walker g·walkers + k of the merged chains.
pub fn merge_round(chains: &mut Chains, segments: &[EnsembleSegment]) {
    let Some(first) = segments.first() else { return };
    let dim = chains.dim;
    let per = first.end.positions.len();
    for t in 0..first.steps {
        for s in segments {
            chains.positions.extend_from_slice(&s.positions[t * per * dim..(t + 1) * per * dim]);
            chains.log_density.extend_from_slice(&s.log_density[t * per..(t + 1) * per]);
        }
    }
    for s in segments {
        chains.accepted += s.accepted;
        chains.proposed += s.proposed;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::uncertainty::diagnostics::quantile;

    /// A correlated 2-D Gaussian (ρ = 0.95, sd 1 and 10) from a start 100 times too narrow: the
    /// population recovers the central 90 % interval of x (±1.645) to 0.15 and the sd of y to 10 %.
    #[test]
    fn differential_evolution_samples_a_narrow_correlated_gaussian() {
        let rho: f64 = 0.95;
        let log_density = |x: &[f64], _: f64| {
            let (a, b) = (x[0], x[1] / 10.0);
            -0.5 * (a * a - 2.0 * rho * a * b + b * b) / (1.0 - rho * rho)
        };
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
        let start: Vec<Vec<f64>> =
            (0..32).map(|_| vec![0.01 * standard_normal(&mut rng), 0.01 * standard_normal(&mut rng)]).collect();
        let lp: Vec<f64> = start.iter().map(|x| log_density(x, f64::NEG_INFINITY)).collect();
        let mut ensemble = Ensemble::new(start, lp, &[1.0, 10.0], 4);
        for _ in 0..3000 {
            ensemble.step(&log_density);
        }
        let chains = &ensemble.chains;
        let mut xs: Vec<f64> = (1000..chains.steps())
            .flat_map(|t| (0..32).map(move |k| (t, k)))
            .map(|(t, k)| chains.at(t, k, 0))
            .collect();
        xs.sort_by(f64::total_cmp);
        assert!((quantile(&xs, 0.05) + 1.645).abs() < 0.15, "{}", quantile(&xs, 0.05));
        assert!((quantile(&xs, 0.95) - 1.645).abs() < 0.15, "{}", quantile(&xs, 0.95));
        let ys: Vec<f64> = (1000..chains.steps())
            .flat_map(|t| (0..32).map(move |k| (t, k)))
            .map(|(t, k)| chains.at(t, k, 1))
            .collect();
        let mean = ys.iter().sum::<f64>() / ys.len() as f64;
        let sd = (ys.iter().map(|y| (y - mean).powi(2)).sum::<f64>() / ys.len() as f64).sqrt();
        assert!((sd / 10.0 - 1.0).abs() < 0.1, "{sd}");
        let rate = chains.acceptance_rate();
        assert!(rate > 0.2 && rate < 0.9, "{rate}");
    }

    #[test]
    fn same_seed_same_chains_at_any_thread_count() {
        let log_density = |x: &[f64], _: f64| -0.5 * x.iter().map(|v| v * v).sum::<f64>();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let start: Vec<Vec<f64>> = (0..8).map(|k| vec![0.1 * k as f64, -0.05 * k as f64, 0.0]).collect();
                let lp = start.iter().map(|x| log_density(x, f64::NEG_INFINITY)).collect();
                let mut e = Ensemble::new(start, lp, &[1.0; 3], 77);
                for _ in 0..50 {
                    e.step(&log_density);
                }
                e.chains
            })
        };
        assert_eq!(run(1), run(3));
    }

    /// Awkward finite values (a subnormal, the shortest non-representable sums, extremes, −0)
    /// and −∞ survive JSON bit for bit.
    #[test]
    fn state_and_segment_round_trip_json_bit_for_bit() {
        let awkward = [0.1 + 0.2, 5e-324, 2.2250738585072014e-308, f64::MAX, -f64::MIN_POSITIVE, -0.0, 1.0 / 3.0];
        let state = EnsembleState {
            positions: vec![awkward.to_vec(), awkward.iter().map(|v| -v * 0.7).collect()],
            log_density: vec![-123.456_789_012_345_67, f64::NEG_INFINITY],
            seed: u64::MAX,
            half_steps: 17,
            noise: awkward.to_vec(),
        };
        let segment = EnsembleSegment {
            steps: 1,
            positions: awkward.iter().chain(&awkward).copied().collect(),
            log_density: vec![f64::NEG_INFINITY, -1e-300],
            accepted: 3,
            proposed: 4,
            end: state.clone(),
        };
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let back: EnsembleState = serde_json::from_str(&serde_json::to_string(&state).unwrap()).unwrap();
        for (a, b) in state.positions.iter().zip(&back.positions) {
            assert_eq!(bits(a), bits(b));
        }
        assert_eq!(bits(&state.log_density), bits(&back.log_density));
        assert_eq!(bits(&state.noise), bits(&back.noise));
        assert_eq!((back.seed, back.half_steps), (u64::MAX, 17));
        let back: EnsembleSegment = serde_json::from_str(&serde_json::to_string(&segment).unwrap()).unwrap();
        assert_eq!(bits(&segment.positions), bits(&back.positions));
        assert_eq!(bits(&segment.log_density), bits(&back.log_density));
        assert_eq!((back.steps, back.accepted, back.proposed), (1, 3, 4));
    }

    /// Advancing in two segments, each state sent through JSON between them, stores exactly the
    /// chains of one population stepped in one go from the same start and seed.
    #[test]
    fn segments_through_json_continue_one_ensembles_chains() {
        let log_density = |x: &[f64], _: f64| -0.5 * x.iter().map(|v| v * v).sum::<f64>();
        let start: Vec<Vec<f64>> = (0..8).map(|k| vec![0.1 * k as f64, -0.05 * k as f64]).collect();
        let lp: Vec<f64> = start.iter().map(|x| log_density(x, f64::NEG_INFINITY)).collect();
        let mut whole = Ensemble::new(start.clone(), lp.clone(), &[1.0, 2.0], 41);
        for _ in 0..30 {
            whole.step(&log_density);
        }
        let mut state = initial_state(start, lp, &[1.0, 2.0], 41);
        let mut chains = Chains { walkers: 8, dim: 2, ..Chains::default() };
        chains.positions = state.positions.concat();
        chains.log_density = state.log_density.clone();
        for steps in [20, 10] {
            let sent: EnsembleState = serde_json::from_str(&serde_json::to_string(&state).unwrap()).unwrap();
            let segment = advance_ensemble(&log_density, &sent, steps, &mut |_| ControlFlow::Continue(()));
            let segment: EnsembleSegment = serde_json::from_str(&serde_json::to_string(&segment).unwrap()).unwrap();
            assert_eq!(segment.steps, steps);
            merge_round(&mut chains, std::slice::from_ref(&segment));
            state = segment.end;
        }
        assert_eq!(chains, whole.chains);
        assert_eq!(state, whole.state());
    }

    /// Merged rounds put ensemble g's walker k at g·walkers + k, step by step.
    #[test]
    fn rounds_merge_walker_wise_in_ensemble_order() {
        let segment = |g: f64| EnsembleSegment {
            steps: 2,
            // 2 steps × 2 walkers × 1 coordinate: value = 100·g + 10·t + k.
            positions: vec![100.0 * g, 100.0 * g + 1.0, 100.0 * g + 10.0, 100.0 * g + 11.0],
            log_density: vec![-g; 4],
            accepted: 1,
            proposed: 4,
            end: initial_state(vec![vec![0.0]; 2], vec![0.0; 2], &[1.0], 0),
        };
        let mut chains = Chains { walkers: 4, dim: 1, ..Chains::default() };
        merge_round(&mut chains, &[segment(0.0), segment(1.0)]);
        assert_eq!(chains.positions, [0.0, 1.0, 100.0, 101.0, 10.0, 11.0, 110.0, 111.0]);
        assert_eq!(chains.at(1, 3, 0), 111.0);
        assert_eq!((chains.accepted, chains.proposed), (2, 8));
    }
}
