//! Diagnostics for bit flipping: trains HIPPO (or PPO) on `--bits N` and, every `--probe-every`
//! iterations, measures the policy and the critic by goal distance `d` (the number of bits that
//! differ between state and goal) on fresh random pairs:
//!
//! - `p_good`: the policy's probability mass on the `d` bits that need flipping;
//! - `argmax_ok`: how often its most likely action is one of them;
//! - `value`, against `v_opt`, the value of an optimal policy (`-(1 - gamma^(d-1)) / (1 - gamma)`);
//! - `det_success`: deterministic episodes started at that distance (`BitFlip::reset_with`).
//!
//! Writes `OUT/probe.csv` (one row per probe and distance) and `OUT/metrics.csv`. Without
//! `--config` it trains with `HippoConfig::bit_flip()`.
//!
//! With `--from RUN` it trains nothing: it loads the run's checkpoint (a `bit_flip` run made with
//! `--checkpoint-every`; give its `--bits`, `--fixed-start` and `--hidden`) and probes that policy
//! once. The deterministic episodes that fail are then also described in `OUT/loops.csv`, per
//! distance: how many bits were still wrong when the episode first came back to a state it had
//! been in (from there a deterministic policy repeats itself to the time limit), and the length of
//! that cycle.
//!
//! ```text
//! cargo run --release --example bit_flip_probe -- --bits 16 --steps 100000 --config cfg.json --out runs/probe16
//! cargo run --release --example bit_flip_probe -- --bits 50 --hidden 256,256 --from runs/b50 --out runs/probe50
//! ```

use clap::Parser;
use hippo_rl::config::{Algo, HippoConfig};
use hippo_rl::env::{EpisodeStatus, GoalEnv};
use hippo_rl::envs::BitFlip;
use hippo_rl::nn::{CategoricalPolicy, ValueNet};
use hippo_rl::policy::{Inputs, Policy, ValueFn};
use hippo_rl::trainer::Trainer;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::io::Write;
use std::num::NonZeroUsize;
use std::path::PathBuf;

#[derive(Parser)]
struct Args {
    #[arg(long, default_value_t = 16)]
    bits: usize,
    #[arg(long)]
    fixed_start: bool,
    #[arg(long, default_value = "hippo", value_parser = ["ppo", "hippo"])]
    algo: String,
    #[arg(long, default_value_t = 100_000)]
    steps: u64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, default_value = "64,64")]
    hidden: String,
    /// Probe every this many iterations (and after the last).
    #[arg(long, default_value = "20")]
    probe_every: NonZeroUsize,
    /// Pairs per distance.
    #[arg(long, default_value = "100")]
    pairs: NonZeroUsize,
    /// Deterministic episodes per distance (at most `--pairs`).
    #[arg(long, default_value = "20")]
    episodes: NonZeroUsize,
    /// Probe the policy of this checkpoint (a file, or a run folder holding
    /// `checkpoint.safetensors`) instead of training.
    #[arg(long)]
    from: Option<PathBuf>,
    #[arg(long)]
    out: PathBuf,
}

