//! Exploration noise correlated over an episode's steps ([`crate::config::CorrelatedNoise`]), in
//! its two forms: a first-order autoregressive process whose every step is exactly standard normal
//! ([`next_noise`], [`step_held`]: the `Marginal` form), or the policy's own fresh sample with a
//! share of the last step's deviation carried into the env's action ([`carry_deviation`]: the
//! `Conditional` form).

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

/// One step of an actor's held noise `eps` (one value per action dimension), from this step's
/// fresh standard-normal draws `fresh`: at an episode's first step (`first`, or while `eps` has
/// no values yet) `eps` becomes `fresh`; after that it moves by [`next_noise`] on the dimensions
/// in `dims` (every dimension for `None`) and is `fresh` on the others.
///
/// ```
/// let mut eps = vec![];
/// hippo_rl::noise::step_held(0.5, Some(&[1]), false, &mut eps, &[1.0, 1.0]);
/// assert_eq!(eps, [1.0, 1.0]); // nothing held yet: fresh
/// hippo_rl::noise::step_held(0.5, Some(&[1]), false, &mut eps, &[0.0, 0.0]);
/// assert_eq!(eps, [0.0, 0.5]); // dimension 0 fresh, dimension 1 keeps half
/// ```
///
/// # Panics
///
/// If a dimension in `dims` is not below `fresh.len()`.
pub fn step_held(rho: f64, dims: Option<&[usize]>, first: bool, eps: &mut Vec<f64>, fresh: &[f64]) {
    if first || eps.len() != fresh.len() {
        eps.clear();
        eps.extend_from_slice(fresh);
        return;
    }
    match dims {
        None => next_noise(rho, eps, fresh),
        Some(dims) => {
            assert!(dims.iter().all(|&j| j < fresh.len()), "dims {dims:?} must be below {}", fresh.len());
            for (j, (e, z)) in eps.iter_mut().zip(fresh).enumerate() {
                if dims.contains(&j) {
                    next_noise(rho, std::slice::from_mut(e), std::slice::from_ref(z));
                } else {
                    *e = *z;
                }
            }
        }
    }
}

