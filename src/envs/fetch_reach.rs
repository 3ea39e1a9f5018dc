//! [`FetchReach`]: gymnasium-robotics' `FetchReach-v4` / `FetchReachDense-v4`, ported to MuJoCo
//! 3.17 through `mujoco-rs` (crate feature `mujoco`).
//!
//! The port follows `gymnasium_robotics` 1.4.2 (`envs/fetch/fetch_env.py`, `robot_env.py`,
//! `utils/mujoco_utils.py`) call by call, so that a trajectory matches the Python env to
//! floating-point noise for the same goal and actions (see `tests/fetch_reach.rs`).

use std::ffi::OsString;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mujoco_rs::mujoco_c;
use mujoco_rs::prelude::{MjData, MjModel, MjModelError, MjtEq, MjtObjBase, MjtWarning};
use rand::{Rng, RngExt};

use super::RewardType;
use crate::env::{ActionSpace, EnvSpec, EpisodeStatus, GoalEnv, GoalObs, Step};

/// Length of the observation: grip position (3), finger positions (2), grip velocity (3),
/// finger velocities (2).
const OBS_DIM: usize = 10;
/// Length of the achieved and desired goals.
const GOAL_DIM: usize = 3;
/// Length of an action: the mocap displacement (3) and the gripper command (ignored).
const ACTION_DIM: usize = 4;
/// Construction-time settle: `SETTLE_CALLS` calls of `mj_step(nstep = N_SUBSTEPS)`.
const SETTLE_CALLS: usize = 10;
/// Base joints and their start positions (`reach.py`, `initial_qpos`).
const INITIAL_BASE_QPOS: [(&str, f64); 3] =
    [("robot0:slide0", 0.4049), ("robot0:slide1", 0.48), ("robot0:slide2", 0.0)];
/// `gripper_extra_height` of FetchReach.
const GRIPPER_EXTRA_HEIGHT: f64 = 0.2;
/// Offset from the grip site to the mocap target set at construction (`_env_setup`).
const GRIPPER_SETUP_OFFSET: [f64; 3] = [-0.498, 0.005, -0.431 + GRIPPER_EXTRA_HEIGHT];
/// The fixed rotation command, added (unnormalised) to the gripper quaternion each step.
const ROT_CTRL: [f64; 4] = [1.0, 0.0, 1.0, 0.0];
/// The weld relpose written by `reset_mocap_welds` into `eq_data[0..7]`.
const RESET_WELD_EQ_DATA: [f64; 7] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
/// The files that must be present under the assets folder (relative paths).
const REQUIRED_ASSETS: [&str; 5] = ["fetch/reach.xml", "fetch/shared.xml", "fetch/robot.xml", "stls/fetch", "textures"];
/// Names in the Fetch model.
const GRIP_SITE: &str = "robot0:grip";
const GRIPPER_BODY: &str = "robot0:gripper_link";
const MOCAP_BODY: &str = "robot0:mocap";
const R_FINGER_JOINT: &str = "robot0:r_gripper_finger_joint";
const L_FINGER_JOINT: &str = "robot0:l_gripper_finger_joint";
/// Number of MuJoCo warning kinds (`mjNWARNING`, 7 in MuJoCo 3.17).
const N_WARNINGS: usize = MjtWarning::mjNWARNING as usize;
/// Readable names of MuJoCo's warnings, indexed by `mjtWarning` (after `mju_warningText`).
const WARNING_NAMES: [&str; N_WARNINGS] = [
    "INERTIA: inertia matrix too close to singular",
    "CONTACTFULL: too many contacts for the arena memory",
    "CNSTRFULL: not enough arena memory for the constraint solver",
    "BADQPOS: NaN, Inf or huge value in qpos",
    "BADQVEL: NaN, Inf or huge value in qvel",
    "BADQACC: NaN, Inf or huge value in qacc",
    "BADCTRL: NaN, Inf or huge value in ctrl",
];
/// The order in which warnings are reported when several are raised in one substep: the state
/// faults (after which MuJoCo resets the data) first.
const WARNING_PRIORITY: [MjtWarning; N_WARNINGS] = [
    MjtWarning::mjWARN_BADQACC,
    MjtWarning::mjWARN_BADQPOS,
    MjtWarning::mjWARN_BADQVEL,
    MjtWarning::mjWARN_BADCTRL,
    MjtWarning::mjWARN_CNSTRFULL,
    MjtWarning::mjWARN_CONTACTFULL,
    MjtWarning::mjWARN_INERTIA,
];
/// The faults found by the scan after a step, when MuJoCo raised no warning.
const NONFINITE_QPOS: &str = "non-finite value in qpos after the step";
const NONFINITE_QVEL: &str = "non-finite value in qvel after the step";
const NONFINITE_OBS: &str = "non-finite value in the observation after the step";
/// How to fix a missing asset, repeated in every asset error.
const ASSETS_HINT: &str = "run `cargo xtask setup` or set HIPPO_RL_FETCH_ASSETS to the folder holding \
                           fetch/reach.xml, stls/ and textures/";

