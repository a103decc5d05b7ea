//! Convergence diagnostics of a set of chains (one per walker): split R̂ and the effective sample
//! size (Gelman et al., *Bayesian Data Analysis*, 3rd ed., §11.4–11.5), and sample quantiles.
//!
//! `chains[c][t]` is draw t of chain c; every chain has the same length.

/// Split R̂: each chain halved, then the potential scale reduction
/// √(((n−1)/n·W + B/n) / W) over the 2·C half-chains of n draws. 1 when the halves agree; NaN
/// with fewer than 4 draws per chain. A parameter that never moves (W = 0) gives 1 when every
/// chain sits at the same value and ∞ otherwise.
pub fn split_rhat(chains: &[&[f64]]) -> f64 {
    let n = chains.first().map_or(0, |c| c.len()) / 2;
    if n < 2 {
        return f64::NAN;
    }
    let halves: Vec<&[f64]> = chains.iter().flat_map(|c| [&c[..n], &c[c.len() - n..]]).collect();
    let (w, b) = within_between(&halves);
    if w <= 0.0 {
        return if b <= 0.0 { 1.0 } else { f64::INFINITY };
    }
    let nf = n as f64;
    (((nf - 1.0) / nf * w + b / nf) / w).sqrt()
}

/// Mean within-chain variance W and between-chain variance B (n times the variance of the chain
/// means) of equal-length chains.
fn within_between(chains: &[&[f64]]) -> (f64, f64) {
    let m = chains.len() as f64;
    let n = chains[0].len() as f64;
    let means: Vec<f64> = chains.iter().map(|c| c.iter().sum::<f64>() / n).collect();
    let grand = means.iter().sum::<f64>() / m;
    let b = n / (m - 1.0).max(1.0) * means.iter().map(|x| (x - grand).powi(2)).sum::<f64>();
    let w = chains
        .iter()
        .zip(&means)
        .map(|(c, mu)| c.iter().map(|x| (x - mu).powi(2)).sum::<f64>() / (n - 1.0))
        .sum::<f64>()
        / m;
    (w, b)
}

/// Effective sample size over all chains: m·n / (1 + 2 Σ ρ_t) with the combined autocorrelation
/// ρ_t = 1 − (W − mean autocovariance at lag t) / var⁺, summed in pairs while the pair sums stay
/// positive and made monotone (Geyer's initial monotone sequence). At most m·n·log₁₀(m·n)
/// (antithetic chains can exceed m·n slightly; the bound keeps a report honest). 0 when the
/// parameter never moves.
pub fn effective_sample_size(chains: &[&[f64]]) -> f64 {
    let m = chains.len();
    let n = chains.first().map_or(0, |c| c.len());
    if m == 0 || n < 4 {
        return 0.0;
    }
    let (w, b) = within_between(chains);
    let nf = n as f64;
    let var_plus = (nf - 1.0) / nf * w + b / nf;
    if var_plus <= 0.0 {
        return 0.0;
    }
    let means: Vec<f64> = chains.iter().map(|c| c.iter().sum::<f64>() / nf).collect();
    // Mean over chains of the lag-t autocovariance (biased estimator, divides by n).
    let autocov = |t: usize| -> f64 {
        chains
            .iter()
            .zip(&means)
            .map(|(c, mu)| (0..n - t).map(|i| (c[i] - mu) * (c[i + t] - mu)).sum::<f64>() / nf)
            .sum::<f64>()
            / m as f64
    };
    let rho = |t: usize| 1.0 - (w - autocov(t)) / var_plus;
    let mut sum = 0.0; // Σ over accepted pairs (ρ_2k + ρ_2k+1), starting with ρ_0 + ρ_1
    let mut previous_pair = f64::INFINITY;
    let mut t = 0;
    while t + 1 < n {
        let pair = rho(t) + rho(t + 1);
        if pair <= 0.0 {
            break;
        }
        let pair = pair.min(previous_pair);
        sum += pair;
        previous_pair = pair;
        t += 2;
    }
    // τ = −1 + 2 Σ pairs (the pairs include ρ_0 = 1).
    let tau = (2.0 * sum - 1.0).max(1.0 / (m as f64 * nf).log10().max(1.0));
    m as f64 * nf / tau
}

/// The p-quantile (0 ≤ p ≤ 1) of sorted values, linear between order statistics (Hyndman & Fan
/// type 7). NaN for no values.
pub fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let h = (sorted.len() - 1) as f64 * p.clamp(0.0, 1.0);
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::uncertainty::prior::standard_normal;
    use rand::SeedableRng;
    use rand_xoshiro::Xoshiro256PlusPlus;

    fn ar1(rng: &mut Xoshiro256PlusPlus, phi: f64, n: usize, offset: f64) -> Vec<f64> {
        let mut x = standard_normal(rng);
        (0..n)
            .map(|_| {
                x = phi * x + (1.0 - phi * phi).sqrt() * standard_normal(rng);
                x + offset
            })
            .collect()
    }

    #[test]
    fn independent_draws_give_rhat_one_and_full_ess() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        let chains: Vec<Vec<f64>> = (0..8).map(|_| ar1(&mut rng, 0.0, 1000, 0.0)).collect();
        let refs: Vec<&[f64]> = chains.iter().map(Vec::as_slice).collect();
        let r = split_rhat(&refs);
        assert!((r - 1.0).abs() < 0.01, "{r}");
        // White noise: ESS ≈ 8000; the estimator's spread is a few per cent.
        let ess = effective_sample_size(&refs);
        assert!((ess / 8000.0 - 1.0).abs() < 0.15, "{ess}");
    }

    #[test]
    fn ar1_ess_matches_its_integrated_autocorrelation() {
        // AR(1) with φ = 0.9: τ = (1 + φ)/(1 − φ) = 19, so ESS ≈ 8·5000/19 = 2105 (±20 %).
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        let chains: Vec<Vec<f64>> = (0..8).map(|_| ar1(&mut rng, 0.9, 5000, 0.0)).collect();
        let refs: Vec<&[f64]> = chains.iter().map(Vec::as_slice).collect();
        let ess = effective_sample_size(&refs);
        assert!((ess / 2105.0 - 1.0).abs() < 0.2, "{ess}");
    }

    #[test]
    fn chains_stuck_apart_fail_rhat() {
        // Half the chains offset by 3 sd: R̂ far above 1.05.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(2);
        let chains: Vec<Vec<f64>> = (0..8).map(|c| ar1(&mut rng, 0.5, 400, if c < 4 { 0.0 } else { 3.0 })).collect();
        let refs: Vec<&[f64]> = chains.iter().map(Vec::as_slice).collect();
        assert!(split_rhat(&refs) > 1.5);
        // A drift inside every chain fails the split halves too.
        let drift: Vec<Vec<f64>> = (0..4).map(|_| (0..400).map(|t| t as f64 / 100.0).collect()).collect();
        let refs: Vec<&[f64]> = drift.iter().map(Vec::as_slice).collect();
        assert!(split_rhat(&refs) > 1.5);
    }

    #[test]
    fn quantiles_interpolate() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(quantile(&v, 0.5), 3.0);
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 1.0), 5.0);
        assert!((quantile(&v, 0.1) - 1.4).abs() < 1e-12);
    }
}
