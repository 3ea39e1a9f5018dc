//! The model contract: [`Policy`] (the actor) and [`ValueFn`] (the critic), framework-agnostic.
//!
//! Both speak plain row-major slices through [`Inputs`]: row `i` of a batch is the (already
//! normalised) observation `obs[i*obs_dim..]` with the goal `goals[i*goal_dim..]`. Any goal can be
//! passed, which is how the pipeline recomputes `log pi_old(a | s, g')` and `V(s, g')` under a
//! hindsight goal.
//!
//! # The surrogate-gradient protocol
//!
//! The pipeline owns the loss; the model owns its parameters, autodiff and optimiser. One
//! minibatch step is:
//!
//! 1. `forward_train(inputs, actions, logp, entropy)` (policy) and `forward_train(inputs, values)`
//!    (critic): evaluate with whatever the model needs kept for backpropagation.
//! 2. The pipeline computes, per sample `i`, `dL/dlog pi_i`, `dL/dH_i` and `dL/dV_i` of the total
//!    loss `L` (already divided by the minibatch size).
//! 3. `backward(dlogp, dentropy)` / `backward(dvalue)`: backpropagate those through the forward of
//!    step 1 — for an autodiff framework, `sum_i(dlogp_i * logp_i + dentropy_i * H_i)` is a
//!    surrogate scalar whose gradient is the right one — and keep the gradient. Return its squared
//!    L2 norm.
//! 4. The pipeline checks that the norms are finite, computes the global norm over policy and
//!    critic together and calls `apply_gradients(scale, lr)` on both, with
//!    `scale = min(1, max_grad_norm / global_norm)`. The model multiplies its kept gradient by
//!    `scale` and takes one optimiser step with learning rate `lr`. If a norm is not finite,
//!    `discard_gradients()` is called instead and the weights stay as they were.
//!
//! A burn, candle or tch implementation keeps the graph (or the gradients) between steps 1 and 4;
//! see `examples/custom_env.rs` and `docs/algorithm.md`.
//!
//! # Data-parallel training: the flat gradient
//!
//! A trainer with a [`crate::collective::Collective`] of more than one rank averages the kept
//! gradient over the ranks between `backward` and `apply_gradients`. For that a model implements
//! three more methods, on both traits: `gradient_len` (the number of parameters, `Some(n)`),
//! `read_gradient` (the kept gradient as `n` `f64` values, zeros where none is kept) and
//! `write_gradient` (replace the kept gradient by `n` values, keeping one if there was none, so
//! that the next `apply_gradients` steps with it). The layout is the model's own, but it must be
//! the same on every rank. The defaults say `None`, and a trainer refuses such a model for a group
//! of more than one rank; with one rank nothing is read or written.
//!
//! # Errors
//!
//! Every call that computes returns `Result<_, Self::Error>`, an error type of the model's own
//! (as [`crate::env::GoalEnv::Error`]): a GPU backend that runs out of memory, or a framework
//! error, reaches the caller as [`crate::TrainError::Model`], which names the model, the call and
//! the iteration. Models that cannot fail (the reference networks) use
//! [`std::convert::Infallible`]. After a model error the trainer stays usable: the failed
//! iteration's samples are dropped and the next iteration collects afresh (see
//! [`crate::TrainError::Model`]).

use rand::Rng;

/// A batch of model inputs: `n` rows of observation and goal, row-major.
#[derive(Debug, Clone, Copy)]
pub struct Inputs<'a> {
    /// `n * obs_dim` values.
    pub obs: &'a [f64],
    /// `n * goal_dim` values.
    pub goals: &'a [f64],
    /// Observation width.
    pub obs_dim: usize,
    /// Goal width.
    pub goal_dim: usize,
}

impl<'a> Inputs<'a> {
    /// A batch view; panics if the slice lengths disagree with the widths (a programming error
    /// inside the pipeline, never user input).
    #[track_caller]
    pub fn new(obs: &'a [f64], goals: &'a [f64], obs_dim: usize, goal_dim: usize) -> Self {
        assert!(
            obs_dim > 0 && obs.len().is_multiple_of(obs_dim),
            "obs length {} is not a multiple of {obs_dim}",
            obs.len()
        );
        let n = obs.len() / obs_dim;
        assert_eq!(goals.len(), n * goal_dim, "goals length does not match {n} rows of {goal_dim}");
        Inputs { obs, goals, obs_dim, goal_dim }
    }

    /// Panics, naming `model` ("policy", "critic"), unless the batch has the widths the model was
    /// built for: a mismatch is a programming error, and every model checks it the same way.
    #[track_caller]
    pub fn assert_widths(&self, obs_dim: usize, goal_dim: usize, model: &str) {
        assert_eq!(
            (self.obs_dim, self.goal_dim),
            (obs_dim, goal_dim),
            "inputs are (obs_dim, goal_dim) = ({}, {}), the {model} takes ({obs_dim}, {goal_dim})",
            self.obs_dim,
            self.goal_dim
        );
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.obs.len() / self.obs_dim
    }