/// Errors of [`FetchReach`] and [`FetchModel`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FetchReachError {
    /// Neither the runtime nor the build-time `HIPPO_RL_FETCH_ASSETS` is set, so
    /// [`FetchReach::load_default_model`] does not know where the assets are.
    #[error("FetchReach: no assets folder configured; {hint}", hint = ASSETS_HINT)]
    AssetsNotConfigured,
    /// The assets folder does not exist (or is not a folder).
    #[error("FetchReach: assets folder `{}` not found; {hint}", path.display(), hint = ASSETS_HINT)]
    AssetsDirMissing {
        /// The folder looked for.
        path: PathBuf,
    },
    /// A file or folder the model needs is missing from the assets folder.
    #[error("FetchReach: asset `{}` not found; {hint}", path.display(), hint = ASSETS_HINT)]
    AssetMissing {
        /// The missing file or folder.
        path: PathBuf,
    },
    /// The assets path cannot be handed to MuJoCo (it is not UTF-8 or holds a NUL byte).
    #[error("FetchReach: assets path `{}` is not valid UTF-8 without NUL bytes; move the assets or set \
             HIPPO_RL_FETCH_ASSETS to a plain path", path.display())]
    InvalidAssetsPath {
        /// The offending path.
        path: PathBuf,
    },
    /// The MuJoCo library found at run time is not the version `mujoco-rs` was built for.
    #[error(
        "FetchReach: the loaded libmujoco is version {linked}, but mujoco-rs expects {expected}; \
             make the dynamic loader find MuJoCo 3.17.0 (`cargo xtask setup` installs it)"
    )]
    MujocoVersion {
        /// `mj_version()` of the loaded library (e.g. 3017000 for 3.17.0).
        linked: i32,
        /// The version the bindings were generated for.
        expected: u32,
    },
    /// MuJoCo could not load or compile the model; `message` is MuJoCo's own error text.
    #[error("FetchReach: MuJoCo could not load `{}`: {message} (if an asset is missing, {hint})",
            path.display(), hint = ASSETS_HINT)]
    ModelLoad {
        /// The XML file loaded.
        path: PathBuf,
        /// MuJoCo's error message.
        message: String,
    },
    /// The model loaded but lacks something FetchReach relies on (a named site, body or joint,
    /// the mocap weld).
    #[error("FetchReach: the model is not the Fetch reach model: {detail}")]
    ModelStructure {
        /// What is missing or unexpected.
        detail: String,
    },
    /// MuJoCo could not allocate the simulation data.
    #[error("FetchReach: MuJoCo could not allocate mjData (out of memory?)")]
    DataAllocation,
    /// The action slice does not have 4 components.
    #[error("FetchReach: action has length {got}, expected {expected} (dx, dy, dz, gripper)")]
    ActionLength {
        /// The expected length (4).
        expected: usize,
        /// The length passed.
        got: usize,
    },
    /// An action component is NaN or infinite.
    #[error("FetchReach: action component {index} is not finite ({value})")]
    NonFiniteAction {
        /// Index of the first offending component.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// The goal passed to [`FetchReach::reset_with_goal`] does not have 3 components.
    #[error("FetchReach: goal has length {got}, expected {expected}")]
    GoalLength {
        /// The expected length (3).
        expected: usize,
        /// The length passed.
        got: usize,
    },
    /// The goal passed to [`FetchReach::reset_with_goal`] has a NaN or infinite component.
    #[error("FetchReach: goal component {index} is not finite ({value})")]
    NonFiniteGoal {
        /// Index of the first offending component.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// `step` was called before the first `reset`.
    #[error("FetchReach: step called before reset; call reset (or reset_with_goal) first")]
    NotReset,
    /// `step` was called after the episode had ended (call `reset`).
    #[error("FetchReach: step called after the episode ended at step {steps}; call reset")]
    EpisodeOver {
        /// Length of the finished episode.
        steps: usize,
    },
    /// The simulation faulted during a `step`: MuJoCo raised a warning in one of its substeps
    /// (its `mjData.warning[i].number` changed), or the state or observation holds a NaN or
    /// an infinity afterwards. The episode is over: the next call must be `reset`.
    ///
    /// On `BADQPOS`, `BADQVEL` and `BADQACC` (a NaN, infinite or larger than 1e10 value in
    /// the state) MuJoCo has already reset `mjData` to the model's defaults (time 0, `qpos0`),
    /// so [`FetchReach::mj_data`] shows that reset state, not the faulty one.
    #[error(
        "FetchReach: the simulation faulted at step {step} of the episode (simulation time {time} s): \
         {warning}. The episode is over; call reset. The simulation became unstable (or ran out of \
         memory): lower the action scale or check the model (timestep, solver, joint limits), or set \
         the trainer's `env_faults` to `Reset` to reset this env and continue"
    )]
    Simulation {
        /// What went wrong: MuJoCo's warning name and meaning, e.g. `"BADQACC: NaN, Inf or huge
        /// value in qacc"`, or the non-finite value the scan after the step found, e.g.
        /// `"non-finite value in qvel after the step"`.
        warning: &'static str,
        /// The failing env step, counted from 1 since the last reset (it is
        /// [`elapsed_steps`](FetchReach::elapsed_steps) after the error, and the `steps` of the
        /// [`EpisodeOver`](Self::EpisodeOver) that a further `step` returns).
        step: usize,
        /// Simulation time in seconds at the start of the MuJoCo substep that raised the warning,
        /// or at the end of the step for a fault found by the scan. (After a `BAD*` warning
        /// MuJoCo resets the data's own time to 0; this is the time before that.)
        time: f64,
    },
}

