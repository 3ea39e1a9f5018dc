//! The learner against the machine's arithmetic ceiling, and where a FetchPush iteration's time goes.
//!
//! `cargo bench --bench learner_speed` (add `--features mujoco` for the whole FetchPush iterations;
//! `HIPPO_RL_BENCH_REPEATS=N` update phases per network, default 3, and `HIPPO_RL_BENCH_ROUNDS=N`
//! FetchPush rounds, default 3; medians are printed).
//!
//! 1. **Ceiling**: one `1024 x 1024 x 1024` product with faer on one thread, per precision (the
//!    best of 5), and the same at a minibatch's shape (`139 x 256 x 256`).
//! 2. **Update phase**: the learning half of one HIPPO iteration
//!    ([`Trainer::relearn_last_rollouts`]: relabelling, recomputation under `g'`, GAE and 10 epochs
//!    of 32 minibatches) on FetchPush-shaped data (25 observation and 3 goal inputs, 4 actions, 50-step
//!    episodes) with the manipulation preset (`future` goals, `k = 4`, achieved goals dropped). The
//!    data come from [`PushShaped`], a stand-in env whose "object" jumps at random steps, so that
//!    about 2,400 of the 8,192 relabelled steps are kept, as in the FetchPush runs mid-training:
//!    the bench prints the counts. Multiply-adds are counted from the layer sizes (forward of the
//!    recomputation and of every minibatch, and the two products of each backward layer) and the
//!    rate is divided by the ceiling of the same precision.
//! 3. **Whole iterations** (feature `mujoco`): HIPPO on sparse FetchPush with the manipulation
//!    preset, evaluation off, 3 x 256 networks, in rounds: one iteration with 1 actor on 1 thread
//!    (collection and learning seconds), the learning phase of the stand-in at the mid-training
//!    sample count (early FetchPush iterations keep only a few hundred relabelled steps, so their
//!    learning is cheaper than mid-training), and one iteration of the same 2-actor run on 1 and
//!    on 2 threads (the speedup is taken per round).

use faer::{Accum, Mat, Par};
use hippo_rl::config::HippoConfig;
use hippo_rl::env::{ActionSpace, EnvSpec, EpisodeStatus, GoalEnv, GoalObs, Step};
use hippo_rl::nn::{GaussianPolicy, Real, ValueNet};
use hippo_rl::stats::IterationStats;
use hippo_rl::trainer::Trainer;
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

const OBS: usize = 25;
const GOAL: usize = 3;
const ACT: usize = 4;
const EPISODE: usize = 50;

/// FetchPush's shapes without the physics: a gripper that follows the action and an object that
/// jumps to a fresh random place with probability `JUMP` per step (elsewhere it stays, as an
/// untouched block does). Sparse reward, success within 0.05.
#[derive(Clone)]
struct PushShaped {
    spec: EnvSpec,
    rng: ChaCha8Rng,
    grip: [f64; 3],
    object: [f64; 3],
    goal: [f64; 3],
    t: usize,
}

/// The object's jump probability per step; with it about 2,400 relabelled steps are kept per
/// 2,048-step iteration (printed by the bench).
const JUMP: f64 = 0.04;

impl PushShaped {
    fn new(seed: u64) -> Self {
        let spec = EnvSpec::new(OBS, GOAL, ActionSpace::uniform_box(ACT, -1.0, 1.0), EPISODE);
        PushShaped {
            spec,
            rng: ChaCha8Rng::seed_from_u64(seed),
            grip: [0.0; 3],
            object: [0.0; 3],
            goal: [0.0; 3],
            t: 0,
        }
    }

    fn obs(&self) -> GoalObs {
        let mut o = Vec::with_capacity(OBS);
        o.extend_from_slice(&self.grip);
        o.extend_from_slice(&self.object);
        o.extend((0..OBS - 6).map(|k| (self.grip[k % 3] - self.object[k % 3]) * (k as f64 * 0.1 + 1.0)));
        GoalObs { observation: o, achieved_goal: self.object.to_vec(), desired_goal: self.goal.to_vec() }
    }
}

