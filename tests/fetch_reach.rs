//! Fidelity of `FetchReach` against gymnasium-robotics' `FetchReach-v4` / `FetchReachDense-v4`
//! (the reference trajectories in `tests/fixtures/fetchreach-v4-reference.json`, recorded from
//! the Python env on MuJoCo 3.17.0), plus the env's contract: sharing, errors, `Send`.
//!
//! Needs the assets and libmujoco (`cargo xtask setup`); run with
//! `cargo test --features mujoco --test fetch_reach -- --nocapture` to see the error table.
#![cfg(feature = "mujoco")]

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Once, OnceLock};

use hippo_rl::env::{EpisodeStatus, GoalEnv, GoalObs};
use hippo_rl::envs::{FetchModel, FetchReach, FetchReachError, RewardType};
use mujoco_rs::prelude::{MjtObjBase, log_config, set_log_config};
use rand::{RngExt, SeedableRng};
use serde_json::Value;

/// Largest absolute difference allowed between the port and the fixture.
const TOL: f64 = 1e-6;

fn fixture() -> &'static Value {
    static FIXTURE: OnceLock<Value> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fetchreach-v4-reference.json");
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
        serde_json::from_str(&text).expect("fixture is valid JSON")
    })
}

/// Silences MuJoCo's default log handler for this test binary: the fault tests make MuJoCo
/// warn, and by default it prints the warning and appends it to `MUJOCO_LOG.TXT` in the
/// current folder (the repository root under `cargo test`). Every test that calls into MuJoCo
/// calls this first (through [`model`] or directly).
fn quiet_mujoco_log() {
    static QUIET: Once = Once::new();
    QUIET.call_once(|| {
        let config = log_config().with_logto_file(false).with_logto_console(false);
        // SAFETY: every test of this binary that calls into MuJoCo calls this function first,
        // and `Once` makes them wait until it has returned, so no other thread uses MuJoCo (or
        // reads the log configuration) while it is written.
        unsafe { set_log_config(config) };
    });
}

fn model() -> Arc<FetchModel> {
    quiet_mujoco_log();
    static MODEL: OnceLock<Arc<FetchModel>> = OnceLock::new();
    MODEL.get_or_init(|| FetchReach::load_default_model().unwrap_or_else(|e| panic!("{e}"))).clone()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().expect("an array").iter().map(|x| x.as_f64().expect("a number")).collect()
}

fn actions() -> Vec<Vec<f64>> {
    fixture()["actions"].as_array().unwrap().iter().map(floats).collect()
}