/// Ids resolved once when the model is loaded, so no step looks a name up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct ModelIds {
    /// `robot0:grip` (the end-effector site, the achieved goal).
    grip_site: usize,
    /// The body welded to the mocap body (`robot0:gripper_link`).
    gripper_body: usize,
    /// Index of the mocap body in `mocap_pos` / `mocap_quat`.
    mocap: usize,
    /// qpos addresses of the three base slide joints.
    base_qpos: [usize; 3],
    /// qpos addresses of the fingers, in joint order (right, left) as in the observation.
    finger_qpos: [usize; 2],
    /// dof addresses of the fingers, in the same order.
    finger_dof: [usize; 2],
    /// `nq` and `nv`.
    nq: usize,
    nv: usize,
}

/// The compiled Fetch reach model (MuJoCo `mjModel`), loaded once and shared by any number of
/// [`FetchReach`] envs through an [`Arc`].
///
/// Built by [`FetchReach::load_model`] or [`FetchReach::load_default_model`]. Loading applies
/// the one change gymnasium-robotics makes to the *model* (`reset_mocap_welds` in
/// `_env_setup`: the mocap weld's anchor and relative pose are zeroed, so the weld pulls the
/// gripper onto the mocap pose). The change is the same for every env, so it is made once here
/// and the model is read-only afterwards; each env owns only its `mjData`.
pub struct FetchModel {
    mj: Arc<MjModel>,
    ids: ModelIds,
    xml_path: PathBuf,
}

impl fmt::Debug for FetchModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FetchModel").field("xml_path", &self.xml_path).field("ids", &self.ids).finish()
    }
}

impl FetchModel {
    /// The MuJoCo model (read-only: it is shared), e.g. to build an `MjData` of one's own.
    pub fn mj_model(&self) -> &Arc<MjModel> {
        &self.mj
    }

    /// The XML file the model was loaded from.
    pub fn xml_path(&self) -> &Path {
        &self.xml_path
    }

    fn load(assets_dir: &Path) -> Result<Self, FetchReachError> {
        if !assets_dir.is_dir() {
            return Err(FetchReachError::AssetsDirMissing { path: assets_dir.to_path_buf() });
        }
        for rel in REQUIRED_ASSETS {
            let path = assets_dir.join(rel);
            if !path.exists() {
                return Err(FetchReachError::AssetMissing { path });
            }
        }
        let xml_path = assets_dir.join(REQUIRED_ASSETS[0]);
        // `MjModel::from_xml` panics on a NUL byte; refuse such a path here instead.
        match xml_path.to_str() {
            Some(s) if !s.contains('\0') => {}
            _ => return Err(FetchReachError::InvalidAssetsPath { path: assets_dir.to_path_buf() }),
        }
        // `MjModel::from_xml` panics on a version mismatch; report it as an error instead.
        // SAFETY: `mj_version` is a pure query of the loaded library, with no preconditions.
        let linked = unsafe { mujoco_c::mj_version() };
        if u32::try_from(linked).ok() != Some(mujoco_c::mjVERSION_HEADER) {
            return Err(FetchReachError::MujocoVersion { linked, expected: mujoco_c::mjVERSION_HEADER });
        }
        let mut mj = MjModel::from_xml(&xml_path).map_err(|e| FetchReachError::ModelLoad {
            path: xml_path.clone(),
            message: match e {
                MjModelError::LoadFailed(m) => m,
                other => other.to_string(),
            },
        })?;
        let ids = resolve_ids(&mj)?;
        reset_mocap_welds(&mut mj);
        Ok(FetchModel { mj: Arc::new(mj), ids, xml_path })
    }
}

fn structure_error(detail: impl Into<String>) -> FetchReachError {
    FetchReachError::ModelStructure { detail: detail.into() }
}

fn id_of(mj: &MjModel, kind: MjtObjBase, what: &str, name: &str) -> Result<usize, FetchReachError> {
    mj.name_to_id(kind, name).ok_or_else(|| structure_error(format!("no {what} named `{name}`")))
}

/// qpos and dof address of a 1-dof (slide or hinge) joint.
fn joint_addr(mj: &MjModel, name: &str) -> Result<(usize, usize), FetchReachError> {
    let j = id_of(mj, MjtObjBase::mjOBJ_JOINT, "joint", name)?;
    let (q, v) = (mj.jnt_qposadr()[j], mj.jnt_dofadr()[j]);
    let (nq, nv) = (mj.ffi().nq, mj.ffi().nv);
    if q < 0 || v < 0 || i64::from(q) >= nq || i64::from(v) >= nv {
        return Err(structure_error(format!("joint `{name}` has no qpos/dof address")));
    }
    Ok((q as usize, v as usize))
}