type BitFlipTrainer = Trainer<BitFlip, CategoricalPolicy, ValueNet>;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = Args::parse();
    let n = a.bits;
    let hidden: Vec<usize> = a.hidden.split(',').map(|s| s.trim().parse()).collect::<Result<_, _>>()?;
    let mut rng = ChaCha8Rng::seed_from_u64(a.seed ^ 0x5eed);
    let policy = CategoricalPolicy::new(n, n, n, &hidden, &mut rng);
    let value = ValueNet::new(n, n, &hidden, &mut rng);
    let env = || BitFlip::new(n).map(|e| e.with_fixed_start(a.fixed_start));
    std::fs::create_dir_all(&a.out)?;
    let mut probe = std::fs::File::create(a.out.join("probe.csv"))?;
    writeln!(probe, "iteration,timesteps,d,p_good,argmax_ok,value,v_opt,det_success,entropy")?;
    let mut probe_env = env()?;
    let mut prng = ChaCha8Rng::seed_from_u64(a.seed ^ 0xbeef);
    if let Some(from) = &a.from {
        let path = if from.is_dir() { from.join("checkpoint.safetensors") } else { from.clone() };
        let mut tr = BitFlipTrainer::load_checkpoint(&path, vec![env()?], Some(env()?), policy, value)?;
        let mut loops = std::fs::File::create(a.out.join("loops.csv"))?;
        writeln!(loops, "d,episodes,failed,failed_with_cycle,wrong_at_cycle,cycle_len")?;
        let line = probe_once(&mut tr, &a, &mut prng, &mut probe_env, &mut probe, Some(&mut loops))?;
        println!("[{} steps, from {}] p_good/det by d:{line}", tr.timesteps(), path.display());
        return Ok(());
    }
    let mut cfg: HippoConfig = match &a.config {
        Some(p) => serde_json::from_str(&std::fs::read_to_string(p)?)?,
        None => HippoConfig::bit_flip(),
    };
    cfg.algo = if a.algo == "ppo" { Algo::Ppo } else { Algo::Hippo };
    cfg.seed = a.seed;
    cfg.total_timesteps = a.steps;
    let cfg = cfg.check()?;
    let mut tr = Trainer::new(cfg, vec![env()?], Some(env()?), policy, value)?;
    let mut metrics = std::fs::File::create(a.out.join("metrics.csv"))?;
    writeln!(metrics, "iteration,timesteps,eval_success_rate,entropy,explained_variance,samples_relabelled")?;
    let iters = tr.planned_iterations();
    for it in 1..=iters {
        let st = tr.train_iteration()?;
        writeln!(
            metrics,
            "{},{},{},{},{},{}",
            st.iteration,
            st.timesteps,
            st.eval_success_rate.map_or(f64::NAN, |x| x),
            st.entropy,
            st.explained_variance,
            st.samples_relabelled
        )?;
        if it % a.probe_every.get() != 0 && it != iters {
            continue;
        }
        let line = probe_once(&mut tr, &a, &mut prng, &mut probe_env, &mut probe, None)?;
        println!(
            "[{} steps] eval {:.2} ent {:.2} | p_good/det by d:{}",
            st.timesteps,
            st.eval_success_rate.unwrap_or(f64::NAN),
            st.entropy,
            line
        );
    }
    Ok(())
}

