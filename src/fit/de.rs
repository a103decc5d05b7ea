//! Differential evolution (DE/rand/1/bin) as an argmin [`Solver`] over the unit box
//! (physics.md §9.3): a seeded Latin-hypercube start, one generation per iteration evaluated with
//! argmin's parallel `bulk_cost`, and a stagnation stop.

use argmin::core::{
    CostFunction, Error, PopulationState, Problem, Solver, State, TerminationReason, TerminationStatus, KV,
};
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

use crate::fit::search::{stream_rng, SearchControl};

/// DE settings (physics.md §9.3 defaults).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DeSettings {
    /// Differential weight F.
    pub weight: f64,
    /// Crossover probability CR.
    pub crossover: f64,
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
    /// The defaults for a d-dimensional problem: F 0.7, CR 0.9, population max(20, 10·d),
    /// 200 generations or 20,000 evaluations, stop on < 0.01 pp over 25 generations.
    pub fn for_dim(d: usize) -> Self {
        Self {
            weight: 0.7,
            crossover: 0.9,
            population: (10 * d).max(20),
            max_generations: 200,
            max_evaluations: 20_000,
            stall_improvement: 0.01,
            stall_generations: 25,
        }
    }
}

/// The DE solver; its population and costs are readable after the run.
pub struct DifferentialEvolution<'a, 'c> {
    settings: DeSettings,
    dim: usize,
    seed: u64,
    control: &'a SearchControl<'c>,
    /// Current population (normalised coordinates) and costs, index-aligned.
    pub population: Vec<(Vec<f64>, f64)>,
    history: Vec<f64>,
    evaluations: u64,
}

impl<'a, 'c> DifferentialEvolution<'a, 'c> {
    /// A solver for a `dim`-dimensional unit box.
    pub fn new(settings: DeSettings, dim: usize, seed: u64, control: &'a SearchControl<'c>) -> Self {
        Self { settings, dim, seed, control, population: Vec::new(), history: Vec::new(), evaluations: 0 }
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

    fn trial(&self, generation: u64, i: usize) -> Vec<f64> {
        let n = self.population.len();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(stream_rng(self.seed, 2, generation, i as u64));
        let mut pick = |exclude: &[usize]| loop {
            let r = rng.random_range(0..n);
            if !exclude.contains(&r) {
                break r;
            }
        };
        let r1 = pick(&[i]);
        let r2 = pick(&[i, r1]);
        let r3 = pick(&[i, r1, r2]);
        let (a, b, c) = (&self.population[r1].0, &self.population[r2].0, &self.population[r3].0);
        let target = &self.population[i].0;
        let forced = rng.random_range(0..self.dim);
        (0..self.dim)
            .map(|j| {
                if j == forced || rng.random::<f64>() < self.settings.crossover {
                    (a[j] + self.settings.weight * (b[j] - c[j])).clamp(0.0, 1.0)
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
    O: CostFunction<Param = Vec<f64>, Output = f64> + Sync,
{
    fn name(&self) -> &str {
        "differential evolution (DE/rand/1/bin)"
    }

    fn init(&mut self, problem: &mut Problem<O>, state: DeState) -> Result<(DeState, Option<KV>), Error> {
        // DE/rand/1 needs four distinct members.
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
        let trials: Vec<Vec<f64>> = (0..self.population.len()).map(|i| self.trial(generation, i)).collect();
        let costs = problem.bulk_cost(&trials)?;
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