impl GoalEnv for PushShaped {
    type Error = std::convert::Infallible;

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> Result<GoalObs, Self::Error> {
        for k in 0..3 {
            self.grip[k] = rng.random_range(-0.1..0.1);
            self.object[k] = rng.random_range(-0.15..0.15);
            self.goal[k] = rng.random_range(-0.15..0.15);
        }
        self.t = 0;
        Ok(self.obs())
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, Self::Error> {
        for (g, a) in self.grip.iter_mut().zip(action) {
            *g += 0.05 * a;
        }
        if self.rng.random_bool(JUMP) {
            for o in &mut self.object {
                *o = self.rng.random_range(-0.15..0.15);
            }
        }
        self.t += 1;
        let obs = self.obs();
        let reward = self.reward(&obs.achieved_goal, &obs.desired_goal);
        let status = if self.t >= EPISODE { EpisodeStatus::Truncated } else { EpisodeStatus::Running };
        Ok(Step { obs, reward, status })
    }

    fn reward(&self, achieved: &[f64], desired: &[f64]) -> f64 {
        if self.is_success(achieved, desired) { 0.0 } else { -1.0 }
    }

    fn is_success(&self, achieved: &[f64], desired: &[f64]) -> bool {
        achieved.iter().zip(desired).map(|(a, d)| (a - d) * (a - d)).sum::<f64>().sqrt() < 0.05
    }
}

fn repeats() -> usize {
    std::env::var("HIPPO_RL_BENCH_REPEATS").ok().and_then(|v| v.parse().ok()).unwrap_or(3).max(1)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Multiply-adds per second of `m x k` times `k x n` into `m x n` on one thread, the best of `reps`.
fn matmul_rate<T: faer::traits::ComplexField + Copy>(m: usize, k: usize, n: usize, reps: usize, one: T) -> f64 {
    let a = Mat::<T>::from_fn(m, k, |i, j| if (i + j) % 3 == 0 { one } else { T::zero_impl() });
    let b = Mat::<T>::from_fn(k, n, |i, j| if (i * 7 + j) % 5 == 0 { one } else { T::zero_impl() });
    let mut c = Mat::<T>::zeros(m, n);
    // enough calls per timing to last about 20 ms at 40 G/s
    let calls = (8e8 / (m * k * n) as f64).ceil() as usize;
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        for _ in 0..calls {
            faer::linalg::matmul::matmul(c.as_mut(), Accum::Replace, a.as_ref(), b.as_ref(), one, Par::Seq);
        }
        best = best.min(t.elapsed().as_secs_f64() / calls as f64);
    }
    std::hint::black_box(&c);
    (m * k * n) as f64 / best
}

/// Multiply-adds of one pass of `rows` rows forward through a net of `sizes`, and of a forward plus
/// backward (the weight gradient of every layer, the input gradient of every layer but the first).
fn macs(sizes: &[usize]) -> (f64, f64) {
    let fwd: usize = sizes.windows(2).map(|w| w[0] * w[1]).sum();
    let first = sizes[0] * sizes[1];
    (fwd as f64, (3 * fwd - first) as f64)
}

/// The learner's multiply-adds in one update phase with `st`'s sample counts: the recomputation
/// (policy and critic forward over the original rows and `copies` relabelled copies, plus the
/// critic's bootstrap rows, here one per episode and copy), then every epoch's forward and backward.
fn phase_macs(hidden: &[usize], st: &IterationStats, n_steps: usize, copies: usize, epochs: usize) -> f64 {
    let mut p = vec![OBS + GOAL];
    p.extend_from_slice(hidden);
    let mut v = p.clone();
    p.push(ACT);
    v.push(1);
    let ((pf, pt), (vf, vt)) = (macs(&p), macs(&v));
    let evaluated = (n_steps * (1 + copies)) as f64;
    let bootstrap = (n_steps / EPISODE * (1 + copies)) as f64;
    let recompute = evaluated * (pf + vf) + bootstrap * vf;
    let samples = (st.samples_original + st.samples_relabelled) as f64;
    recompute + epochs as f64 * samples * (pt + vt)
}

struct PhaseRow {
    label: String,
    samples: (usize, usize),
    seconds: f64,
    rate: f64,
    /// The ceiling of `T`, measured around each repeat.
    ceiling: f64,
    /// Medians over the repeats of the rate over the ceiling measured just before and after it.
    of_ceiling: f64,
}

/// The ceiling of `T`'s precision: a `1024 x 1024 x 1024` product, best of 3.
fn ceiling<T: Real>() -> f64 {
    matmul_rate::<T>(1024, 1024, 1024, 3, T::from_f64(1.0))
}

/// A HIPPO trainer on the stand-in (manipulation preset, eval off, 1 thread) in precision `T`,
/// after one iteration, so that its learning phase can be run again.
fn stand_in<T: Real>(hidden: &[usize]) -> Trainer<PushShaped, GaussianPolicy<T>, ValueNet<T>> {
    let cfg = HippoConfig { eval_episodes: 0, ..HippoConfig::fetch_manipulation() }.check().expect("config");
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let policy = GaussianPolicy::new(OBS, GOAL, ACT, hidden, &mut rng).with_log_std_init(-0.5).cast::<T>();
    let value = ValueNet::new(OBS, GOAL, hidden, &mut rng).cast::<T>();
    let mut t = Trainer::new(cfg, vec![PushShaped::new(7)], None, policy, value)
        .expect("trainer")
        .with_threads(1)
        .expect("threads");
    t.train_iteration().expect("iteration");
    t
}

/// The multiply-add rates of two `f` products run at once on two threads.
fn two_at_once(f: fn() -> f64) -> [f64; 2] {
    std::thread::scope(|s| [s.spawn(f), s.spawn(f)].map(|h| h.join().expect("thread")))
}

fn update_phase<T: Real>(hidden: &[usize], label: &str) -> PhaseRow {
    let mut trainer = stand_in::<T>(hidden);
    let cfg = trainer.config();
    let (n_steps, epochs, copies) = (cfg.n_steps, cfg.n_epochs, cfg.hindsight.strategy.copies());
    let (mut secs, mut rates, mut ceilings, mut ratios, mut last) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), None);
    for _ in 0..repeats() {
        // the machine's speed drifts: each repeat is paired with the ceiling measured around it
        let before = ceiling::<T>();
        let st = trainer.relearn_last_rollouts().expect("update phase");
        let after = ceiling::<T>();
        let rate = phase_macs(hidden, &st, n_steps, copies, epochs) / st.learn_s;
        secs.push(st.learn_s);
        rates.push(rate);
        ceilings.push(0.5 * (before + after));
        ratios.push(rate / (0.5 * (before + after)));
        last = Some(st);
    }
    let st = last.expect("at least one repeat");
    PhaseRow {
        label: label.to_string(),
        samples: (st.samples_original, st.samples_relabelled),
        seconds: median(secs),
        rate: median(rates),
        ceiling: median(ceilings),
        of_ceiling: median(ratios),
    }
}

