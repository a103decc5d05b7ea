//! Random draws for Monte Carlo studies and evidence perturbation.
//!
//! Every run owns a generator seeded from (study seed, stream, run index) through
//! [`crate::fit::search::stream_rng`], so a run's draws never depend on which thread ran it or in
//! which order. The normal variate is Box–Muller from the generator's own uniforms (no external
//! distribution crate, so the stream is fixed by this file alone).

use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

use crate::fit::search::stream_rng;

/// The generator of run `index` of stream `stream` under `seed`.
pub fn run_rng(seed: u64, stream: u64, index: u64) -> Xoshiro256PlusPlus {
    Xoshiro256PlusPlus::seed_from_u64(stream_rng(seed, stream, 0, index))
}

/// A uniform variate in [0, 1).
pub fn unit(rng: &mut impl Rng) -> f64 {
    rng.random::<f64>()
}

/// A standard normal variate (Box–Muller; the second variate is discarded to keep one draw per call).
pub fn standard_normal(rng: &mut impl Rng) -> f64 {
    // 1 − u lies in (0, 1], so the logarithm is finite.
    let u1 = 1.0 - unit(rng);
    let u2 = unit(rng);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The most rejection tries of a truncated normal before falling back to a uniform draw on the
/// interval. Validation keeps the interval's probability ≥ [`MIN_TRUNCATED_MASS`], so the fallback
/// is reached with probability below (1 − 10⁻³)^100 000 ≈ 4·10⁻⁴⁴.
pub const MAX_REJECTION_TRIES: usize = 100_000;
/// Smallest accepted probability mass of a truncated normal's interval.
pub const MIN_TRUNCATED_MASS: f64 = 1e-3;

/// A normal(mean, sd) variate restricted to [min, max] by rejection.
pub fn truncated_normal(rng: &mut impl Rng, mean: f64, sd: f64, min: f64, max: f64) -> f64 {
    for _ in 0..MAX_REJECTION_TRIES {
        let x = mean + sd * standard_normal(rng);
        if (min..=max).contains(&x) {
            return x;
        }
    }
    min + unit(rng) * (max - min)
}

/// Φ(x), the standard normal CDF (Abramowitz & Stegun 7.1.26, |error| < 1.5·10⁻⁷: enough to
/// validate a truncation interval).
pub fn normal_cdf(x: f64) -> f64 {
    let z = x.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * z);
    let poly =
        t * (0.254_829_592 + t * (-0.284_496_736 + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let erf = 1.0 - poly * (-z * z).exp();
    if x >= 0.0 {
        0.5 * (1.0 + erf)
    } else {
        0.5 * (1.0 - erf)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_moments_and_cdf() {
        let mut rng = run_rng(7, 1, 0);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| standard_normal(&mut rng)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        // 5σ of the sampling error: 5/√n ≈ 0.011 on the mean, ≈ 0.016 on the variance.
        assert!(mean.abs() < 0.012, "{mean}");
        assert!((var - 1.0).abs() < 0.016, "{var}");
        assert!((normal_cdf(0.0) - 0.5).abs() < 1e-7);
        assert!((normal_cdf(1.959_964) - 0.975).abs() < 1e-6);
        assert!((normal_cdf(-1.0) - 0.158_655_25).abs() < 1e-6);
    }

    #[test]
    fn truncated_normal_stays_inside() {
        let mut rng = run_rng(1, 2, 3);
        for _ in 0..10_000 {
            let x = truncated_normal(&mut rng, 0.0, 1.0, 0.5, 0.7);
            assert!((0.5..=0.7).contains(&x));
        }
    }
}
