//! PPO's losses as pure functions, with the per-sample gradients the surrogate-gradient protocol
//! hands to the model.
//!
//! Conventions: the *loss* is minimised; `L = L_clip + c1 * L_vf - c2 * H`, each a mean over the
//! minibatch. The functions write `dL/dlog pi_i`, `dL/dV_i` (already divided by the minibatch size).

/// Settings of the clipped policy surrogate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurrogateParams {
    /// PPO's clip range `eps`: the ratio is clipped to `[1 - eps, 1 + eps]`.
    pub clip_range: f64,
    /// Dual-clip constant `c > 1`: for negative advantages the objective is bounded below by `c * A`.
    pub dual_clip: Option<f64>,
    /// `|log rho|` is clamped to this before `exp`; clamped samples give no gradient.
    pub max_log_ratio: f64,
}

/// What one surrogate evaluation saw.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[non_exhaustive]
pub struct SurrogateStats {
    /// The policy loss `-mean(w * objective)`.
    pub loss: f64,
    /// Mean of `(rho - 1) - log rho` (an unbiased, non-negative KL estimate).
    pub approx_kl: f64,
    /// Samples with `|rho - 1| > eps`.
    pub clipped: usize,
    /// Samples whose objective was the dual-clip bound.
    pub dual_clipped: usize,
    /// Samples whose log-ratio was clamped.
    pub log_ratio_clamped: usize,
}

/// The clipped surrogate `L = -1/B sum_i w_i * obj_i` with
/// `obj_i = min(rho_i A_i, clip(rho_i, 1-eps, 1+eps) A_i)` (and `max(obj_i, c A_i)` for `A_i < 0`
/// under dual-clip), `rho_i = exp(logp_i - logp_old_i)`. Writes `dL/dlogp_i` into `dlogp`:
/// `-w_i rho_i A_i / B` where the unclipped term is the active one, else 0.
///
/// ```
/// use hippo_rl::ppo::{clipped_surrogate, SurrogateParams};
/// let p = SurrogateParams { clip_range: 0.2, dual_clip: None, max_log_ratio: 20.0 };
/// let mut d = [0.0; 2];
/// let s = clipped_surrogate(&[0.0, 0.0], &[0.0, 0.0], &[1.0, -2.0], &[1.0, 1.0], &p, &mut d);
/// assert_eq!(d, [-0.5, 1.0]); // at theta = theta_old: -A / B
/// assert_eq!(s.loss, 0.5);
/// ```
#[track_caller]
pub fn clipped_surrogate(
    logp: &[f64],
    logp_old: &[f64],
    adv: &[f64],
    weight: &[f64],
    p: &SurrogateParams,
    dlogp: &mut [f64],
) -> SurrogateStats {
    let b = logp.len();
    assert!(logp_old.len() == b && adv.len() == b && weight.len() == b && dlogp.len() == b);
    let inv_b = 1.0 / b.max(1) as f64;
    let mut st = SurrogateStats::default();
    let mut kl = 0.0;
    for i in 0..b {
        let raw = logp[i] - logp_old[i];
        let lr = raw.clamp(-p.max_log_ratio, p.max_log_ratio);
        let clamped = lr != raw || !raw.is_finite();
        let lr = if raw.is_nan() { 0.0 } else { lr };
        let rho = lr.exp();
        let a = adv[i];
        let s1 = rho * a;
        let s2 = rho.clamp(1.0 - p.clip_range, 1.0 + p.clip_range) * a;
        let (mut obj, mut grad) = if s1 <= s2 { (s1, rho * a) } else { (s2, 0.0) };
        if let Some(c) = p.dual_clip
            && a < 0.0
            && obj < c * a
        {
            obj = c * a;
            grad = 0.0;
            st.dual_clipped += 1;
        }
        if clamped {
            grad = 0.0;
            st.log_ratio_clamped += 1;
        }
        if (rho - 1.0).abs() > p.clip_range {
            st.clipped += 1;
        }
        kl += (rho - 1.0) - lr;
        st.loss -= weight[i] * obj * inv_b;
        dlogp[i] = -weight[i] * grad * inv_b;
    }
    st.approx_kl = kl * inv_b;
    st
}

/// The value loss `0.5 * mean(max((V - R)^2, (V_clip - R)^2))`, `V_clip = V_old + clip(V - V_old, -c, c)`
/// (or plain `0.5 * mean((V - R)^2)` without `clip`), scaled by `coef`. Writes `dL/dV_i` into `dv`.
#[track_caller]
pub fn value_loss(
    values: &[f64],
    values_old: &[f64],
    returns: &[f64],
    clip: Option<f64>,
    coef: f64,
    dv: &mut [f64],
) -> f64 {
    let b = values.len();
    assert!(values_old.len() == b && returns.len() == b && dv.len() == b);
    let inv_b = 1.0 / b.max(1) as f64;
    let mut loss = 0.0;
    for i in 0..b {
        let (v, r) = (values[i], returns[i]);
        let e1 = v - r;
        let (sq, grad) = match clip {
            None => (e1 * e1, e1),
            Some(c) => {
                let d = v - values_old[i];
                let vc = values_old[i] + d.clamp(-c, c);
                let e2 = vc - r;
                if e1 * e1 >= e2 * e2 { (e1 * e1, e1) } else { (e2 * e2, if d.abs() < c { e2 } else { 0.0 }) }
            }
        };
        loss += 0.5 * sq * inv_b;
        dv[i] = coef * grad * inv_b;
    }
    coef * loss
}

