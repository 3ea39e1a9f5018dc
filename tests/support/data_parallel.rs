//! What the tests of data-parallel training share (`tests/collective.rs` over in-process ranks,
//! `tests/mpi.rs` over MPI): their configs and models, and a model wrapper that records the kept
//! gradient of every `apply_gradients`.

use hippo_rl::config::{Algo, HippoConfig, Minibatch};
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::policy::{Inputs, Policy, ValueFn};
use rand::{Rng, SeedableRng};
use std::sync::{Arc, Mutex};

/// A small HIPPO config that exercises every job-wide decision (adaptive rate, KL stop,
/// advantages normalised per group).
pub fn hippo() -> HippoConfig {
    let mut cfg = HippoConfig {
        algo: Algo::Hippo,
        n_steps: 128,
        total_timesteps: 128 * 8,
        n_epochs: 3,
        minibatch: Minibatch::Size(100),
        adaptive_lr: Some(Default::default()),
        eval_episodes: 0,
        anneal_lr: true,
        ..HippoConfig::default()
    };
    cfg.guards.target_kl = Some(0.02);
    cfg.hindsight.normalize_relabelled_apart = true;
    cfg
}

/// A small PPO config.
pub fn ppo() -> HippoConfig {
    HippoConfig { algo: Algo::Ppo, n_steps: 128, total_timesteps: 128 * 8, eval_episodes: 0, ..HippoConfig::default() }
}

/// PointReach-sized models of 16 x 16, the same for every rank of one seed.
pub fn models(seed: u64) -> (GaussianPolicy, ValueNet) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (GaussianPolicy::new(6, 3, 3, &[16, 16], &mut rng), ValueNet::new(6, 3, &[16, 16], &mut rng))
}

/// A model that records the kept gradient each `apply_gradients` steps with, and whose
/// `backward` number `nan_at` (0-based) reports a non-finite norm.
#[derive(Debug, Clone)]
pub struct Recording<M> {
    pub inner: M,
    pub seen: Arc<Mutex<Vec<Vec<f64>>>>,
    pub nan_at: Option<usize>,
    backwards: usize,
}

impl<M> Recording<M> {
    pub fn new(inner: M) -> Self {
        Recording { inner, seen: Arc::default(), nan_at: None, backwards: 0 }
    }
}

fn kept<F: Fn(&mut [f64])>(len: usize, read: F) -> Vec<f64> {
    let mut g = vec![0.0; len];
    read(&mut g);
    g
}

impl<P: Policy> Policy for Recording<P> {
    type Error = P::Error;
    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }
    fn sample(&mut self, i: Inputs<'_>, r: &mut dyn Rng, a: &mut [f64], l: &mut [f64]) -> Result<(), P::Error> {
        self.inner.sample(i, r, a, l)
    }
    fn mode(&mut self, i: Inputs<'_>, a: &mut [f64]) -> Result<(), P::Error> {
        self.inner.mode(i, a)
    }
    fn log_prob(&mut self, i: Inputs<'_>, a: &[f64], l: &mut [f64], h: &mut [f64]) -> Result<(), P::Error> {
        self.inner.log_prob(i, a, l, h)
    }
    fn forward_train(&mut self, i: Inputs<'_>, a: &[f64], l: &mut [f64], h: &mut [f64]) -> Result<(), P::Error> {
        self.inner.forward_train(i, a, l, h)
    }
    fn backward(&mut self, dl: &[f64], dh: &[f64]) -> Result<f64, P::Error> {
        let g2 = self.inner.backward(dl, dh)?;
        self.backwards += 1;
        Ok(if self.nan_at == Some(self.backwards - 1) { f64::NAN } else { g2 })
    }
    fn apply_gradients(&mut self, scale: f64, lr: f64) -> Result<(), P::Error> {
        let len = self.inner.gradient_len().unwrap();
        let g = kept(len, |g| self.inner.read_gradient(g).map_err(|_| ()).unwrap());
        self.seen.lock().unwrap().push(g);
        self.inner.apply_gradients(scale, lr)
    }
    fn discard_gradients(&mut self) {
        self.inner.discard_gradients()
    }
    fn bound_log_std(&mut self, min: f64, max: f64) -> Result<usize, P::Error> {
        self.inner.bound_log_std(min, max)
    }
    fn gradient_len(&self) -> Option<usize> {
        self.inner.gradient_len()
    }
    fn read_gradient(&self, out: &mut [f64]) -> Result<(), P::Error> {
        self.inner.read_gradient(out)
    }
    fn write_gradient(&mut self, g: &[f64]) -> Result<(), P::Error> {
        self.inner.write_gradient(g)
    }
}

impl<V: ValueFn> ValueFn for Recording<V> {
    type Error = V::Error;
    fn value(&mut self, i: Inputs<'_>, out: &mut [f64]) -> Result<(), V::Error> {
        self.inner.value(i, out)
    }
    fn forward_train(&mut self, i: Inputs<'_>, out: &mut [f64]) -> Result<(), V::Error> {
        self.inner.forward_train(i, out)
    }
    fn backward(&mut self, dv: &[f64]) -> Result<f64, V::Error> {
        self.inner.backward(dv)
    }
    fn apply_gradients(&mut self, scale: f64, lr: f64) -> Result<(), V::Error> {
        let len = self.inner.gradient_len().unwrap();
        let g = kept(len, |g| self.inner.read_gradient(g).map_err(|_| ()).unwrap());
        self.seen.lock().unwrap().push(g);
        self.inner.apply_gradients(scale, lr)
    }
    fn discard_gradients(&mut self) {
        self.inner.discard_gradients()
    }
    fn gradient_len(&self) -> Option<usize> {
        self.inner.gradient_len()
    }
    fn read_gradient(&self, out: &mut [f64]) -> Result<(), V::Error> {
        self.inner.read_gradient(out)
    }
    fn write_gradient(&mut self, g: &[f64]) -> Result<(), V::Error> {
        self.inner.write_gradient(g)
    }
}
