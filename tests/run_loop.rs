//! `Trainer::run_to_end`, the loop a library user gets: it checkpoints every K iterations, at the
//! end and at a stop; it stops after the iteration in progress when a flag is raised or an
//! observer asks; a trainer loaded from the stop's checkpoint runs on to the same metrics as a run
//! that never stopped; observers are finished only by a run that reached its end.

use hippo_rl::checkpoint::Checkpoint;
use hippo_rl::config::HippoConfig;
use hippo_rl::envs::{PointReach, RewardType};
use hippo_rl::nn::{GaussianPolicy, ValueNet};
use hippo_rl::observe::{CsvObserver, Observer};
use hippo_rl::stats::IterationStats;
use hippo_rl::trainer::{Checkpointing, RunEnd, RunOptions, StopFlag, StopWhen, Trainer};
use hippo_rl::{GoalEnv, TrainError};
use rand::SeedableRng;
use std::collections::BTreeMap;
use std::path::PathBuf;
mod support;
use support::arithmetic_columns;

type T = Trainer<PointReach, GaussianPolicy, ValueNet>;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hippo-rl-test-loop-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn env() -> PointReach {
    PointReach::new(RewardType::Sparse)
}

fn models(seed: u64) -> (GaussianPolicy, ValueNet) {
    let spec = env().spec().clone();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let policy = GaussianPolicy::new(spec.obs_dim, spec.goal_dim, spec.action_dim(), &[16, 16], &mut rng);
    (policy, ValueNet::new(spec.obs_dim, spec.goal_dim, &[16, 16], &mut rng))
}

/// 6 iterations of 256 steps.
fn fresh() -> T {
    let cfg =
        HippoConfig { seed: 3, n_steps: 256, total_timesteps: 256 * 6, eval_episodes: 2, ..HippoConfig::default() };
    let (p, v) = models(3);
    Trainer::new(cfg.check().unwrap(), vec![env()], Some(env()), p, v).unwrap()
}

/// Counts what an observer is told.
#[derive(Default)]
struct Count {
    seen: Vec<usize>,
    finished: usize,
}

impl Observer for Count {
    fn observe(&mut self, s: &IterationStats) -> Result<(), TrainError> {
        self.seen.push(s.iteration);
        Ok(())
    }
    fn finish(&mut self, _: Option<&IterationStats>) -> Result<(), TrainError> {
        self.finished += 1;
        Ok(())
    }
}

fn checkpoint_iteration(path: &std::path::Path) -> (usize, String) {
    let ck = Checkpoint::read(path).unwrap();
    let t = Trainer::from_checkpoint(&ck, vec![env()], Some(env()), models(99).0, models(99).1).unwrap();
    (t.iteration(), ck.user_metadata()["timesteps"].clone())
}

#[test]
fn a_stopped_run_resumes_to_the_metrics_of_one_that_never_stopped() {
    let dir = scratch("resume");
    let (a, b, ck) = (dir.join("a.csv"), dir.join("b.csv"), dir.join("ck.safetensors"));
    let mut csv = CsvObserver::create(&a).unwrap();
    assert_eq!(fresh().run_to_end(&RunOptions::default(), &mut csv).unwrap(), RunEnd::Finished);
    drop(csv);

    // checkpoints every 2 iterations; an observer asks to stop after iteration 3
    let meta = BTreeMap::from([("who".to_string(), "test".to_string())]);
    let opts = RunOptions::default().checkpoint(Checkpointing::new(&ck, 2).with_metadata(meta));
    let mut t = fresh();
    let mut count = Count::default();
    let mut observers: Vec<Box<dyn Observer + '_>> = vec![
        Box::new(CsvObserver::create(&b).unwrap()),
        Box::new(StopWhen(|s: &IterationStats| s.iteration == 3)),
        Box::new(&mut count),
    ];
    let end = t.run_to_end(&opts, &mut observers).unwrap();
    drop(observers);
    assert_eq!(end, RunEnd::Stopped { iteration: 3, checkpoint: Some(ck.clone()) });
    assert_eq!((count.seen.as_slice(), count.finished), (&[1, 2, 3][..], 0), "a stopped run is not finished");
    assert_eq!(checkpoint_iteration(&ck), (3, (256 * 3).to_string()), "the stop's checkpoint, with its steps");
    assert_eq!(Checkpoint::read(&ck).unwrap().user_metadata()["who"], "test");

    // the loaded trainer runs on from iteration 4, to the same metrics
    let mut t = Trainer::load_checkpoint(&ck, vec![env()], Some(env()), models(99).0, models(99).1).unwrap();
    let (mut csv, history) = CsvObserver::resume(&b, 3).unwrap();
    assert_eq!(history.len(), 3);
    let mut count = Count::default();
    let mut observers: Vec<Box<dyn Observer + '_>> = vec![Box::new(&mut csv), Box::new(&mut count)];
    assert_eq!(t.run_to_end(&opts, &mut observers).unwrap(), RunEnd::Finished);
    drop(observers);
    assert_eq!((count.seen.as_slice(), count.finished), (&[4, 5, 6][..], 1));
    drop(csv);
    assert_eq!(arithmetic_columns(&a), arithmetic_columns(&b), "resumed metrics differ from the straight run");
    assert_eq!(checkpoint_iteration(&ck).0, 6, "a checkpoint at the end of the run");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_raised_flag_stops_after_the_iteration_in_progress() {
    let dir = scratch("flag");
    let ck = dir.join("ck.safetensors");
    let flag = StopFlag::new();
    let raiser = flag.clone();
    let opts = RunOptions::default().stop_on(flag.clone()).checkpoint(Checkpointing::new(&ck, 100));
    let mut t = fresh();
    // raised from "elsewhere" during iteration 2 (here: by an observer of iteration 2)
    let mut obs = hippo_rl::observe::FnObserver(move |s: &IterationStats| {
        if s.iteration == 2 {
            assert!(!raiser.request(), "the first request");
        }
    });
    let end = t.run_to_end(&opts, &mut obs).unwrap();
    assert_eq!(end, RunEnd::Stopped { iteration: 2, checkpoint: Some(ck.clone()) });
    assert!(flag.is_requested() && flag.request(), "clones share the flag");
    assert_eq!(checkpoint_iteration(&ck).0, 2, "checkpointed at the stop, though not a multiple of 100");
    // a flag still raised stops the next call after one iteration; without checkpoints, nothing is written
    std::fs::remove_file(&ck).unwrap();
    let end = t.run_to_end(&RunOptions::default().stop_on(flag), &mut ()).unwrap();
    assert_eq!(end, RunEnd::Stopped { iteration: 3, checkpoint: None });
    assert!(!ck.exists());
    // a stop asked in the last iteration is the end of the run
    let mut t = fresh();
    let end = t.run_to_end(&RunOptions::default(), &mut StopWhen(|s: &IterationStats| s.iteration == 6)).unwrap();
    assert_eq!((end, t.iteration()), (RunEnd::Finished, 6));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn checkpointing_every_zero_iterations_is_refused_before_any_work() {
    let mut t = fresh();
    let opts = RunOptions::default().checkpoint(Checkpointing::new(std::env::temp_dir().join("never"), 0));
    let e = t.run_to_end(&opts, &mut ()).unwrap_err();
    assert!(e.to_string().contains("every 0 iterations"), "{e}");
    assert_eq!(t.iteration(), 0);
}