/// The entropy bonus as a loss term, `-coef * mean(H)`; writes `dL/dH_i = -coef / B`.
pub fn entropy_loss(entropy: &[f64], coef: f64, dentropy: &mut [f64]) -> f64 {
    let inv_b = 1.0 / entropy.len().max(1) as f64;
    dentropy.fill(-coef * inv_b);
    -coef * entropy.iter().sum::<f64>() * inv_b
}

/// Normalises advantages in place to zero mean and unit standard deviation (`std + 1e-8`).
pub fn normalize_advantages(adv: &mut [f64]) {
    let n = adv.len();
    if n < 2 {
        return;
    }
    let mean = adv.iter().sum::<f64>() / n as f64;
    let var = adv.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / n as f64;
    let inv = 1.0 / (var.sqrt() + 1e-8);
    for a in adv {
        *a = (*a - mean) * inv;
    }
}

/// [`normalize_advantages`] within each group apart: the entries with `group[i] == false` to mean 0
/// and standard deviation 1 among themselves, and those with `true` among themselves. A group of
/// fewer than 2 entries is left as it is.
pub fn normalize_advantages_by_group(adv: &mut [f64], group: &[bool]) {
    assert_eq!(adv.len(), group.len(), "one group flag per advantage");
    for g in [false, true] {
        let idx: Vec<usize> = (0..adv.len()).filter(|&i| group[i] == g).collect();
        let mut part: Vec<f64> = idx.iter().map(|&i| adv[i]).collect();
        normalize_advantages(&mut part);
        for (&i, a) in idx.iter().zip(part) {
            adv[i] = a;
        }
    }
}

/// How hard the per-sample loss derivatives `dlogp` (`dL/dlog pi_i`) push a diagonal Gaussian
/// policy's spread up: `-dL/dc` for a common shift `c` of every log-std, from the samples'
/// log-probabilities and entropies alone. With `z = (a - mu) / sigma`,
/// `dlog pi/dc = sum_j z_j^2 - d = -2 (log pi + H)`, so `-dL/dc = 2 sum_i dlogp_i (logp_i + H_i)`.
/// Positive: a gradient step widens the policy. Exact for an unsquashed diagonal Gaussian.
pub fn log_std_push(dlogp: &[f64], logp: &[f64], entropy: &[f64]) -> f64 {
    dlogp.iter().zip(logp.iter().zip(entropy)).map(|(&d, (&l, &h))| 2.0 * d * (l + h)).sum()
}

/// `1 - Var(returns - values) / Var(returns)`: 1 is a perfect critic, 0 no better than a constant.
/// NaN when the returns have no variance.
pub fn explained_variance(values: &[f64], returns: &[f64]) -> f64 {
    let n = values.len() as f64;
    let var = |x: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = x.collect();
        let m = v.iter().sum::<f64>() / n;
        v.iter().map(|a| (a - m).powi(2)).sum::<f64>() / n
    };
    let vr = var(&mut returns.iter().copied());
    if vr == 0.0 {
        return f64::NAN;
    }
    1.0 - var(&mut returns.iter().zip(values).map(|(r, v)| r - v)) / vr
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dual_clip_bounds_negative_advantages() {
        let p = SurrogateParams { clip_range: 0.2, dual_clip: Some(3.0), max_log_ratio: 20.0 };
        let mut d = [0.0];
        // rho = e^2 ~ 7.4, A = -1: min(-7.4, -1.2) = -7.4 < -3 -> bound at -3, no gradient
        let s = clipped_surrogate(&[2.0], &[0.0], &[-1.0], &[1.0], &p, &mut d);
        assert_eq!(s.dual_clipped, 1);
        assert!((s.loss - 3.0).abs() < 1e-12);
        assert_eq!(d[0], 0.0);
    }

    #[test]
    fn log_ratio_clamp_cuts_gradient_and_keeps_finite() {
        let p = SurrogateParams { clip_range: 0.2, dual_clip: None, max_log_ratio: 5.0 };
        let mut d = [0.0; 2];
        let s = clipped_surrogate(&[1000.0, f64::NEG_INFINITY], &[0.0, 0.0], &[-1.0, 1.0], &[1.0, 1.0], &p, &mut d);
        assert!(s.loss.is_finite() && s.approx_kl.is_finite());
        assert_eq!(s.log_ratio_clamped, 2);
        assert_eq!(d, [0.0, 0.0]);
    }

    #[test]
    fn value_clip_blocks_gradient_outside_range() {
        let mut d = [0.0];
        // V moved from 0 to 1 (beyond clip 0.2), target 2: clipped error (0.2-2)^2 > (1-2)^2 -> clipped branch, no grad
        value_loss(&[1.0], &[0.0], &[2.0], Some(0.2), 1.0, &mut d);
        assert_eq!(d[0], 0.0);
        value_loss(&[1.0], &[0.0], &[2.0], None, 1.0, &mut d);
        assert_eq!(d[0], -1.0);
    }

    #[test]
    fn explained_variance_of_perfect_critic_is_one() {
        assert_eq!(explained_variance(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]), 1.0);
        assert!(explained_variance(&[0.0, 0.0, 0.0], &[1.0, 2.0, 3.0]).abs() < 1e-12);
    }
}