/// One step of the `Conditional` form: the env's action is the policy's own `sample` plus `rho`
/// times the last step's deviation from the policy's mean on the dimensions in `dims` (every one
/// for `None`; nothing at an episode's first step, `first`, or while `deviation` holds no values
/// yet), and `deviation` becomes this action's deviation from this step's `mean`. With
/// `sample = mean + sigma * z`, the deviation follows `d_t = rho * d_{t-1} + sigma * z_t` on the
/// carried dimensions (stationary spread `sigma / sqrt(1 - rho^2)`) and is `sigma * z_t` on the
/// others, while the density of `sample` given the carried shift is the policy's own.
///
/// ```
/// let (mut deviation, mut action) = (vec![], [0.0; 2]);
/// hippo_rl::noise::carry_deviation(0.5, None, false, &mut deviation, &[1.0, 2.0], &[0.0, 1.0], &mut action);
/// assert_eq!((action, deviation.clone()), ([1.0, 2.0], vec![1.0, 1.0])); // nothing carried yet
/// hippo_rl::noise::carry_deviation(0.5, Some(&[1]), false, &mut deviation, &[1.0, 2.0], &[0.0, 1.0], &mut action);
/// assert_eq!((action, deviation), ([1.0, 2.5], vec![1.0, 1.5]));
/// ```
///
/// # Panics
///
/// If `sample`, `mean` and `action` differ in length, or a dimension in `dims` is not below it.
pub fn carry_deviation(
    rho: f64,
    dims: Option<&[usize]>,
    first: bool,
    deviation: &mut Vec<f64>,
    sample: &[f64],
    mean: &[f64],
    action: &mut [f64],
) {
    let d = sample.len();
    assert!(mean.len() == d && action.len() == d, "sample, mean and action must have one value per action dimension");
    action.copy_from_slice(sample);
    if !first && deviation.len() == d {
        match dims {
            None => action.iter_mut().zip(deviation.iter()).for_each(|(a, dv)| *a += rho * dv),
            Some(dims) => dims.iter().for_each(|&j| action[j] += rho * deviation[j]),
        }
    }
    deviation.clear();
    deviation.extend(action.iter().zip(mean).map(|(a, m)| a - m));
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

    #[test]
    fn held_dimensions_move_by_next_noise_and_the_others_are_fresh() {
        let (fresh, later) = ([0.3, -1.0, 2.0], [1.0, 0.5, -0.5]);
        for first in [true, false] {
            let mut eps = vec![0.7, 0.7, 0.7];
            step_held(0.6, Some(&[0, 2]), first, &mut eps, &fresh);
            let expect = if first { fresh.to_vec() } else { vec![0.6 * 0.7 + 0.8 * 0.3, -1.0, 0.6 * 0.7 + 0.8 * 2.0] };
            assert!(
                eps.iter().zip(&expect).all(|(a, b)| (a - b).abs() < 1e-12),
                "first {first}: {eps:?} vs {expect:?}"
            );
        }
        // every dimension held: next_noise itself
        let mut eps = fresh.to_vec();
        step_held(0.6, None, false, &mut eps, &later);
        let mut direct = fresh;
        next_noise(0.6, &mut direct, &later);
        assert_eq!(eps, direct);
        // nothing held yet: fresh, whatever `first` says
        let mut eps = Vec::new();
        step_held(0.6, None, false, &mut eps, &later);
        assert_eq!(eps, later);
        let out_of_range = std::panic::catch_unwind(|| step_held(0.6, Some(&[3]), false, &mut vec![0.0; 3], &[0.0; 3]));
        assert!(out_of_range.is_err());
    }

    #[test]
    fn the_carried_deviation_is_an_autoregressive_process_of_the_policys_draws() {
        // a policy of mean m_t and spread sigma: the env's action deviates as rho * d + sigma * z
        let (rho, sigma) = (0.8, 0.3);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut deviation, mut action) = (Vec::new(), [0.0; 2]);
        let (mut sq, mut lag, mut sq_fresh, mut n, mut n_lag) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for t in 0..40_000 {
            let first = t % 50 == 0;
            let mean = [(t as f64 * 0.1).sin(), -0.5];
            let z: [f64; 2] = [StandardNormal.sample(&mut rng), StandardNormal.sample(&mut rng)];
            let sample = [mean[0] + sigma * z[0], mean[1] + sigma * z[1]];
            let last = deviation.clone();
            carry_deviation(rho, Some(&[0]), first, &mut deviation, &sample, &mean, &mut action);
            // exactly: dimension 0 carries rho of its last deviation, dimension 1 nothing
            let carried = if first { 0.0 } else { rho * last[0] };
            assert!((action[0] - (sample[0] + carried)).abs() < 1e-12 && action[1] == sample[1]);
            assert!((deviation[0] - (action[0] - mean[0])).abs() < 1e-12);
            if t % 50 >= 10 {
                // past the start-up, the stationary spread sigma^2 / (1 - rho^2)
                sq += deviation[0] * deviation[0];
                sq_fresh += deviation[1] * deviation[1];
                n += 1.0;
                lag += deviation[0] * last[0];
                n_lag += 1.0;
            }
        }
        let (var, var_fresh) = (sq / n, sq_fresh / n);
        let stationary = sigma * sigma / (1.0 - rho * rho);
        assert!((var / stationary - 1.0).abs() < 0.06, "{var} vs {stationary}");
        assert!((var_fresh / (sigma * sigma) - 1.0).abs() < 0.04, "{var_fresh}");
        assert!((lag / n_lag / var - rho).abs() < 0.03, "lag-1 correlation {}", lag / n_lag / var);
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
