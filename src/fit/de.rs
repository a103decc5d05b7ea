//! Differential evolution (DE/current-to-pbest/1/bin, after JADE) as an argmin [`Solver`] over
//! the unit box (physics.md §9.3): a seeded Latin-hypercube start, one generation per iteration
//! evaluated with argmin's parallel `bulk_cost`, and a stagnation stop.
//!
//! current-to-pbest pulls each member towards a random one of the best `p·N` while the
//! difference vector keeps it exploring; on the fit problems it reaches the basin of the best
//! fit in a fraction of the generations DE/rand/1 needs, which matters because every evaluation
//! is a full collision and two run-outs.

use argmin::core::{
    CostFunction, Error, PopulationState, Problem, Solver, State, TerminationReason, TerminationStatus, KV,
};
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

use rayon::prelude::*;

use crate::fit::search::{stream_rng, SearchControl, ThresholdCost};

/// DE settings (physics.md §9.3 defaults).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DeSettings {
    /// Differential weight F.
    pub weight: f64,
    /// Crossover probability CR.
    pub crossover: f64,
    /// Share p of the population the "pbest" member is drawn from, (0, 1].
    pub pbest_share: f64,
    /// Population size.
    pub population: usize,
    /// Generation limit.
    pub max_generations: u64,
    /// Evaluation limit of the stage.
    pub max_evaluations: u64,
    /// Stop when the best error improved by less than this over `stall_generations`, pp.
    pub stall_improvement: f64,
    /// Window of the stagnation test, generations.
    pub stall_generations: usize,
}

impl DeSettings {
    /// The defaults for a d-dimensional problem: F 0.6, CR 0.9, p 0.3, population
    /// max(20, 8·d), 200 generations or max(2,000, 500·d) evaluations, stop on < 0.01 pp over
    /// 15 generations. (Smaller populations and windows converged faster but, on the paper's fit,
    /// into a 1.5 % basin for some seeds; past about 60 generations DE mostly creeps along the
    /// valley of the best basin, which the simplex polish descends in far fewer evaluations; see
    /// docs/physics.md §9.3.)
    pub fn for_dim(d: usize) -> Self {
        Self {
            weight: 0.6,
            crossover: 0.9,
            pbest_share: 0.3,
            population: (8 * d).max(20),
            max_generations: 200,
            max_evaluations: (500 * d as u64).max(2_000),
            stall_improvement: 0.01,
            stall_generations: 15,
        }
    }
}

/// The DE solver; its population and costs are readable after the run.
pub struct DifferentialEvolution<'a, 'c> {
    settings: DeSettings,
    dim: usize,
    seed: u64,
    control: &'a SearchControl<'c>,
    near_optimal_margin: f64,
    /// Current population (normalised coordinates) and costs, index-aligned.
    pub population: Vec<(Vec<f64>, f64)>,
    history: Vec<f64>,
    evaluations: u64,
}

impl<'a, 'c> DifferentialEvolution<'a, 'c> {
    /// A solver for a `dim`-dimensional unit box.
    /// `near_optimal_margin` (pp): trials are scored in full unless they provably lose to their
    /// target and lie further than this above the population's best.
    pub fn new(
        settings: DeSettings,
        dim: usize,
        seed: u64,
        control: &'a SearchControl<'c>,
        near_optimal_margin: f64,
    ) -> Self {
        Self {
            settings,
            dim,
            seed,
            control,
            near_optimal_margin,
            population: Vec::new(),
            history: Vec::new(),
            evaluations: 0,
        }
    }

