//! Your own goal env, trained with HIPPO: a point on a plane that must reach a target.
//!
//! `cargo run --release --example custom_env` (Ctrl-C stops it with a checkpoint; run it again
//! to go on from there)
use hippo_rl::env::{ActionSpace, EnvSpec, EpisodeStatus, GoalEnv, GoalObs, Step};
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::observe::FnObserver;
use hippo_rl::trainer::{Checkpointing, RunEnd, RunOptions, StopFlag};
use hippo_rl::{HippoConfig, Trainer};
use rand::{Rng, RngExt, SeedableRng};

/// A point in `[-1, 1]^2` moved by `0.1 * action`; the goal is a random point; success within 0.1.
#[derive(Clone)]
struct Plane {
    spec: EnvSpec,
    pos: [f64; 2],
    goal: [f64; 2],
    t: usize,
}

#[derive(Debug, thiserror::Error)]
#[error("expected an action of length 2, got {0}")]
struct BadAction(usize);

impl Plane {
    fn new() -> Self {
        let spec = EnvSpec::new(2, 2, ActionSpace::uniform_box(2, -1.0, 1.0), 30);
        Plane { spec, pos: [0.0; 2], goal: [0.0; 2], t: 0 }
    }
    fn obs(&self) -> GoalObs {
        GoalObs { observation: self.pos.to_vec(), achieved_goal: self.pos.to_vec(), desired_goal: self.goal.to_vec() }
    }
}

impl GoalEnv for Plane {
    type Error = BadAction;
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self, rng: &mut dyn Rng) -> Result<GoalObs, BadAction> {
        self.pos = [0.0; 2];
        self.goal = [rng.random_range(-0.8..0.8), rng.random_range(-0.8..0.8)];
        self.t = 0;
        Ok(self.obs())
    }
    fn step(&mut self, action: &[f64]) -> Result<Step, BadAction> {
        if action.len() != 2 {
            return Err(BadAction(action.len()));
        }
        for (p, a) in self.pos.iter_mut().zip(action) {
            *p = (*p + 0.1 * a).clamp(-1.0, 1.0);
        }
        self.t += 1;
        let obs = self.obs();
        let reward = self.reward(&obs.achieved_goal, &obs.desired_goal);
        let status = if self.t >= 30 { EpisodeStatus::Truncated } else { EpisodeStatus::Running };
        Ok(Step { obs, reward, status })
    }
    // sparse reward: 0 on success, -1 otherwise — a pure function of (achieved, desired)
    fn reward(&self, achieved: &[f64], desired: &[f64]) -> f64 {
        if self.is_success(achieved, desired) { 0.0 } else { -1.0 }
    }
    fn is_success(&self, achieved: &[f64], desired: &[f64]) -> bool {
        achieved.iter().zip(desired).map(|(a, d)| (a - d).powi(2)).sum::<f64>().sqrt() < 0.1
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cfg = HippoConfig { total_timesteps: 40_960, seed: 3, ..HippoConfig::default() }.check()?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let policy = GaussianPolicy::new(2, 2, 2, &[64, 64], &mut rng);
    let value = ValueNet::new(2, 2, &[64, 64], &mut rng);
    // a run stopped with Ctrl-C goes on from its checkpoint when started again
    let ck = std::env::temp_dir().join("hippo-rl-custom-env.safetensors");
    let mut trainer = if ck.is_file() {
        println!("resuming from {}", ck.display());
        Trainer::load_checkpoint(&ck, vec![Plane::new()], Some(Plane::new()), policy, value)?
    } else {
        Trainer::new(cfg, vec![Plane::new()], Some(Plane::new()), policy, value)?
    };
    let mut print = FnObserver(|s: &hippo_rl::stats::IterationStats| {
        println!(
            "{:>6} steps  success {:.2}  eval {:.2}",
            s.timesteps,
            s.success_rate,
            s.eval_success_rate.unwrap_or(f64::NAN)
        );
    });
    // checkpoints every 5 iterations, at the end and at a stop; Ctrl-C stops after the iteration
    let opts = RunOptions::default().checkpoint(Checkpointing::new(&ck, 5)).stop_on(StopFlag::on_ctrl_c()?);
    match trainer.run_to_end(&opts, &mut print)? {
        RunEnd::Stopped { iteration, .. } => println!("stopped after iteration {iteration}: run again to resume"),
        _ => std::fs::remove_file(&ck)?, // finished: the next start is a new run
    }
    Ok(())
}