#[cfg(feature = "mujoco")]
mod fetch_push {
    use super::*;
    use hippo_rl::envs::{Fetch, Push, RewardType};

    pub type PushTrainer<T> = Trainer<Fetch<Push>, GaussianPolicy<T>, ValueNet<T>>;

    /// A HIPPO trainer on sparse FetchPush (manipulation preset, eval off) with `actors` actors on
    /// `threads` threads, after one warm-up iteration.
    pub fn trainer<T: Real>(hidden: &[usize], actors: usize, threads: usize) -> PushTrainer<T> {
        let cfg = HippoConfig { eval_episodes: 0, ..HippoConfig::fetch_manipulation() }.check().expect("config");
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let env = || Fetch::<Push>::with_default_model(RewardType::Sparse).expect("FetchPush: run `cargo xtask setup`");
        let spec = env().spec().clone();
        let policy = GaussianPolicy::new(spec.obs_dim, spec.goal_dim, spec.action_dim(), hidden, &mut rng)
            .with_log_std_init(-0.5)
            .cast::<T>();
        let value = ValueNet::new(spec.obs_dim, spec.goal_dim, hidden, &mut rng).cast::<T>();
        let envs = (0..actors).map(|_| env()).collect();
        let mut t =
            Trainer::new(cfg, envs, None, policy, value).expect("trainer").with_threads(threads).expect("threads");
        t.train_iteration().expect("warm-up iteration");
        t
    }

    /// Rounds of: one iteration of 1 actor on 1 thread, of 2 actors on 1 thread and on 2 threads
    /// (the same run: its numbers do not depend on the threads), and the stand-in's learning phase
    /// at the mid-training count. Prints one table row of medians over the rounds.
    pub fn rounds<T: Real>(hidden: &[usize], rounds: usize) {
        let (mut a, mut b, mut c) =
            (trainer::<T>(hidden, 1, 1), trainer::<T>(hidden, 2, 1), trainer::<T>(hidden, 2, 2));
        let mut mid = stand_in::<T>(hidden);
        let (mut collect, mut learn, mut mid_learn, mut speedup, mut samples) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), (0, 0));
        for _ in 0..rounds {
            let sa = a.train_iteration().expect("iteration");
            let sb = b.train_iteration().expect("iteration");
            let sc = c.train_iteration().expect("iteration");
            assert_eq!(sb.policy_loss.to_bits(), sc.policy_loss.to_bits(), "1 and 2 threads ran different work");
            let sm = mid.relearn_last_rollouts().expect("update phase");
            collect.push(sa.collect_s);
            learn.push(sa.learn_s);
            mid_learn.push(sm.learn_s);
            speedup.push(sb.iteration_s / sc.iteration_s);
            samples = (sa.samples_relabelled, sm.samples_relabelled);
        }
        let (c, l, m) = (median(collect), median(learn), median(mid_learn));
        println!(
            "| {} | {c:.2} | {l:.2} ({} relabelled) | {:.2} | {m:.2} ({} relabelled) | {:.2} | {:.2} |",
            T::PRECISION,
            samples.0,
            l / (c + l),
            samples.1,
            m / (c + m),
            median(speedup)
        );
    }
}