    /// Whether the batch has no rows.
    pub fn is_empty(&self) -> bool {
        self.obs.is_empty()
    }

    /// Observation of row `i`.
    pub fn obs_row(&self, i: usize) -> &'a [f64] {
        &self.obs[i * self.obs_dim..(i + 1) * self.obs_dim]
    }

    /// Goal of row `i`.
    pub fn goal_row(&self, i: usize) -> &'a [f64] {
        &self.goals[i * self.goal_dim..(i + 1) * self.goal_dim]
    }
}

/// A soft, goal-conditioned policy `pi(a | s, g)`.
///
/// Actions are row-major `n * action_dim` slices (one `f64` index per row for a discrete space).
/// `log_prob` is of the *unclipped* action: the env receives a clipped copy.
pub trait Policy {
    /// The model's own error (use [`std::convert::Infallible`] when it cannot fail).
    type Error: std::error::Error + Send + Sync + 'static;

    /// Width of an action.
    fn action_dim(&self) -> usize;

    /// Samples one action for each row into `actions` and writes its log-probability into `logp`.
    fn sample(
        &mut self,
        inputs: Inputs<'_>,
        rng: &mut dyn Rng,
        actions: &mut [f64],
        logp: &mut [f64],
    ) -> Result<(), Self::Error>;

    /// Whether [`Policy::sample_with_noise`] is implemented. Correlated exploration noise
    /// ([`CorrelatedNoise`](crate::config::CorrelatedNoise)) needs it; `false` (the default) makes
    /// that option a clear setup error.
    fn takes_noise(&self) -> bool {
        false
    }

    /// Like [`Policy::sample`], with the standard-normal draws given: `noise` holds
    /// `action_dim` values per row (row-major), each exactly standard normal, and a Gaussian
    /// policy takes `mu + sigma * noise`. `logp` is the log-probability of the action under the
    /// policy, as for `sample`.
    ///
    /// # Panics
    ///
    /// The default panics: it is only called on a policy whose `takes_noise` is `true`.
    fn sample_with_noise(
        &mut self,
        inputs: Inputs<'_>,
        noise: &[f64],
        actions: &mut [f64],
        logp: &mut [f64],
    ) -> Result<(), Self::Error> {
        let _ = (inputs, noise, actions, logp);
        unimplemented!("Policy::sample_with_noise: implement takes_noise and sample_with_noise")
    }

