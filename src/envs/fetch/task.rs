//! The four Fetch tasks as data: what `reach.py`, `push.py`, `slide.py` and `pick_and_place.py`
//! pass to gymnasium-robotics' `MujocoFetchEnv`. Everything else (robot, mocap control,
//! substeps, observation, faults) is the shared core in the parent module.

use std::fmt;

/// The settings that tell one Fetch task from another (the constructor arguments of the
/// gymnasium-robotics task classes). Read them through [`FetchTask::PARAMS`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskParams {
    /// The env's name without version, as in gymnasium (`"FetchPush"`); the `Dense` variant
    /// appends `Dense`.
    pub name: &'static str,
    /// The model file under the assets folder (`fetch/push.xml`).
    pub xml: &'static str,
    /// Start positions of the base slide joints `robot0:slide0..2` (`initial_qpos`).
    pub base_qpos: [f64; 3],
    /// Start pose of the free joint `object0:joint` (position, then quaternion `w x y z`), or
    /// `None` for a task without an object (Reach).
    pub object_qpos: Option<[f64; 7]>,
    /// Fingers held closed: the gripper action is ignored, and after every step the finger joints
    /// are set to 0 and the kinematics recomputed.
    pub block_gripper: bool,
    /// Height added to the gripper's start above the table (`gripper_extra_height`).
    pub gripper_extra_height: f64,
    /// With probability 1/2 the goal is lifted by `uniform(0, 0.45)` above the table.
    pub target_in_the_air: bool,
    /// Added to every drawn goal (`target_offset`).
    pub target_offset: [f64; 3],
    /// Half-width of the square around the gripper's start in which the object is placed.
    pub obj_range: f64,
    /// Half-width of the box around the gripper's start in which the goal is drawn.
    pub target_range: f64,
    /// Distance below which the goal counts as reached.
    pub distance_threshold: f64,
}

impl TaskParams {
    /// Whether the task has an object (whose position is then the achieved goal).
    pub const fn has_object(&self) -> bool {
        self.object_qpos.is_some()
    }
}

/// A Fetch task: a marker type whose [`PARAMS`](Self::PARAMS) configure the shared
/// [`Fetch`](super::Fetch) core. Implemented by [`Reach`], [`Push`], [`Slide`] and
/// [`PickAndPlace`]; sealed, since the core reproduces exactly these four.
pub trait FetchTask: sealed::Sealed + Copy + Default + fmt::Debug + Send + Sync + 'static {
    /// The task's settings.
    const PARAMS: TaskParams;
}

mod sealed {
    pub trait Sealed {}
}

/// The common block-on-table start pose of Push and PickAndPlace.
const TABLE_OBJECT: [f64; 7] = [1.25, 0.53, 0.4, 1.0, 0.0, 0.0, 0.0];

macro_rules! task {
    ($(#[$doc:meta])* $ty:ident => $params:expr) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
        pub struct $ty;
        impl sealed::Sealed for $ty {}
        impl FetchTask for $ty {
            const PARAMS: TaskParams = $params;
        }
    };
}

task! {
    /// `FetchReach-v4`: move the gripper to a point (`reach.py`). No object; the achieved goal is
    /// the grip position.
    Reach => TaskParams {
        name: "FetchReach",
        xml: "fetch/reach.xml",
        base_qpos: [0.4049, 0.48, 0.0],
        object_qpos: None,
        block_gripper: true,
        gripper_extra_height: 0.2,
        target_in_the_air: true,
        target_offset: [0.0; 3],
        obj_range: 0.15,
        target_range: 0.15,
        distance_threshold: 0.05,
    }
}

task! {
    /// `FetchPush-v4`: push a block to a goal on the table with closed fingers (`push.py`).
    Push => TaskParams {
        name: "FetchPush",
        xml: "fetch/push.xml",
        base_qpos: [0.405, 0.48, 0.0],
        object_qpos: Some(TABLE_OBJECT),
        block_gripper: true,
        gripper_extra_height: 0.0,
        target_in_the_air: false,
        target_offset: [0.0; 3],
        obj_range: 0.15,
        target_range: 0.15,
        distance_threshold: 0.05,
    }
}

task! {
    /// `FetchSlide-v4`: hit a puck so that it slides to a goal on a slippery table, out of the
    /// arm's reach (`slide.py`).
    Slide => TaskParams {
        name: "FetchSlide",
        xml: "fetch/slide.xml",
        base_qpos: [0.05, 0.48, 0.0],
        object_qpos: Some([1.7, 1.1, 0.41, 1.0, 0.0, 0.0, 0.0]),
        block_gripper: true,
        gripper_extra_height: -0.02,
        target_in_the_air: false,
        target_offset: [0.4, 0.0, 0.0],
        obj_range: 0.1,
        target_range: 0.3,
        distance_threshold: 0.05,
    }
}

task! {
    /// `FetchPickAndPlace-v4`: grasp a block and bring it to a goal on or (half the time) above
    /// the table (`pick_and_place.py`). The fourth action component drives both fingers.
    PickAndPlace => TaskParams {
        name: "FetchPickAndPlace",
        xml: "fetch/pick_and_place.xml",
        base_qpos: [0.405, 0.48, 0.0],
        object_qpos: Some(TABLE_OBJECT),
        block_gripper: false,
        gripper_extra_height: 0.2,
        target_in_the_air: true,
        target_offset: [0.0; 3],
        obj_range: 0.15,
        target_range: 0.15,
        distance_threshold: 0.05,
    }
}