fn main() {
    // for profiling: `HIPPO_RL_BENCH_ONLY=f32` (or f64) runs only the 3 x 256 update phases
    if let Ok(only) = std::env::var("HIPPO_RL_BENCH_ONLY") {
        if only == "ceiling" {
            for _ in 0..3 {
                let one = ceiling::<f32>();
                let t = two_at_once(ceiling::<f32>);
                println!(
                    "f32 ceiling: 1 thread {:.1} G/s, 2 threads {:.1} + {:.1} G/s",
                    one / 1e9,
                    t[0] / 1e9,
                    t[1] / 1e9
                );
            }
            return;
        }
        let row = match only.as_str() {
            "f32" => update_phase::<f32>(&[256, 256, 256], "3 x 256"),
            _ => update_phase::<f64>(&[256, 256, 256], "3 x 256"),
        };
        println!("3 x 256, {only}: {:.3} s, {:.2} of the ceiling", row.seconds, row.of_ceiling);
        return;
    }
    println!("# learner_speed\n");
    let layer = [matmul_rate::<f64>(139, 256, 256, 5, 1.0), matmul_rate::<f32>(139, 256, 256, 5, 1.0)];
    let square = [ceiling::<f64>(), ceiling::<f32>()];
    println!("| product (1 thread) | f64 G multiply-adds/s | f32 G multiply-adds/s |");
    println!("|---|---|---|");
    println!("| 139 x 256 x 256 (a minibatch layer) | {:.1} | {:.1} |", layer[0] / 1e9, layer[1] / 1e9);
    println!("| 1024 x 1024 x 1024 (the ceiling) | {:.1} | {:.1} |", square[0] / 1e9, square[1] / 1e9);
    // what a second core adds to arithmetic: the same product on two threads at once (total)
    let (t64, t32) = (two_at_once(ceiling::<f64>), two_at_once(ceiling::<f32>));
    println!(
        "| 1024 x 1024 x 1024, two at once on 2 threads (total) | {:.1} | {:.1} |\n",
        (t64[0] + t64[1]) / 1e9,
        (t32[0] + t32[1]) / 1e9
    );

    println!(
        "| networks | precision | samples (original + relabelled) | update phase s | G multiply-adds/s | ceiling G/s | of the ceiling |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (hidden, tag) in [(&[64, 64][..], "64 x 64"), (&[256, 256, 256][..], "3 x 256")] {
        for (k, row) in [update_phase::<f64>(hidden, tag), update_phase::<f32>(hidden, tag)].into_iter().enumerate() {
            println!(
                "| {} | {} | {} + {} | {:.3} | {:.1} | {:.1} | {:.2} |",
                row.label,
                ["f64", "f32"][k],
                row.samples.0,
                row.samples.1,
                row.seconds,
                row.rate / 1e9,
                row.ceiling / 1e9,
                row.of_ceiling
            );
        }
    }

    #[cfg(feature = "mujoco")]
    {
        let n = std::env::var("HIPPO_RL_BENCH_ROUNDS").ok().and_then(|v| v.parse().ok()).unwrap_or(3usize);
        println!(
            "\nFetchPush, sparse, manipulation preset, eval off, 3 x 256, {n} rounds after a warm-up iteration \
             (medians); 1 actor on 1 thread unless said:\n"
        );
        println!(
            "| precision | collect s | learn s | learn share | learn s at mid-training (stand-in) | learn share at mid-training | 2 actors: 1 -> 2 threads |"
        );
        println!("|---|---|---|---|---|---|---|");
        let hidden = [256, 256, 256];
        fetch_push::rounds::<f64>(&hidden, n);
        fetch_push::rounds::<f32>(&hidden, n);
    }
}
