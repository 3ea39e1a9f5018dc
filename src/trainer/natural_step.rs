//! The natural-gradient policy step ([`PolicyStep::NaturalGradient`](crate::config::PolicyStep)):
//! one step per iteration on the whole batch, its maths in [`crate::natural`].
//!
//! The policy is driven through its protocol only: the gradient of the gain from
//! [`Policy::backward`] and [`Policy::read_gradient`], and the Fisher-vector products of
//! [`crate::natural::fisher_vector_product`], backpropagated through the batch's one training
//! pass at `theta`.

use super::Learner;
use crate::config::{CheckedConfig, NaturalGradient};
use crate::error::{ModelRole, TrainError};
use crate::natural::{
    FisherScratch, accept_step, conjugate_gradient, dot, fisher_vector_product, gain_terms, kl_estimate,
    normalized_weights, step_scale, surrogate_gain,
};
use crate::policy::{Inputs, Policy, ValueFn};
use crate::ppo::{normalize_advantages, normalize_advantages_by_group};
use crate::stats::IterationStats;

/// Why a natural-gradient step cannot run with `policy`, or `None` when it can.
pub(super) fn unsupported<P: Policy>(policy: &P) -> Option<String> {
    (policy.gradient_len().is_none() || !policy.has_flat_params()).then(|| {
        "policy_step NaturalGradient needs a policy that implements `gradient_len`, `read_gradient`, \
         `has_flat_params`, `read_params` and `write_params` (of `Policy`)"
            .to_string()
    })
}

impl<P: Policy + Send, V: ValueFn + Send> Learner<P, V> {
    /// One natural-gradient step of the policy on the whole batch (the critic has had its epochs).
    /// Sets the stats' policy loss (minus the gain), entropy and KL; a step that the line search
    /// does not take, or a non-finite gradient, counts as a skipped update and leaves the policy
    /// as it was.
    pub(super) fn natural_step(
        &mut self,
        cfg: &CheckedConfig,
        ng: &NaturalGradient,
        ent_coef: f64,
        it: usize,
        st: &mut IterationStats,
    ) -> Result<(), TrainError> {
        let n = self.batch.len();
        if n == 0 {
            return Ok(());
        }
        let err = |call| move |e| TrainError::model(ModelRole::Policy, call, it, e);
        let len = self.policy.gradient_len().ok_or_else(|| TrainError::Setup(unsupported(&self.policy).unwrap()))?;
        let (od, gd) = (self.spec.obs_dim, self.spec.goal_dim);
        let b = &self.batch;
        let inputs = Inputs::new(&b.obs, &b.goals, od, gd);
        let mut adv = b.adv.clone();
        if cfg.normalize_advantages {
            if cfg.hindsight.normalize_relabelled_apart {
                normalize_advantages_by_group(&mut adv, &b.relabelled);
            } else {
                normalize_advantages(&mut adv);
            }
        }
        let w = normalized_weights(&b.weight);
        let max_log_ratio = cfg.guards.max_log_ratio;
        let policy = &mut self.policy;
        let (mut lp, mut ent) = (vec![0.0; n], vec![0.0; n]);
        // the gradient of the gain (and of the entropy bonus) at theta
        policy.forward_train(inputs, &b.actions, &mut lp, &mut ent).map_err(err("forward_train"))?;
        let ent_mean = |e: &[f64]| e.iter().sum::<f64>() / n as f64;
        let gain0 = surrogate_gain(&lp, &b.logp_old, &adv, &w, max_log_ratio) + ent_coef * ent_mean(&ent);
        let coef: Vec<f64> = gain_terms(&lp, &b.logp_old, &adv, &w, max_log_ratio).collect();
        let dent = vec![ent_coef / n as f64; n];
        let g2 = policy.backward(&coef, &dent).map_err(err("backward"))?;
        let mut g = vec![0.0; len];
        policy.read_gradient(&mut g).map_err(err("read_gradient"))?;
        st.policy_loss = -gain0;
        st.entropy = ent_mean(&ent);
        st.approx_kl = 0.0;
        st.clip_fraction = 0.0;
        let skip = |policy: &mut P, st: &mut IterationStats| {
            policy.discard_gradients();
            st.guards.skipped_updates += 1;
        };
        if !(g2.is_finite() && g.iter().all(|x| x.is_finite())) || g2 == 0.0 {
            skip(policy, st);
            return Ok(());
        }
        let mut theta = vec![0.0; len];
        policy.read_params(&mut theta).map_err(err("read_params"))?;
        let mut scratch = FisherScratch::default();
        let mut fvp = |policy: &mut P, v: &[f64], out: &mut [f64]| {
            fisher_vector_product(policy, inputs, &b.actions, &w, &theta, v, ng.damping, &mut scratch, out)
                .map_err(err("the Fisher-vector product"))
        };
        let x = conjugate_gradient(&g, ng.cg_iters, 1e-10, |v, out| fvp(&mut *policy, v, out))?;
        let mut fx = vec![0.0; len];
        fvp(&mut *policy, &x, &mut fx)?;
        let Some(beta) = step_scale(ng.max_kl, dot(&x, &fx)) else {
            skip(policy, st);
            return Ok(());
        };
        let expected = beta * dot(&g, &x);
        let mut moved = vec![0.0; len];
        let mut frac = 1.0;
        for _ in 0..ng.backtracks {
            for ((m, t), xi) in moved.iter_mut().zip(&theta).zip(&x) {
                *m = t + frac * beta * xi;
            }
            policy.write_params(&moved).map_err(err("write_params"))?;
            policy.log_prob(inputs, &b.actions, &mut lp, &mut ent).map_err(err("log_prob"))?;
            let gain = surrogate_gain(&lp, &b.logp_old, &adv, &w, max_log_ratio) + ent_coef * ent_mean(&ent);
            let kl = kl_estimate(&lp, &b.logp_old, &w);
            if accept_step(gain - gain0, frac * expected, kl, ng.max_kl, ng.accept_ratio) {
                policy.discard_gradients();
                st.policy_loss = -gain;
                st.entropy = ent_mean(&ent);
                st.approx_kl = kl;
                st.guards.log_std_clamped += policy
                    .bound_log_std(cfg.guards.log_std_min, cfg.guards.log_std_max)
                    .map_err(err("bound_log_std"))?;
                return Ok(());
            }
            frac *= 0.5;
        }
        policy.write_params(&theta).map_err(err("write_params"))?;
        skip(policy, st);
        Ok(())
    }
}