fn resolve_ids(mj: &MjModel) -> Result<ModelIds, FetchReachError> {
    let grip_site = id_of(mj, MjtObjBase::mjOBJ_SITE, "site", GRIP_SITE)?;
    let mocap_body = id_of(mj, MjtObjBase::mjOBJ_BODY, "body", MOCAP_BODY)?;
    let gripper_link = id_of(mj, MjtObjBase::mjOBJ_BODY, "body", GRIPPER_BODY)?;
    // `reset_mocap2body_xpos`: the weld between a mocap body and another body decides which
    // body's pose the mocap target starts from at each step.
    let mocapid = mj.body_mocapid();
    let welds = mj.eq_type().iter().zip(mj.eq_obj1id()).zip(mj.eq_obj2id());
    let mut weld = None;
    for ((&ty, &o1), &o2) in welds {
        if ty != MjtEq::mjEQ_WELD {
            continue;
        }
        let (o1, o2) = (o1 as usize, o2 as usize);
        let (mocap, body) = if mocapid[o1] != -1 { (mocapid[o1], o2) } else { (mocapid[o2], o1) };
        if mocap != -1 && (o1 == mocap_body || o2 == mocap_body) {
            weld = Some((mocap as usize, body));
            break;
        }
    }
    let (mocap, gripper_body) =
        weld.ok_or_else(|| structure_error(format!("no weld between `{MOCAP_BODY}` and a body")))?;
    if gripper_body != gripper_link {
        return Err(structure_error(format!("the mocap weld does not hold `{GRIPPER_BODY}`")));
    }
    let mut base_qpos = [0; 3];
    for (slot, (name, _)) in base_qpos.iter_mut().zip(INITIAL_BASE_QPOS) {
        *slot = joint_addr(mj, name)?.0;
    }
    let (r_q, r_v) = joint_addr(mj, R_FINGER_JOINT)?;
    let (l_q, l_v) = joint_addr(mj, L_FINGER_JOINT)?;
    Ok(ModelIds {
        grip_site,
        gripper_body,
        mocap,
        base_qpos,
        finger_qpos: [r_q, l_q],
        finger_dof: [r_v, l_v],
        nq: mj.ffi().nq as usize,
        nv: mj.ffi().nv as usize,
    })
}

/// `reset_mocap_welds` (mujoco_utils.py): zero the anchor and relative pose of every weld.
fn reset_mocap_welds(mj: &mut MjModel) {
    if mj.ffi().nmocap == 0 {
        return;
    }
    let weld: Vec<bool> = mj.eq_type().iter().map(|&t| t == MjtEq::mjEQ_WELD).collect();
    // SAFETY: only the numeric weld parameters (anchor, relpose) change; no size or address
    // table is touched, and the model is not shared yet (it is wrapped in an Arc afterwards).
    let eq_data = unsafe { mj.eq_data_mut() };
    for (data, _) in eq_data.iter_mut().zip(weld).filter(|(_, w)| *w) {
        data[..RESET_WELD_EQ_DATA.len()].copy_from_slice(&RESET_WELD_EQ_DATA);
    }
}

/// gymnasium-robotics' `FetchReach-v4` (sparse) and `FetchReachDense-v4` (dense) on MuJoCo 3.17.
///
/// # Task
///
/// A Fetch arm stands before a table; a mocap body welded to the gripper drives the
/// end-effector (`robot0:grip`). The desired goal is a point within 15 cm (per axis) of the
/// gripper's start position; the achieved goal is the grip position.
///
/// - action (4): a box `[-1, 1]^4`, clipped again here. The first three components move the
///   mocap target by `0.05 * a` from the gripper body's current pose (at most 5 cm per step);
///   the fourth (gripper) is ignored, the fingers are blocked (`block_gripper`). As in
///   gymnasium, whose action space is `float32`, the components are rounded to `f32` and
///   clipped and scaled in `f32`.
/// - each step runs 20 MuJoCo substeps of 2 ms (`dt` = 0.04 s), then sets the finger joints to 0
///   and recomputes the kinematics (gymnasium-robotics' step callback).
/// - observation (10): `[grip_pos (3), finger qpos (2, right then left), grip_velp (3),
///   finger qvel * dt (2)]`, with `grip_velp = jacp(grip) @ qvel * dt`.
/// - reward (`d = ||achieved - desired||_2`): sparse `-1.0` if `d > 0.05` else `0.0` (Python
///   returns `-0.0`; they compare equal), dense `-d`. Success: `d < 0.05`.
/// - episodes are truncated at 50 steps ([`EpisodeStatus::Truncated`] at step 50), never
///   terminated. Stepping after that, or before the first reset, is an error.
///
/// # Fidelity
///
/// Every call gymnasium-robotics 1.4.2 makes is reproduced in order: the construction-time
/// setup (base joints placed, two `mj_forward`s, mocap placed, 200 settling substeps,
/// `initial_gripper_xpos` read right after `mj_step` without a forward), the reset
/// (`mj_resetData`, restoring time, qpos and qvel, `mj_forward`), the mocap control (gripper
/// *body* pose plus the displacement, the quaternion sum left unnormalised) and the observation.
/// For the same goal and (float32) actions a trajectory matches the Python env to rounding
/// (observations within 1e-15 over 50 steps; see `tests/fetch_reach.rs` and its fixture). Only the goal draw differs: [`GoalEnv::reset`]
/// draws `uniform(-0.15, 0.15)` three times from the rng passed in, so the goals are not
/// numpy's; use [`reset_with_goal`](Self::reset_with_goal) to replay a given goal.
///
/// # Faults
///
/// When the state becomes NaN, infinite or larger than 1e10, MuJoCo raises a warning
/// (`BADQPOS`, `BADQVEL`, `BADQACC`), silently resets `mjData` to the model's defaults and
/// goes on. A step that went on from there would return a plausible observation of a
/// different state. [`GoalEnv::step`] instead compares MuJoCo's warning counters
/// (`mjData.warning[i].number`) after each substep with those before the step, and then scans
/// qpos, qvel and the observation for a NaN or an infinity. Either fault is returned as
/// [`FetchReachError::Simulation`] (naming the warning, the episode step and the simulation
/// time) and ends the episode: the next step is [`FetchReachError::EpisodeOver`] until a reset,
/// which also zeroes the counters (`mj_resetData`) and restores the start state exactly. The
/// trainer's `env_faults = Reset` recovers from such an error by resetting the env. MuJoCo's
/// own warning message still goes to its log handler, which by default prints it and appends
/// it to `MUJOCO_LOG.TXT` in the current folder. This crate does not change that global
/// handler: configure it with `mujoco_rs::prelude::set_log_config` (or `set_log_handler`).
///
/// # Sharing and threads
///
/// The model is loaded once ([`load_model`](Self::load_model)) and shared; each env owns its
/// `mjData`, so envs are `Send` and `Sync` and can be stepped on different threads. `Clone`
/// copies the `mjData` (the whole simulation state) and shares the model.
///
/// # Speed
///
/// Ids are resolved once; a step does 20 `mj_step`s, one `mj_forward`, one `mj_jacSite` into
/// a buffer owned by the env, and allocates only the three vectors of the returned [`Step`].
/// The fault checks add seven integer compares per substep and a scan of 40 numbers per step.
///
/// # Example
///
/// ```no_run
/// use hippo_rl::env::{EpisodeStatus, GoalEnv};
/// use hippo_rl::envs::{FetchReach, RewardType};
///
/// // Load once, share between envs (assets from HIPPO_RL_FETCH_ASSETS; `cargo xtask setup`).
/// let model = FetchReach::load_default_model()?;
/// let mut env = FetchReach::new(model.clone(), RewardType::Sparse)?;
/// let start = env.initial_gripper_xpos();
/// env.reset_with_goal(&[start[0] + 0.1, start[1], start[2]])?;
/// let step = env.step(&[1.0, 0.0, 0.0, 0.0])?;
/// assert_eq!(step.status, EpisodeStatus::Running);
/// assert_eq!(step.reward, env.reward(&step.obs.achieved_goal, &step.obs.desired_goal));
/// # Ok::<(), hippo_rl::envs::FetchReachError>(())
/// ```
pub struct FetchReach {
    model: Arc<FetchModel>,
    data: MjData<Arc<MjModel>>,
    spec: EnvSpec,
    reward_type: RewardType,
    /// `n_substeps * timestep`, the env's time step.
    dt: f64,
    initial_time: f64,
    initial_qpos: Box<[f64]>,
    initial_qvel: Box<[f64]>,
    initial_gripper_xpos: [f64; 3],
    goal: [f64; GOAL_DIM],
    /// Scratch for the grip site's translational Jacobian (3 x nv, row-major).
    jacp: Box<[f64]>,
    elapsed: usize,
    /// `None` before the first reset; `Some(true)` once the episode has ended.
    done: Option<bool>,
}