    /// The deterministic action (the mean, or the most likely class) for each row.
    fn mode(&mut self, inputs: Inputs<'_>, actions: &mut [f64]) -> Result<(), Self::Error>;

    /// `log pi(a_i | s_i, g_i)` and the entropy `H(pi(. | s_i, g_i))` for each row, without keeping
    /// anything for a backward pass.
    fn log_prob(
        &mut self,
        inputs: Inputs<'_>,
        actions: &[f64],
        logp: &mut [f64],
        entropy: &mut [f64],
    ) -> Result<(), Self::Error>;

    /// Like [`Policy::log_prob`], keeping what [`Policy::backward`] needs.
    fn forward_train(
        &mut self,
        inputs: Inputs<'_>,
        actions: &[f64],
        logp: &mut [f64],
        entropy: &mut [f64],
    ) -> Result<(), Self::Error>;

    /// Backpropagates `dL/dlog pi_i` and `dL/dH_i` through the last `forward_train`, keeps the
    /// gradient and returns its squared L2 norm.
    fn backward(&mut self, dlogp: &[f64], dentropy: &[f64]) -> Result<f64, Self::Error>;

    /// Scales the kept gradient by `scale` and takes one optimiser step with learning rate `lr`.
    fn apply_gradients(&mut self, scale: f64, lr: f64) -> Result<(), Self::Error>;

    /// Drops the kept gradient without touching the weights (called when it was not finite).
    fn discard_gradients(&mut self) {}

    /// Keeps any log-std parameters inside `[min, max]` after an update; returns how many values
    /// had to be clamped. Policies without such parameters keep the default (nothing to do).
    fn bound_log_std(&mut self, min: f64, max: f64) -> Result<usize, Self::Error> {
        let _ = (min, max);
        Ok(0)
    }

    /// Length of the flat gradient [`Policy::read_gradient`] and [`Policy::write_gradient`]
    /// speak, or `None` (the default) when the policy cannot take part in data-parallel training
    /// (see [the module documentation](self#data-parallel-training-the-flat-gradient)).
    fn gradient_len(&self) -> Option<usize> {
        None
    }

    /// Writes the kept gradient (after [`Policy::backward`], before [`Policy::apply_gradients`])
    /// into `out` (`gradient_len()` values; zeros when none is kept).
    ///
    /// # Panics
    ///
    /// The default panics: it is only called on a policy whose `gradient_len` is `Some`.
    fn read_gradient(&self, out: &mut [f64]) -> Result<(), Self::Error> {
        let _ = out;
        unimplemented!("Policy::read_gradient: implement gradient_len, read_gradient and write_gradient")
    }

    /// Replaces the kept gradient by `g` (`gradient_len()` values, in the layout of
    /// [`Policy::read_gradient`]); with no gradient kept, keeps `g`, so that the next
    /// [`Policy::apply_gradients`] steps with it.
    ///
    /// # Panics
    ///
    /// The default panics: it is only called on a policy whose `gradient_len` is `Some`.
    fn write_gradient(&mut self, g: &[f64]) -> Result<(), Self::Error> {
        let _ = g;
        unimplemented!("Policy::write_gradient: implement gradient_len, read_gradient and write_gradient")
    }

    /// Whether [`Policy::read_params`] and [`Policy::write_params`] are implemented, in the
    /// layout of the flat gradient (`gradient_len()` values). The natural-gradient policy step
    /// ([`PolicyStep::NaturalGradient`](crate::config::PolicyStep::NaturalGradient)) needs them
    /// (and the flat gradient); `false` (the default) makes that step a clear setup error.
    fn has_flat_params(&self) -> bool {
        false
    }

    /// Writes the policy's parameters into `out` (`gradient_len()` values, laid out as the flat
    /// gradient of [`Policy::read_gradient`]).
    ///
    /// # Panics
    ///
    /// The default panics: it is only called on a policy whose `has_flat_params` is `true`.
    fn read_params(&self, out: &mut [f64]) -> Result<(), Self::Error> {
        let _ = out;
        unimplemented!("Policy::read_params: implement has_flat_params, read_params and write_params")
    }

    /// Replaces the policy's parameters by `p` (in the layout of [`Policy::read_params`]), leaving
    /// the optimiser's state and any kept training pass alone: a [`Policy::backward`] after it
    /// still backpropagates through the last [`Policy::forward_train`]'s activations, with the
    /// new weights.
    ///
    /// # Panics
    ///
    /// The default panics: it is only called on a policy whose `has_flat_params` is `true`.
    fn write_params(&mut self, p: &[f64]) -> Result<(), Self::Error> {
        let _ = p;
        unimplemented!("Policy::write_params: implement has_flat_params, read_params and write_params")
    }
}

/// A universal value function `V(s, g)`.
pub trait ValueFn {
    /// The model's own error (use [`std::convert::Infallible`] when it cannot fail).
    type Error: std::error::Error + Send + Sync + 'static;

    /// `V(s_i, g_i)` for each row.
    fn value(&mut self, inputs: Inputs<'_>, out: &mut [f64]) -> Result<(), Self::Error>;

    /// Like [`ValueFn::value`], keeping what [`ValueFn::backward`] needs.
    fn forward_train(&mut self, inputs: Inputs<'_>, out: &mut [f64]) -> Result<(), Self::Error>;

    /// Backpropagates `dL/dV_i` through the last `forward_train`, keeps the gradient and returns
    /// its squared L2 norm.
    fn backward(&mut self, dvalue: &[f64]) -> Result<f64, Self::Error>;

    /// Scales the kept gradient by `scale` and takes one optimiser step with learning rate `lr`.
    fn apply_gradients(&mut self, scale: f64, lr: f64) -> Result<(), Self::Error>;

    /// Drops the kept gradient without touching the weights.
    fn discard_gradients(&mut self) {}

    /// Length of the flat gradient of [`ValueFn::read_gradient`] and [`ValueFn::write_gradient`],
    /// or `None` (the default): as [`Policy::gradient_len`].
    fn gradient_len(&self) -> Option<usize> {
        None
    }

    /// The kept gradient into `out`: as [`Policy::read_gradient`].
    ///
    /// # Panics
    ///
    /// The default panics: it is only called on a critic whose `gradient_len` is `Some`.
    fn read_gradient(&self, out: &mut [f64]) -> Result<(), Self::Error> {
        let _ = out;
        unimplemented!("ValueFn::read_gradient: implement gradient_len, read_gradient and write_gradient")
    }

    /// Replaces (or sets) the kept gradient: as [`Policy::write_gradient`].
    ///
    /// # Panics
    ///
    /// The default panics: it is only called on a critic whose `gradient_len` is `Some`.
    fn write_gradient(&mut self, g: &[f64]) -> Result<(), Self::Error> {
        let _ = g;
        unimplemented!("ValueFn::write_gradient: implement gradient_len, read_gradient and write_gradient")
    }
}
