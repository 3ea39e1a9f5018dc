//! Exploration noise correlated over an episode's steps ([`crate::config::CorrelatedNoise`]): a
//! first-order autoregressive process whose every step is exactly standard normal.

/// Moves `eps` one step: `eps_i <- rho * eps_i + sqrt(1 - rho^2) * fresh_i`, with `fresh` fresh
/// standard-normal draws. When `eps` is standard normal and independent of `fresh`, so is the
/// result, and its correlation with the last step's value is `rho` (with the value `k` steps back,
/// `rho^k`). `rho = 0` makes it `fresh`.
///
/// ```
/// let mut eps = [1.0, -2.0];
/// hippo_rl::noise::next_noise(0.6, &mut eps, &[0.5, 0.0]);
/// assert!((eps[0] - (0.6 + 0.8 * 0.5)).abs() < 1e-12 && (eps[1] + 1.2).abs() < 1e-12);
/// ```
///
/// # Panics
///
/// If `eps` and `fresh` differ in length.
pub fn next_noise(rho: f64, eps: &mut [f64], fresh: &[f64]) {
    assert_eq!(eps.len(), fresh.len(), "eps and fresh must have one value per action dimension");
    let keep = (1.0 - rho * rho).max(0.0).sqrt();
    for (e, z) in eps.iter_mut().zip(fresh) {
        *e = rho * *e + keep * z;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    /// `steps` values of one dimension of the process, started standard normal.
    fn path(rho: f64, steps: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
        let mut eps = [StandardNormal.sample(&mut *rng)];
        let mut out = vec![eps[0]];
        for _ in 1..steps {
            next_noise(rho, &mut eps, &[StandardNormal.sample(&mut *rng)]);
            out.push(eps[0]);
        }
        out
    }

    #[test]
    fn rho_zero_is_the_fresh_draw_and_mismatched_lengths_panic() {
        let mut eps = [3.0, -1.0, 7.0];
        next_noise(0.0, &mut eps, &[0.1, 0.2, -0.3]);
        assert_eq!(eps, [0.1, 0.2, -0.3]);
        assert!(std::panic::catch_unwind(|| next_noise(0.5, &mut [0.0; 2], &[0.0; 3])).is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        /// One step keeps the variance of a unit-variance input at 1 whatever the inputs: the
        /// step's coefficients `rho` and `sqrt(1 - rho^2)` have squares summing to 1.
        #[test]
        fn one_step_is_a_unit_norm_mix(rho in 0.0f64..0.999, e in -5.0f64..5.0, z in -5.0f64..5.0) {
            let mut eps = [e];
            next_noise(rho, &mut eps, &[z]);
            let keep = (1.0 - rho * rho).sqrt();
            prop_assert!((eps[0] - (rho * e + keep * z)).abs() < 1e-12);
            prop_assert!((rho * rho + keep * keep - 1.0).abs() < 1e-12);
        }

        /// Over many steps the values are standard normal and their lag-k correlation is rho^k.
        #[test]
        fn the_path_is_standard_normal_with_correlation_rho_to_the_lag(rho in 0.0f64..0.95, seed in 0u64..1000) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            // many short episodes, as the trainer draws them: each starts fresh
            let (mut n, mut sum, mut sq, mut lag1, mut lag3) = (0.0, 0.0, 0.0, 0.0, 0.0);
            let (mut n1, mut n3) = (0.0, 0.0);
            for _ in 0..4000 {
                let p = path(rho, 20, &mut rng);
                for (t, x) in p.iter().enumerate() {
                    n += 1.0;
                    sum += x;
                    sq += x * x;
                    if t >= 1 {
                        lag1 += x * p[t - 1];
                        n1 += 1.0;
                    }
                    if t >= 3 {
                        lag3 += x * p[t - 3];
                        n3 += 1.0;
                    }
                }
            }
            // 80k values: the mean's standard error is 1/283 (more with correlation), the
            // variance's and the lags' some 0.02 at most for rho < 0.95
            let mean = sum / n;
            prop_assert!(mean.abs() < 0.06, "mean {mean}");
            prop_assert!((sq / n - 1.0).abs() < 0.08, "variance {}", sq / n);
            prop_assert!((lag1 / n1 - rho).abs() < 0.06, "lag 1: {} for rho {rho}", lag1 / n1);
            prop_assert!((lag3 / n3 - rho.powi(3)).abs() < 0.06, "lag 3: {} for rho^3 {}", lag3 / n3, rho.powi(3));
        }
    }
}