/// One probe of the trainer's policy and critic at every distance; writes its rows to `probe`
/// (and, given `loops`, the failed episodes' cycles) and returns a short summary for the log.
fn probe_once(
    tr: &mut BitFlipTrainer,
    a: &Args,
    prng: &mut ChaCha8Rng,
    probe_env: &mut BitFlip,
    probe: &mut std::fs::File,
    mut loops: Option<&mut std::fs::File>,
) -> Result<String, Box<dyn std::error::Error>> {
    let n = a.bits;
    let gamma = tr.config().gamma;
    let (it, timesteps) = (tr.iteration(), tr.timesteps());
    let mut line = String::new();
    // `ValueFn::value` needs `&mut`; the trainer lends its critic only shared
    let mut vf = tr.value_fn().clone();
    for d in 1..=n {
        let m = a.pairs.get();
        let (mut obs, mut goals) = (Vec::with_capacity(m * n), Vec::with_capacity(m * n));
        let mut differ = Vec::with_capacity(m);
        for _ in 0..m {
            let s: Vec<f64> =
                (0..n).map(|_| if a.fixed_start { 0.0 } else { f64::from(prng.random_range(0..2u8)) }).collect();
            let mut g = s.clone();
            let mut idx: Vec<usize> = (0..n).collect();
            for i in 0..d {
                let j = prng.random_range(i..n);
                idx.swap(i, j);
                g[idx[i]] = 1.0 - g[idx[i]];
            }
            differ.push(idx[..d].to_vec());
            obs.extend_from_slice(&s);
            goals.extend_from_slice(&g);
        }
        let norm = tr.input_norm();
        let (mut no, mut ng) = (vec![0.0; obs.len()], vec![0.0; goals.len()]);
        norm.normalize_obs(&obs, &mut no);
        norm.goal_rows(&goals, &obs, &mut ng); // the achieved goal is the state
        let inputs = Inputs::new(&no, &ng, n, n);
        // log-probabilities of every action
        let mut lp = vec![vec![0.0; m]; n];
        let mut ent = vec![0.0; m];
        for (act, row) in lp.iter_mut().enumerate() {
            let acts = vec![act as f64; m];
            tr.policy_mut().log_prob(inputs, &acts, row, &mut ent);
        }
        let mut values = vec![0.0; m];
        vf.value(inputs, &mut values);
        let (mut p_good, mut ok) = (0.0, 0.0);
        for k in 0..m {
            p_good += differ[k].iter().map(|&i| lp[i][k].exp()).sum::<f64>();
            let best = (0..n).max_by(|&x, &y| lp[x][k].total_cmp(&lp[y][k])).unwrap_or(0);
            ok += f64::from(u8::from(differ[k].contains(&best)));
        }
        // deterministic episodes from the first pairs
        let runs = m.min(a.episodes.get());
        let mut succ = 0.0;
        let (mut failed, mut cycled, mut wrong_sum, mut len_sum) = (0usize, 0usize, 0usize, 0usize);
        for k in 0..runs {
            let goal = &goals[k * n..(k + 1) * n];
            let mut o = probe_env.reset_with(&obs[k * n..(k + 1) * n], goal)?;
            let mut seen = vec![o.observation.clone()];
            let mut cycle: Option<(usize, usize)> = None;
            loop {
                let (mut on, mut gn) = (vec![0.0; n], vec![0.0; n]);
                tr.input_norm().normalize_obs(&o.observation, &mut on);
                tr.input_norm().goal_rows(&o.desired_goal, &o.achieved_goal, &mut gn);
                let mut act = [0.0];
                tr.policy_mut().mode(Inputs::new(&on, &gn, n, n), &mut act);
                let step = probe_env.step(&act)?;
                if cycle.is_none()
                    && let Some(at) = seen.iter().position(|s| *s == step.obs.observation)
                {
                    let wrong = step.obs.observation.iter().zip(goal).filter(|(x, y)| x != y).count();
                    cycle = Some((wrong, seen.len() - at));
                }
                seen.push(step.obs.observation.clone());
                if step.status != EpisodeStatus::Running {
                    if probe_env.is_success(&step.obs.achieved_goal, &step.obs.desired_goal) {
                        succ += 1.0;
                    } else {
                        failed += 1;
                        if let Some((wrong, len)) = cycle {
                            cycled += 1;
                            wrong_sum += wrong;
                            len_sum += len;
                        }
                    }
                    break;
                }
                o = step.obs;
            }
        }
        if let Some(f) = loops.as_deref_mut() {
            let mean = |x: usize| if cycled > 0 { x as f64 / cycled as f64 } else { f64::NAN };
            writeln!(f, "{d},{runs},{failed},{cycled},{:.2},{:.2}", mean(wrong_sum), mean(len_sum))?;
        }
        let mf = m as f64;
        let v_opt = -(1.0 - gamma.powi(d as i32 - 1)) / (1.0 - gamma);
        let mean_ent = ent.iter().sum::<f64>() / mf;
        writeln!(
            probe,
            "{},{},{d},{:.4},{:.3},{:.3},{:.3},{:.3},{:.3}",
            it,
            timesteps,
            p_good / mf,
            ok / mf,
            values.iter().sum::<f64>() / mf,
            v_opt,
            succ / runs as f64,
            mean_ent
        )?;
        if d % 4 == 0 || d == 1 {
            line += &format!(" d{d}:{:.2}/{:.2}", p_good / mf, succ / runs as f64);
        }
    }
    Ok(line)
}