/// Max absolute error per field, over every episode and step.
#[derive(Default)]
struct Errors(BTreeMap<&'static str, f64>);

impl Errors {
    /// Records and checks `|ours - theirs|` element-wise. `-0.0 == 0.0` (a zero difference).
    fn check(&mut self, field: &'static str, ours: &[f64], theirs: &[f64], at: &str) {
        assert_eq!(ours.len(), theirs.len(), "{at}: {field} length");
        let err = ours.iter().zip(theirs).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        let max = self.0.entry(field).or_insert(0.0);
        *max = max.max(err);
        assert!(err <= TOL, "{at}: {field} differs by {err:e}\n ours   {ours:?}\n theirs {theirs:?}");
    }

    fn check_obs(&mut self, obs: &GoalObs, rec: &Value, at: &str) {
        self.check("observation", &obs.observation, &floats(&rec["observation"]), at);
        self.check("achieved_goal", &obs.achieved_goal, &floats(&rec["achieved_goal"]), at);
        self.check("desired_goal", &obs.desired_goal, &floats(&rec["desired_goal"]), at);
    }
}

fn reward_type(episode: &Value) -> RewardType {
    match episode["reward_type"].as_str().unwrap() {
        "sparse" => RewardType::Sparse,
        "dense" => RewardType::Dense,
        other => panic!("unknown reward_type {other}"),
    }
}

#[test]
fn matches_the_gymnasium_robotics_reference() {
    let fx = fixture();
    assert_eq!(fx["versions"]["mujoco"], "3.17.0");
    let actions = actions();
    assert_eq!(actions.len(), 50);
    let episodes = fx["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 6);
    let mut errors = Errors::default();
    let mut successes = 0;
    for episode in episodes {
        let name = format!("{} seed {}", episode["env_id"].as_str().unwrap(), episode["seed"]);
        let mut env = FetchReach::new(model(), reward_type(episode)).unwrap();

        // Construction-time setup.
        let at = format!("{name}, setup");
        errors.check("initial_time", &[env.initial_time()], &[episode["initial_time"].as_f64().unwrap()], &at);
        errors.check("initial_qpos", env.initial_qpos(), &floats(&episode["initial_qpos"]), &at);
        errors.check("initial_qvel", env.initial_qvel(), &floats(&episode["initial_qvel"]), &at);
        errors.check(
            "initial_gripper_xpos",
            &env.initial_gripper_xpos(),
            &floats(&episode["initial_gripper_xpos"]),
            &at,
        );
        // The goal is built from the stale (pre-forward) gripper position: the fixture's
        // goal minus its offset is our initial_gripper_xpos.
        let goal = floats(&episode["reset"]["desired_goal"]);
        let offset = floats(&episode["goal_offset"]);
        let base: Vec<f64> = goal.iter().zip(&offset).map(|(g, o)| g - o).collect();
        errors.check("initial_gripper_xpos", &env.initial_gripper_xpos(), &base, &at);

        // Reset with the recorded goal.
        let at = format!("{name}, reset");
        let obs = env.reset_with_goal(&goal).unwrap();
        errors.check_obs(&obs, &episode["reset"], &at);
        errors.check("qpos", env.qpos(), &floats(&episode["reset"]["qpos"]), &at);
        errors.check("qvel", env.qvel(), &floats(&episode["reset"]["qvel"]), &at);

        let steps = episode["steps"].as_array().unwrap();
        assert_eq!(steps.len(), 50);
        for (t, (rec, action)) in steps.iter().zip(&actions).enumerate() {
            let at = format!("{name}, step {t}");
            assert_eq!(rec["t"].as_u64(), Some(t as u64));
            let step = env.step(action).unwrap();
            errors.check_obs(&step.obs, rec, &at);
            errors.check("reward", &[step.reward], &[rec["reward"].as_f64().unwrap()], &at);
            let success = env.is_success(&step.obs.achieved_goal, &step.obs.desired_goal);
            assert_eq!(success, rec["is_success"].as_f64().unwrap() == 1.0, "{at}: is_success");
            successes += usize::from(success);
            assert_eq!(step.reward, env.reward(&step.obs.achieved_goal, &step.obs.desired_goal), "{at}: reward purity");
            assert!(!rec["terminated"].as_bool().unwrap());
            let expected =
                if rec["truncated"].as_bool().unwrap() { EpisodeStatus::Truncated } else { EpisodeStatus::Running };
            assert_eq!(step.status, expected, "{at}: status");
            assert_eq!(step.status == EpisodeStatus::Truncated, t == 49, "{at}: truncation only at step 50");
            errors.check("qpos", env.qpos(), &floats(&rec["qpos"]), &at);
            errors.check("qvel", env.qvel(), &floats(&rec["qvel"]), &at);
            errors.check("mocap_pos", &env.mocap_pos(), &floats(&rec["mocap_pos"]), &at);
            errors.check("mocap_quat", &env.mocap_quat(), &floats(&rec["mocap_quat"]), &at);
            errors.check("time", &[env.time()], &[rec["time"].as_f64().unwrap()], &at);
        }
        assert!(matches!(env.step(&actions[0]), Err(FetchReachError::EpisodeOver { steps: 50 })));
    }
    // The fixture has successful steps (sparse and dense seed 2), so success and the sparse
    // 0 reward are exercised, not only the -1 branch.
    assert!(successes >= 2, "only {successes} successful steps");
    eprintln!("max |port - gymnasium-robotics| per field over 6 episodes x 50 steps:");
    for (field, err) in &errors.0 {
        eprintln!("  {field:<22} {err:.3e}");
    }
}

#[test]
fn envs_are_send_sync_and_clone() {
    fn assert_traits<T: Send + Sync + Clone + std::fmt::Debug + 'static>() {}
    assert_traits::<FetchReach>();
    assert_traits::<FetchReachError>();
    fn assert_shared<T: Send + Sync + std::fmt::Debug + 'static>() {}
    assert_shared::<FetchModel>();
}

fn rollout(env: &mut FetchReach, goal: &[f64], actions: &[Vec<f64>]) -> Vec<(Vec<f64>, f64, EpisodeStatus)> {
    let mut out = vec![(env.reset_with_goal(goal).unwrap().observation, 0.0, EpisodeStatus::Running)];
    for a in actions {
        let s = env.step(a).unwrap();
        out.push((s.obs.observation, s.reward, s.status));
    }
    out
}

#[test]
fn envs_sharing_one_model_give_identical_trajectories() {
    let shared = model();
    let mut a = FetchReach::new(shared.clone(), RewardType::Dense).unwrap();
    let mut b = FetchReach::new(shared.clone(), RewardType::Dense).unwrap();
    assert!(Arc::ptr_eq(a.model(), b.model()));
    let goal = floats(&fixture()["episodes"][3]["reset"]["desired_goal"]);
    let actions = actions();
    // Interleave the two envs' steps: they must not influence each other through the model.
    let ta = rollout(&mut a, &goal, &actions[..10]);
    let tb = rollout(&mut b, &goal, &actions[..10]);
    let ta2 = rollout(&mut a, &goal, &actions[..10]);
    assert_eq!(ta, tb);
    // A reset restores the same state, so a replay is bit-identical.
    assert_eq!(ta, ta2);
    // On other threads too.
    let handles: Vec<_> = (0..2)
        .map(|_| {
            let (model, goal, actions) = (shared.clone(), goal.clone(), actions.clone());
            std::thread::spawn(move || {
                rollout(&mut FetchReach::new(model, RewardType::Dense).unwrap(), &goal, &actions[..10])
            })
        })
        .collect();
    for h in handles {
        assert_eq!(h.join().unwrap(), ta);
    }
}

#[test]
fn a_clone_continues_the_same_episode() {
    let mut env = FetchReach::new(model(), RewardType::Sparse).unwrap();
    let goal = floats(&fixture()["episodes"][0]["reset"]["desired_goal"]);
    let actions = actions();
    env.reset_with_goal(&goal).unwrap();
    for a in &actions[..5] {
        env.step(a).unwrap();
    }
    let mut twin = env.clone();
    for a in &actions[5..15] {
        assert_eq!(env.step(a).unwrap(), twin.step(a).unwrap());
    }
}

#[test]
fn reset_draws_a_goal_around_the_initial_gripper_position() {
    let mut env = FetchReach::new(model(), RewardType::Sparse).unwrap();
    let start = env.initial_gripper_xpos();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut goals = Vec::new();
    for _ in 0..20 {
        let obs = env.reset(&mut rng).unwrap();
        for (g, s) in obs.desired_goal.iter().zip(&start) {
            assert!((g - s).abs() <= FetchReach::TARGET_RANGE, "goal {g} too far from {s}");
        }
        assert_eq!(obs.desired_goal, env.goal().to_vec());
        goals.push(obs.desired_goal);
    }
    assert!(goals.windows(2).all(|w| w[0] != w[1]), "each reset draws a new goal");
    // Same seed, same goals.
    let mut again = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    assert_eq!(env.reset(&mut again).unwrap().desired_goal, goals[0]);
    // The physical start does not depend on the goal.
    let qpos = env.qpos().to_vec();
    env.reset_with_goal(&[1.3, 0.7, 0.5]).unwrap();
    assert_eq!(env.qpos(), qpos.as_slice());
    assert_eq!(env.spec().obs_dim, 10);
    assert_eq!(env.spec().goal_dim, 3);
    assert_eq!(env.spec().action_dim(), 4);
    assert_eq!(env.spec().max_episode_steps, 50);
}

#[test]
fn bad_actions_and_goals_are_errors() {
    let mut env = FetchReach::new(model(), RewardType::Sparse).unwrap();
    assert_eq!(env.step(&[0.0; 4]), Err(FetchReachError::NotReset));
    env.reset_with_goal(&[1.3, 0.7, 0.5]).unwrap();
    assert_eq!(env.step(&[0.0; 3]), Err(FetchReachError::ActionLength { expected: 4, got: 3 }));
    assert_eq!(env.step(&[0.0; 5]), Err(FetchReachError::ActionLength { expected: 4, got: 5 }));
    let err = env.step(&[0.0, f64::NAN, 0.0, 0.0]).unwrap_err();
    assert!(matches!(err, FetchReachError::NonFiniteAction { index: 1, .. }), "{err}");
    assert!(matches!(
        env.step(&[0.0, 0.0, 0.0, f64::INFINITY]),
        Err(FetchReachError::NonFiniteAction { index: 3, .. })
    ));
    // A rejected action leaves the episode untouched.
    assert_eq!(env.elapsed_steps(), 0);
    assert_eq!(env.reset_with_goal(&[1.0, 2.0]), Err(FetchReachError::GoalLength { expected: 3, got: 2 }));
    assert!(matches!(env.reset_with_goal(&[1.0, f64::NAN, 0.0]), Err(FetchReachError::NonFiniteGoal { index: 1, .. })));
    // Out-of-box actions are clipped, not rejected: 10 acts as 1.
    env.reset_with_goal(&[1.3, 0.7, 0.5]).unwrap();
    let big = env.step(&[10.0, -10.0, 10.0, 10.0]).unwrap();
    env.reset_with_goal(&[1.3, 0.7, 0.5]).unwrap();
    let unit = env.step(&[1.0, -1.0, 1.0, -1.0]).unwrap();
    assert_eq!(big, unit);
}

#[test]
fn a_missing_assets_folder_is_a_clear_error() {
    quiet_mujoco_log();
    let missing = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/no-such-fetch-assets");
    let err = FetchReach::load_model(&missing).unwrap_err();
    assert_eq!(err, FetchReachError::AssetsDirMissing { path: missing.clone() });
    let msg = err.to_string();
    assert!(msg.contains(&missing.display().to_string()), "{msg}");
    assert!(msg.contains("cargo xtask setup") && msg.contains("HIPPO_RL_FETCH_ASSETS"), "{msg}");

    // A folder without the model files names the first missing one.
    let empty = std::env::temp_dir().join(format!("hippo-rl-empty-assets-{}", std::process::id()));
    std::fs::create_dir_all(&empty).unwrap();
    let err = FetchReach::load_model(&empty).unwrap_err();
    std::fs::remove_dir_all(&empty).unwrap();
    assert_eq!(err, FetchReachError::AssetMissing { path: empty.join("fetch/reach.xml") });
    assert!(err.to_string().contains("cargo xtask setup"), "{err}");
}

#[test]
fn a_broken_model_reports_mujocos_message() {
    quiet_mujoco_log();
    // A copy of the assets whose reach.xml is not XML: the error carries MuJoCo's text.
    let assets = FetchReach::default_assets_dir().expect("assets configured");
    let dir = std::env::temp_dir().join(format!("hippo-rl-broken-assets-{}", std::process::id()));
    for sub in ["fetch", "stls/fetch", "textures"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    for f in ["shared.xml", "robot.xml"] {
        std::fs::copy(assets.join("fetch").join(f), dir.join("fetch").join(f)).unwrap();
    }
    std::fs::write(dir.join("fetch/reach.xml"), "<mujoco><worldbody><body></mujoco>").unwrap();
    let err = FetchReach::load_model(&dir).unwrap_err();
    std::fs::remove_dir_all(&dir).unwrap();
    match &err {
        FetchReachError::ModelLoad { path, message } => {
            assert_eq!(path, &dir.join("fetch/reach.xml"));
            assert!(!message.is_empty());
        }
        other => panic!("expected ModelLoad, got {other:?}"),
    }
}

/// The dof (qvel) and qpos addresses of a joint.
fn joint(name: &str) -> (usize, usize) {
    let model = model();
    let mj = model.mj_model();
    let j = mj.name_to_id(MjtObjBase::mjOBJ_JOINT, name).unwrap_or_else(|| panic!("no joint {name}"));
    (mj.jnt_qposadr()[j] as usize, mj.jnt_dofadr()[j] as usize)
}

fn warning_counts(env: &FetchReach) -> Vec<i32> {
    env.mj_data().warning().iter().map(|w| w.number).collect()
}

/// Where a fault is injected before a step.
#[derive(Debug, Clone, Copy)]
enum Inject {
    Qvel(&'static str, f64),
    Qpos(&'static str, f64),
    /// A NaN in the gripper body's pose, from which the step sets the mocap target.
    GripperXpos,
}

#[test]
fn a_simulation_fault_is_an_error_and_reset_recovers() {
    let log = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("MUJOCO_LOG.TXT");
    let log_existed = log.exists();
    let goal = floats(&fixture()["episodes"][0]["reset"]["desired_goal"]);
    let actions = actions();
    let gripper = model().mj_model().name_to_id(MjtObjBase::mjOBJ_BODY, "robot0:gripper_link").unwrap();
    // The fresh env every recovered env must match bit for bit.
    let mut fresh = FetchReach::new(model(), RewardType::Dense).unwrap();
    let reference = rollout(&mut fresh, &goal, &actions[..10]);
    let reference_qpos = fresh.qpos().to_vec();
    let cases = [
        (Inject::Qvel("robot0:shoulder_lift_joint", 1e30), 4, "BADQVEL"),
        (Inject::Qvel("robot0:elbow_flex_joint", f64::NAN), 1, "BADQVEL"),
        (Inject::Qpos("robot0:wrist_flex_joint", f64::INFINITY), 7, "BADQPOS"),
        // Finite and below MuJoCo's 1e10 bound, but the acceleration it causes is not.
        (Inject::Qvel("robot0:shoulder_lift_joint", 1e6), 2, "BADQACC"),
        (Inject::GripperXpos, 3, "BADQACC"),
    ];
    for (inject, at, expected) in cases {
        let mut env = FetchReach::new(model(), RewardType::Dense).unwrap();
        env.reset_with_goal(&goal).unwrap();
        for a in &actions[..at - 1] {
            env.step(a).unwrap();
        }
        assert!(warning_counts(&env).iter().all(|&n| n == 0), "{inject:?}: warnings before the fault");
        let data = env.mj_data_mut();
        match inject {
            Inject::Qvel(name, v) => data.qvel_mut()[joint(name).1] = v,
            Inject::Qpos(name, v) => data.qpos_mut()[joint(name).0] = v,
            Inject::GripperXpos => data.xpos_mut()[gripper][0] = f64::NAN,
        }
        let time_before = env.time();
        let err = env.step(&actions[at - 1]).unwrap_err();
        match &err {
            FetchReachError::Simulation { warning, step, time } => {
                assert!(warning.starts_with(expected), "{inject:?}: {warning}");
                assert_eq!(*step, at, "{inject:?}: step number");
                // Every injected fault is caught in the step's first substep.
                assert_eq!(*time, time_before, "{inject:?}: time");
            }
            other => panic!("{inject:?}: expected Simulation, got {other:?}"),
        }
        let msg = err.to_string();
        for part in [expected, "reset", "env_faults", &format!("step {at}")] {
            assert!(msg.contains(part), "{inject:?}: message lacks {part:?}: {msg}");
        }
        assert_eq!(env.elapsed_steps(), at);
        // MuJoCo saw it and reset its data (time 0); the env does not go on from there.
        assert!(warning_counts(&env).iter().any(|&n| n > 0), "{inject:?}: MuJoCo's counter");
        assert_eq!(env.step(&actions[0]), Err(FetchReachError::EpisodeOver { steps: at }), "{inject:?}");
        // A reset clears the counters and restores the start state exactly.
        let obs = env.reset_with_goal(&goal).unwrap();
        assert!(warning_counts(&env).iter().all(|&n| n == 0), "{inject:?}: warnings after reset");
        assert_eq!(obs.observation, reference[0].0, "{inject:?}: reset observation");
        let mut replay = vec![(obs.observation, 0.0, EpisodeStatus::Running)];
        for a in &actions[..10] {
            let s = env.step(a).unwrap();
            replay.push((s.obs.observation, s.reward, s.status));
        }
        assert_eq!(replay, reference, "{inject:?}: trajectory after reset");
        assert_eq!(env.qpos(), reference_qpos.as_slice(), "{inject:?}: qpos after reset");
    }
    // GoalEnv::reset recovers too, and draws the same goal as a fresh env from the same rng.
    let mut env = FetchReach::new(model(), RewardType::Sparse).unwrap();
    env.reset_with_goal(&goal).unwrap();
    env.mj_data_mut().qvel_mut()[joint("robot0:shoulder_pan_joint").1] = f64::NEG_INFINITY;
    assert!(matches!(env.step(&actions[0]), Err(FetchReachError::Simulation { step: 1, .. })));
    let mut fresh = FetchReach::new(model(), RewardType::Sparse).unwrap();
    let (mut r1, mut r2) = (rand_chacha::ChaCha8Rng::seed_from_u64(3), rand_chacha::ChaCha8Rng::seed_from_u64(3));
    assert_eq!(env.reset(&mut r1).unwrap(), fresh.reset(&mut r2).unwrap());
    assert_eq!(env.step(&actions[0]).unwrap(), fresh.step(&actions[0]).unwrap());
    assert_eq!(env.qpos(), fresh.qpos());
    assert_eq!(env.qvel(), fresh.qvel());
    // MuJoCo's default handler would have written its warnings to MUJOCO_LOG.TXT in the
    // repository; `quiet_mujoco_log` turns that off.
    if !log_existed {
        let written = log.exists();
        if written {
            std::fs::remove_file(&log).unwrap();
        }
        assert!(!written, "the fault tests wrote {}", log.display());
    }
}

#[test]
fn random_episodes_raise_no_fault() {
    let mut env = FetchReach::new(model(), RewardType::Sparse).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for episode in 0..4 {
        env.reset(&mut rng).unwrap();
        for t in 0..FetchReach::MAX_EPISODE_STEPS {
            // Uniform in [-1, 1], and in the last two episodes bang-bang at the box corners.
            let action: Vec<f64> = (0..4)
                .map(|_| {
                    let u: f64 = rng.random_range(-1.0..=1.0);
                    if episode < 2 { u } else { u.signum() }
                })
                .collect();
            let step = env.step(&action).unwrap_or_else(|e| panic!("episode {episode}, step {t}: {e}"));
            assert_eq!(warning_counts(&env), vec![0; 7], "episode {episode}, step {t}");
            assert!(env.qpos().iter().chain(env.qvel()).chain(&step.obs.observation).all(|x| x.is_finite()));
            assert_eq!(step.status == EpisodeStatus::Truncated, t == FetchReach::MAX_EPISODE_STEPS - 1);
        }
        assert_eq!(env.elapsed_steps(), FetchReach::MAX_EPISODE_STEPS);
    }
}