impl Clone for FetchReach {
    fn clone(&self) -> Self {
        FetchReach {
            model: Arc::clone(&self.model),
            // mj_copyData: the full state, warmstart included, so the clone steps identically.
            data: self.data.clone(),
            spec: self.spec.clone(),
            reward_type: self.reward_type,
            dt: self.dt,
            initial_time: self.initial_time,
            initial_qpos: self.initial_qpos.clone(),
            initial_qvel: self.initial_qvel.clone(),
            initial_gripper_xpos: self.initial_gripper_xpos,
            goal: self.goal,
            jacp: self.jacp.clone(),
            elapsed: self.elapsed,
            done: self.done,
        }
    }
}

impl fmt::Debug for FetchReach {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FetchReach")
            .field("reward_type", &self.reward_type)
            .field("goal", &self.goal)
            .field("elapsed", &self.elapsed)
            .field("done", &self.done)
            .field("time", &self.data.time())
            .field("model", &self.model)
            .finish_non_exhaustive()
    }
}

impl FetchReach {
    /// Distance below which the goal counts as reached (`distance_threshold`).
    pub const DISTANCE_THRESHOLD: f64 = 0.05;
    /// Episode length (the `TimeLimit` of the registration).
    pub const MAX_EPISODE_STEPS: usize = 50;
    /// MuJoCo substeps per env step (`n_substeps`).
    pub const N_SUBSTEPS: usize = 20;
    /// Scale from an action in `[-1, 1]` to a mocap displacement in metres.
    pub const ACTION_SCALE: f64 = 0.05;
    /// Half-width of the goal cube around the gripper's start (`target_range`).
    pub const TARGET_RANGE: f64 = 0.15;
    /// The environment variable naming the assets folder (the folder holding `fetch/reach.xml`).
    pub const ASSETS_ENV_VAR: &'static str = "HIPPO_RL_FETCH_ASSETS";

    /// Loads the Fetch reach model from an assets folder laid out as gymnasium-robotics'
    /// `envs/assets` (`fetch/reach.xml`, `fetch/shared.xml`, `fetch/robot.xml`, `stls/fetch/`,
    /// `textures/`), ready to be shared by [`new`](Self::new).
    ///
    /// # Errors
    /// [`FetchReachError::AssetsDirMissing`] / [`FetchReachError::AssetMissing`] naming the
    /// missing path, [`FetchReachError::ModelLoad`] with MuJoCo's message,
    /// [`FetchReachError::MujocoVersion`] if the loaded libmujoco is not 3.17.0.
    pub fn load_model(assets_dir: impl AsRef<Path>) -> Result<Arc<FetchModel>, FetchReachError> {
        FetchModel::load(assets_dir.as_ref()).map(Arc::new)
    }

