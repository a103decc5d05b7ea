//! Prior distributions of the sampled parameters: uniform on the `fit.vary` bounds, and the
//! stated distribution of each uncertain input, restricted to the quantity's valid range.

use rand::Rng;

use crate::document::{DistributionName, UncertainInputSpec};
use crate::validate::Problems;

/// A prior density, up to a constant, on a bounded support.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prior {
    /// Shape.
    pub shape: Shape,
    /// Support: densities are zero outside [lo, hi].
    pub lo: f64,
    /// Upper end of the support.
    pub hi: f64,
}

/// The shape of a prior.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// Flat on the support.
    Uniform,
    /// Gaussian of `mean` and `sd`, restricted to the support.
    Normal {
        /// Mean.
        mean: f64,
        /// Standard deviation, > 0.
        sd: f64,
    },
}

impl Prior {
    /// Flat on [lo, hi].
    pub fn uniform(lo: f64, hi: f64) -> Self {
        Self { shape: Shape::Uniform, lo, hi }
    }

    /// ln density up to a constant; −∞ outside the support.
    pub fn log_density(&self, v: f64) -> f64 {
        if !(v >= self.lo && v <= self.hi) {
            return f64::NEG_INFINITY;
        }
        match self.shape {
            Shape::Uniform => 0.0,
            Shape::Normal { mean, sd } => -0.5 * ((v - mean) / sd).powi(2),
        }
    }

    /// A central value inside the support: the midpoint, or the mean clamped to the support.
    pub fn centre(&self) -> f64 {
        match self.shape {
            Shape::Uniform => 0.5 * (self.lo + self.hi),
            Shape::Normal { mean, .. } => mean.clamp(self.lo, self.hi),
        }
    }

    /// A scale of the prior: the standard deviation of the uniform, or the normal's sd (at most
    /// the uniform's of the support).
    pub fn spread(&self) -> f64 {
        let flat = (self.hi - self.lo) / 12f64.sqrt();
        match self.shape {
            Shape::Uniform => flat,
            Shape::Normal { sd, .. } => sd.min(flat),
        }
    }
}

/// A standard normal variate (Box–Muller on two uniforms of `rng`).
pub fn standard_normal(rng: &mut impl Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The prior of an uncertain input whose quantity is valid on [`valid_lo`, `valid_hi`]; problems
/// name fields under `base`.
pub fn input_prior(
    input: &UncertainInputSpec,
    valid_lo: f64,
    valid_hi: f64,
    base: &str,
    problems: &mut Problems,
) -> Option<Prior> {
    let before = problems.0.len();
    let needs = |problems: &mut Problems, key: &str, v: Option<f64>| -> f64 {
        match v {
            Some(x) => {
                problems.range(&format!("{base}/{key}"), x, valid_lo, valid_hi, "");
                x
            }
            None => {
                problems.push(format!("{base}/{key}"), format!("{key} is required for this distribution"));
                f64::NAN
            }
        }
    };
    let forbid = |problems: &mut Problems, key: &str, v: Option<f64>, what: &str| {
        if v.is_some() {
            problems.push(format!("{base}/{key}"), format!("{key} does not apply to a {what} distribution"));
        }
    };
    let sd_of = |problems: &mut Problems, v: Option<f64>| -> f64 {
        match v {
            Some(x) => {
                problems.above(&format!("{base}/sd"), x, 0.0, valid_hi - valid_lo, "");
                x
            }
            None => {
                problems.push(format!("{base}/sd"), "sd is required for this distribution");
                f64::NAN
            }
        }
    };
    let bounds = |problems: &mut Problems| {
        let lo = needs(problems, "min", input.min);
        let hi = needs(problems, "max", input.max);
        if lo.is_finite() && hi.is_finite() && hi <= lo {
            problems.push(format!("{base}/max"), format!("empty bounds: max {hi} must exceed min {lo}"));
        }
        (lo, hi)
    };
    let prior = match input.distribution {
        DistributionName::Uniform => {
            forbid(problems, "mean", input.mean, "uniform");
            forbid(problems, "sd", input.sd, "uniform");
            let (lo, hi) = bounds(problems);
            Prior::uniform(lo, hi)
        }
        DistributionName::Normal => {
            forbid(problems, "min", input.min, "normal");
            forbid(problems, "max", input.max, "normal");
            let mean = needs(problems, "mean", input.mean);
            let sd = sd_of(problems, input.sd);
            Prior { shape: Shape::Normal { mean, sd }, lo: valid_lo, hi: valid_hi }
        }
        DistributionName::TruncatedNormal => {
            let (lo, hi) = bounds(problems);
            let mean = needs(problems, "mean", input.mean);
            let sd = sd_of(problems, input.sd);
            Prior { shape: Shape::Normal { mean, sd }, lo, hi }
        }
    };
    (problems.0.len() == before).then_some(prior)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn densities_follow_their_shapes() {
        let u = Prior::uniform(1.0, 3.0);
        assert_eq!(u.log_density(2.0), 0.0);
        assert_eq!(u.log_density(3.5), f64::NEG_INFINITY);
        assert!((u.spread() - 2.0 / 12f64.sqrt()).abs() < 1e-15);
        let n = Prior { shape: Shape::Normal { mean: 0.7, sd: 0.02 }, lo: 0.65, hi: 2.0 };
        // Two sd from the mean: ln density −2 relative to the mean.
        assert!((n.log_density(0.74) - n.log_density(0.7) + 2.0).abs() < 1e-12);
        assert_eq!(n.log_density(0.6), f64::NEG_INFINITY);
        assert_eq!(n.centre(), 0.7);
    }

    #[test]
    fn box_muller_has_unit_moments() {
        // 200 000 draws: mean within 0.01 and variance within 0.02 of the standard normal's
        // (both about 4.5 standard errors).
        use rand::SeedableRng;
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(5);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| standard_normal(&mut rng)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.02, "{var}");
    }
}