    /// Seeded Latin-hypercube sample: each axis split into `n` strata, one point per stratum.
    fn latin_hypercube(&self, n: usize) -> Vec<Vec<f64>> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(stream_rng(self.seed, 1, 0, 0));
        let mut points = vec![vec![0.0; self.dim]; n];
        for axis in 0..self.dim {
            let mut strata: Vec<usize> = (0..n).collect();
            // Fisher–Yates with the seeded generator.
            for i in (1..n).rev() {
                strata.swap(i, rng.random_range(0..=i));
            }
            for (point, stratum) in points.iter_mut().zip(strata) {
                point[axis] = (stratum as f64 + rng.random::<f64>()) / n as f64;
            }
        }
        points
    }

    /// Member indices by cost, best first (index order on ties: deterministic).
    fn ranking(&self) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.population.len()).collect();
        order.sort_by(|&a, &b| self.population[a].1.total_cmp(&self.population[b].1).then(a.cmp(&b)));
        order
    }

    /// The trial vector of member `i`: v = x_i + F(x_pbest − x_i) + F(x_r1 − x_r2), binomial
    /// crossover, and a coordinate that leaves the box put halfway between the parent and the
    /// bound (so the population does not pile up on the faces).
    fn trial(&self, generation: u64, i: usize, ranking: &[usize]) -> Vec<f64> {
        let n = self.population.len();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(stream_rng(self.seed, 2, generation, i as u64));
        let top = ((self.settings.pbest_share * n as f64).ceil() as usize).clamp(1, n);
        let pbest = ranking[rng.random_range(0..top)];
        let mut pick = |exclude: &[usize]| loop {
            let r = rng.random_range(0..n);
            if !exclude.contains(&r) {
                break r;
            }
        };
        let r1 = pick(&[i]);
        let r2 = pick(&[i, r1]);
        let (best, a, b) = (&self.population[pbest].0, &self.population[r1].0, &self.population[r2].0);
        let target = &self.population[i].0;
        let forced = rng.random_range(0..self.dim);
        let f = self.settings.weight;
        (0..self.dim)
            .map(|j| {
                if j == forced || rng.random::<f64>() < self.settings.crossover {
                    let v = target[j] + f * (best[j] - target[j]) + f * (a[j] - b[j]);
                    if v < 0.0 {
                        0.5 * target[j]
                    } else if v > 1.0 {
                        0.5 * (target[j] + 1.0)
                    } else {
                        v
                    }
                } else {
                    target[j]
                }
            })
            .collect()
    }

    fn best(&self) -> (usize, f64) {
        // Lowest cost, first index on ties: deterministic.
        self.population
            .iter()
            .enumerate()
            .fold((0, f64::INFINITY), |acc, (i, (_, c))| if *c < acc.1 { (i, *c) } else { acc })
    }
}

type DeState = PopulationState<Vec<f64>, f64>;

impl<O> Solver<O, DeState> for DifferentialEvolution<'_, '_>
where
    O: CostFunction<Param = Vec<f64>, Output = f64> + ThresholdCost + Sync,
{
    fn name(&self) -> &str {
        "differential evolution (DE/current-to-pbest/1/bin)"
    }

    fn init(&mut self, problem: &mut Problem<O>, state: DeState) -> Result<(DeState, Option<KV>), Error> {
        // The mutation needs three members besides the target.
        let n = self.settings.population.max(4);
        let points = self.latin_hypercube(n);
        let costs = problem.bulk_cost(&points)?;
        self.evaluations += n as u64;
        self.control.archive_batch(&points, &costs);
        self.population = points.into_iter().zip(costs).collect();
        let (b, cost) = self.best();
        self.history.push(cost);
        self.control.report(crate::fit::progress::Stage::Global);
        Ok((state.individual(self.population[b].0.clone()).cost(cost), None))
    }

    fn next_iter(&mut self, problem: &mut Problem<O>, state: DeState) -> Result<(DeState, Option<KV>), Error> {
        let generation = state.get_iter() + 1;
        let ranking = self.ranking();
        let trials: Vec<Vec<f64>> = (0..self.population.len()).map(|i| self.trial(generation, i, &ranking)).collect();
        // A trial worse than its target is discarded by the selection, and one further than the
        // margin above the best cannot enter the near-optimal set: past the larger of the two its
        // exact error is not needed, so its evaluation may stop early with a lower bound.
        let floor = self.best().1 + self.near_optimal_margin;
        let thresholds: Vec<f64> = self.population.iter().map(|(_, c)| c.max(floor)).collect();
        let costs = problem.problem("cost_count", |op| {
            trials.par_iter().zip(&thresholds).map(|(x, &t)| op.cost_above(x, t)).collect::<Result<Vec<f64>, Error>>()
        })?;
        self.evaluations += trials.len() as u64;
        self.control.archive_batch(&trials, &costs);
        for (member, (trial, cost)) in self.population.iter_mut().zip(trials.into_iter().zip(costs)) {
            // Greedy selection; ties keep the trial so the population can drift across plateaus.
            if cost <= member.1 {
                *member = (trial, cost);
            }
        }
        let (b, cost) = self.best();
        self.history.push(cost);
        self.control.report(crate::fit::progress::Stage::Global);
        Ok((state.individual(self.population[b].0.clone()).cost(cost), None))
    }

    fn terminate(&mut self, state: &DeState) -> TerminationStatus {
        let window = self.settings.stall_generations;
        if self.history.len() > window {
            let old = self.history[self.history.len() - 1 - window];
            let now = self.history[self.history.len() - 1];
            if old - now < self.settings.stall_improvement {
                return TerminationStatus::Terminated(TerminationReason::SolverConverged);
            }
        }
        if state.get_iter() >= self.settings.max_generations
            || self.evaluations + self.population.len() as u64 > self.settings.max_evaluations
        {
            return TerminationStatus::Terminated(TerminationReason::MaxItersReached);
        }
        TerminationStatus::NotTerminated
    }
}