    /// The default assets folder: the runtime environment variable `HIPPO_RL_FETCH_ASSETS`
    /// if set, else its value at build time (set by this repository's `.cargo/config.toml`),
    /// else `None`.
    pub fn default_assets_dir() -> Option<PathBuf> {
        std::env::var_os(Self::ASSETS_ENV_VAR)
            .filter(|v| !v.is_empty())
            .or_else(|| option_env!("HIPPO_RL_FETCH_ASSETS").map(OsString::from))
            .map(PathBuf::from)
    }

    /// [`load_model`](Self::load_model) from [`default_assets_dir`](Self::default_assets_dir).
    ///
    /// # Errors
    /// [`FetchReachError::AssetsNotConfigured`] if no folder is configured, else as
    /// [`load_model`](Self::load_model).
    pub fn load_default_model() -> Result<Arc<FetchModel>, FetchReachError> {
        let dir = Self::default_assets_dir().ok_or(FetchReachError::AssetsNotConfigured)?;
        Self::load_model(dir)
    }

    /// A new env on a shared model: allocates its `mjData` and runs gymnasium-robotics'
    /// construction-time setup (base joints placed, mocap placed above the table, 200
    /// settling substeps), which fixes [`initial_gripper_xpos`](Self::initial_gripper_xpos) and
    /// the state every reset restores. Call [`GoalEnv::reset`] or
    /// [`reset_with_goal`](Self::reset_with_goal) before stepping.
    ///
    /// # Errors
    /// [`FetchReachError::DataAllocation`] if MuJoCo cannot allocate the data.
    pub fn new(model: Arc<FetchModel>, reward_type: RewardType) -> Result<Self, FetchReachError> {
        let ids = model.ids;
        let mut data = MjData::try_new(Arc::clone(&model.mj)).map_err(|_| FetchReachError::DataAllocation)?;
        // `_env_setup` (fetch_env.py): mj_makeData has already reset the data to qpos0.
        {
            let qpos = data.qpos_mut();
            for (&adr, (_, value)) in ids.base_qpos.iter().zip(INITIAL_BASE_QPOS) {
                qpos[adr] = value;
            }
        }
        // One forward closes `reset_mocap_welds` (its eq_data change was made at load), one follows.
        data.forward();
        data.forward();
        let grip = data.site_xpos()[ids.grip_site];
        data.mocap_pos_mut()[ids.mocap] = std::array::from_fn(|i| GRIPPER_SETUP_OFFSET[i] + grip[i]);
        data.mocap_quat_mut()[ids.mocap] = ROT_CTRL;
        for _ in 0..SETTLE_CALLS * Self::N_SUBSTEPS {
            data.step();
        }
        // Read straight after mj_step, as Python does: the kinematics of the last substep's start.
        let initial_gripper_xpos = data.site_xpos()[ids.grip_site];
        let dt = Self::N_SUBSTEPS as f64 * model.mj.ffi().opt.timestep;
        Ok(FetchReach {
            spec: EnvSpec {
                obs_dim: OBS_DIM,
                goal_dim: GOAL_DIM,
                action_space: ActionSpace::uniform_box(ACTION_DIM, -1.0, 1.0),
                max_episode_steps: Self::MAX_EPISODE_STEPS,
            },
            reward_type,
            dt,
            initial_time: data.time(),
            initial_qpos: data.qpos().into(),
            initial_qvel: data.qvel().into(),
            initial_gripper_xpos,
            goal: [0.0; GOAL_DIM],
            jacp: vec![0.0; 3 * ids.nv].into_boxed_slice(),
            elapsed: 0,
            done: None,
            data,
            model,
        })
    }

    /// [`new`](Self::new) on a freshly loaded [`load_default_model`](Self::load_default_model).
    /// To run several envs, load the model once and call `new` for each instead.
    ///
    /// # Errors
    /// As [`load_default_model`](Self::load_default_model) and [`new`](Self::new).
    pub fn with_default_model(reward_type: RewardType) -> Result<Self, FetchReachError> {
        Self::new(Self::load_default_model()?, reward_type)
    }

    /// Starts a new episode, as [`GoalEnv::reset`] does, with the given desired goal instead of
    /// a drawn one (nothing is drawn). The goal must have 3 finite components.
    pub fn reset_with_goal(&mut self, goal: &[f64]) -> Result<GoalObs, FetchReachError> {
        if goal.len() != GOAL_DIM {
            return Err(FetchReachError::GoalLength { expected: GOAL_DIM, got: goal.len() });
        }
        if let Some((index, &value)) = goal.iter().enumerate().find(|(_, g)| !g.is_finite()) {
            return Err(FetchReachError::NonFiniteGoal { index, value });
        }
        self.reset_sim();
        self.goal.copy_from_slice(goal);
        Ok(self.goal_obs())
    }

    /// `_reset_sim`: back to the state recorded at construction.
    fn reset_sim(&mut self) {
        self.data.reset();
        self.data.set_time(self.initial_time);
        self.data.qpos_mut().copy_from_slice(&self.initial_qpos);
        self.data.qvel_mut().copy_from_slice(&self.initial_qvel);
        self.data.forward();
        self.elapsed = 0;
        self.done = Some(false);
    }

    /// The grip site position at the end of the construction-time settle, read as
    /// gymnasium-robotics does (without a final forward); goals are drawn around it.
    pub fn initial_gripper_xpos(&self) -> [f64; 3] {
        self.initial_gripper_xpos
    }

    /// The simulation time every reset restores (0.4 s: the settle).
    pub fn initial_time(&self) -> f64 {
        self.initial_time
    }

    /// The joint positions every reset restores.
    pub fn initial_qpos(&self) -> &[f64] {
        &self.initial_qpos
    }

    /// The joint velocities every reset restores (not zero: the arm still moves after the settle).
    pub fn initial_qvel(&self) -> &[f64] {
        &self.initial_qvel
    }

    /// The current joint positions (`qpos`, 15 values).
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    /// The current joint velocities (`qvel`, 15 values).
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// The current simulation time.
    pub fn time(&self) -> f64 {
        self.data.time()
    }

    /// The current mocap target position.
    pub fn mocap_pos(&self) -> [f64; 3] {
        self.data.mocap_pos()[self.model.ids.mocap]
    }

    /// The current mocap target quaternion, as set (unnormalised after a step).
    pub fn mocap_quat(&self) -> [f64; 4] {
        self.data.mocap_quat()[self.model.ids.mocap]
    }

    /// Indices in `qpos` of the two finger joints (right, left), which every step holds at 0.
    pub fn finger_qpos_indices(&self) -> [usize; 2] {
        self.model.ids.finger_qpos
    }

    /// The current grip (end-effector) position, the achieved goal.
    pub fn grip_pos(&self) -> [f64; 3] {
        self.data.site_xpos()[self.model.ids.grip_site]
    }

    /// The current desired goal.
    pub fn goal(&self) -> [f64; 3] {
        self.goal
    }

    /// Steps taken in the current episode.
    pub fn elapsed_steps(&self) -> usize {
        self.elapsed
    }

    /// The reward type.
    pub fn reward_type(&self) -> RewardType {
        self.reward_type
    }

    /// The env time step, `N_SUBSTEPS * timestep` (0.04 s).
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The shared model.
    pub fn model(&self) -> &Arc<FetchModel> {
        &self.model
    }

    /// The simulation data (read-only), for inspection.
    pub fn mj_data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }

    /// The simulation data, writable: an escape hatch for inspection and fault injection in
    /// tests (e.g. a NaN velocity, to check fault handling).
    ///
    /// Anything written here breaks fidelity to gymnasium-robotics: the next step starts from
    /// the modified state, and a write that the step does not overwrite (the model-side
    /// settings live in the shared, read-only [`FetchModel`]) stays until the next reset, which
    /// restores the recorded start state. Changing the warning counters (`warning`) hides or
    /// fakes a fault from the next [`GoalEnv::step`], which reports any change of them during
    /// its substeps.
    pub fn mj_data_mut(&mut self) -> &mut MjData<Arc<MjModel>> {
        &mut self.data
    }

    /// MuJoCo's warning counters (`mjData.warning[i].number`).
    fn warning_counts(&self) -> [i32; N_WARNINGS] {
        let w = self.data.warning();
        std::array::from_fn(|i| w[i].number)
    }

    /// The warning to report when the counters differ from `before`, in [`WARNING_PRIORITY`]
    /// order. A changed counter, not only a larger one: on `BAD*` MuJoCo resets the data
    /// (zeroing every counter) and then sets that warning's counter to 1.
    fn changed_warning(before: &[i32; N_WARNINGS], after: &[i32; N_WARNINGS]) -> Option<&'static str> {
        WARNING_PRIORITY.iter().map(|&w| w as usize).find(|&i| before[i] != after[i]).map(|i| WARNING_NAMES[i])
    }

    /// `mocap_set_action` then `mj_step` x 20 then the block-gripper callback.
    ///
    /// # Errors
    /// `(warning, time)` if a substep changed MuJoCo's warning counters; the remaining
    /// substeps and the callback are skipped.
    fn simulate(&mut self, action: &[f64]) -> Result<(), (&'static str, f64)> {
        let ids = self.model.ids;
        // `_set_action`: gymnasium's action space is a float32 box, so numpy clips and scales
        // (`pos_ctrl *= 0.05`) in float32; doing the same here keeps the trajectory bit-exact
        // (scaling in f64 drifts by ~5e-9 over an episode).
        let pos_ctrl: [f64; 3] =
            std::array::from_fn(|i| f64::from((action[i] as f32).clamp(-1.0, 1.0) * Self::ACTION_SCALE as f32));
        // reset_mocap2body_xpos, then add the deltas: body pose from the last mj_forward.
        let xpos = self.data.xpos()[ids.gripper_body];
        let xquat = self.data.xquat()[ids.gripper_body];
        self.data.mocap_pos_mut()[ids.mocap] = std::array::from_fn(|i| xpos[i] + pos_ctrl[i]);
        self.data.mocap_quat_mut()[ids.mocap] = std::array::from_fn(|i| xquat[i] + ROT_CTRL[i]);
        // Faults are checked after each substep (seven integer compares, against ~20 us of
        // mj_step), so the reported time is the substep's and a faulted step stops early.
        let before = self.warning_counts();
        for _ in 0..Self::N_SUBSTEPS {
            let time = self.data.time();
            self.data.step();
            let after = self.warning_counts();
            if after != before {
                let warning = Self::changed_warning(&before, &after).unwrap_or(WARNING_NAMES[0]);
                return Err((warning, time));
            }
        }
        // _step_callback (block_gripper): fingers closed, kinematics recomputed.
        let qpos = self.data.qpos_mut();
        qpos[ids.finger_qpos[1]] = 0.0;
        qpos[ids.finger_qpos[0]] = 0.0;
        // gymnasium calls mj_forward here. Only its position stages are ever read before the
        // next mj_step recomputes everything (the observation and the next mocap target read
        // body and site poses and the grip site's Jacobian), so run just those: the kinematics
        // and the centres of mass the Jacobian needs. Saves about one substep in 21; the
        // fixture test checks the trajectory stays bit-exact.
        // SAFETY: `data` was made from this model and both calls only write into `data`.
        unsafe {
            mujoco_c::mj_kinematics(self.model.mj.ffi(), self.data.ffi_mut());
            mujoco_c::mj_comPos(self.model.mj.ffi(), self.data.ffi_mut());
        }
        Ok(())
    }

    /// The scan after a step: the first of qpos, qvel and the observation holding a NaN or an
    /// infinity (MuJoCo's own checks cover values above 1e10 inside the substeps).
    fn non_finite(&self, observation: &[f64]) -> Option<&'static str> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !finite(self.data.qpos()) {
            Some(NONFINITE_QPOS)
        } else if !finite(self.data.qvel()) {
            Some(NONFINITE_QVEL)
        } else if !finite(observation) {
            Some(NONFINITE_OBS)
        } else {
            None
        }
    }

    /// `_get_obs` from the kinematics of the last forward.
    fn goal_obs(&mut self) -> GoalObs {
        let ids = self.model.ids;
        let nv = ids.nv;
        // SAFETY: `jacp` holds 3 * nv values, `grip_site` was resolved in this model and is in
        // range, `data` was made from this model, and jacr may be null (not computed).
        unsafe {
            mujoco_c::mj_jacSite(
                self.model.mj.ffi(),
                self.data.ffi(),
                self.jacp.as_mut_ptr(),
                std::ptr::null_mut(),
                ids.grip_site as i32,
            );
        }
        let qvel = self.data.qvel();
        let qpos = self.data.qpos();
        let grip = self.data.site_xpos()[ids.grip_site];
        let mut observation = Vec::with_capacity(OBS_DIM);
        observation.extend_from_slice(&grip);
        observation.extend(ids.finger_qpos.iter().map(|&a| qpos[a]));
        for row in self.jacp.chunks_exact(nv) {
            let v: f64 = row.iter().zip(qvel).map(|(j, q)| j * q).sum();
            observation.push(v * self.dt);
        }
        observation.extend(ids.finger_dof.iter().map(|&a| qvel[a] * self.dt));
        debug_assert_eq!(observation.len(), OBS_DIM);
        debug_assert_eq!(ids.nq, qpos.len());
        GoalObs { observation, achieved_goal: grip.to_vec(), desired_goal: self.goal.to_vec() }
    }
}

impl GoalEnv for FetchReach {
    type Error = FetchReachError;

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// Restores the post-settle state and draws the goal `initial_gripper_xpos + u`, `u` uniform
    /// in `[-0.15, 0.15]^3` (three `random::<f64>()` draws from `rng`).
    fn reset(&mut self, rng: &mut dyn Rng) -> Result<GoalObs, FetchReachError> {
        self.reset_sim();
        let (low, high) = (-Self::TARGET_RANGE, Self::TARGET_RANGE);
        for (g, &x) in self.goal.iter_mut().zip(&self.initial_gripper_xpos) {
            // numpy's uniform: low + (high - low) * u.
            *g = x + (low + (high - low) * rng.random::<f64>());
        }
        Ok(self.goal_obs())
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, FetchReachError> {
        if action.len() != ACTION_DIM {
            return Err(FetchReachError::ActionLength { expected: ACTION_DIM, got: action.len() });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(FetchReachError::NonFiniteAction { index, value });
        }
        match self.done {
            None => return Err(FetchReachError::NotReset),
            Some(true) => return Err(FetchReachError::EpisodeOver { steps: self.elapsed }),
            Some(false) => {}
        }
        let simulated = self.simulate(action);
        self.elapsed += 1;
        let step = self.elapsed;
        let fault = |warning, time| FetchReachError::Simulation { warning, step, time };
        if let Err((warning, time)) = simulated {
            self.done = Some(true);
            return Err(fault(warning, time));
        }
        let status = if self.elapsed >= self.spec.max_episode_steps {
            self.done = Some(true);
            EpisodeStatus::Truncated
        } else {
            EpisodeStatus::Running
        };
        let obs = self.goal_obs();
        if let Some(warning) = self.non_finite(&obs.observation) {
            self.done = Some(true);
            return Err(fault(warning, self.data.time()));
        }
        let reward = self.reward(&obs.achieved_goal, &obs.desired_goal);
        Ok(Step { obs, reward, status })
    }

    fn reward(&self, achieved: &[f64], desired: &[f64]) -> f64 {
        let d = super::goal_distance(achieved, desired);
        match self.reward_type {
            RewardType::Sparse => {
                if d > Self::DISTANCE_THRESHOLD {
                    -1.0
                } else {
                    0.0
                }
            }
            RewardType::Dense => -d,
        }
    }

    fn is_success(&self, achieved: &[f64], desired: &[f64]) -> bool {
        super::goal_distance(achieved, desired) < Self::DISTANCE_THRESHOLD
    }
}
