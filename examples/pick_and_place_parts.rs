//! FetchPickAndPlace with one of its difficulties taken away, to see which one stops learning:
//! diagnostic variants, never results on `FetchPickAndPlace-v4`.
//!
//! ```text
//! cargo run --release --features mujoco --example pick_and_place_parts -- --table-goals --steps 2000000 --seed 1 --threads 1 --checkpoint-every 10 --out DIR
//! cargo run --release --features mujoco --example pick_and_place_parts -- --closed-fingers --steps 2000000 --seed 1 --threads 1 --checkpoint-every 10 --out DIR
//! ```
//!
//! - `--table-goals`: every goal on the table (gymnasium's draw, with the goal's lift above the
//!   table, drawn half the time, set to 0), as on FetchPush; the gripper still starts 20 cm above
//!   the table and drives its fingers.
//! - `--closed-fingers`: the fourth action component is replaced by -1 (fingers closed), so the
//!   gripper pushes as FetchPush's blocked gripper does; the goals are the task's own.
//! - both: FetchPush's goals and closed fingers, with FetchPickAndPlace's start 20 cm higher.
//!
//! Training and the periodic evaluations both run on the variant. The settings are the `fetch`
//! preset's (`HippoConfig::fetch()`, 64 x 64 networks, initial log-std -0.5), as `--task
//! pick-and-place` trains; `--config` and the other options of the `fetch` example apply. Runs are
//! recorded as `FetchPickAndPlaceTableGoals`, `FetchPickAndPlaceClosedFingers` or
//! `FetchPickAndPlaceTableGoalsClosedFingers`.

mod common;

use clap::Parser;
use hippo_rl::env::{EnvSpec, GoalEnv, GoalObs, Step};
use hippo_rl::envs::{Fetch, FetchError, FetchTask, PickAndPlace, RewardType};
use rand::Rng;
use std::error::Error;
use std::process::ExitCode;

/// Train on FetchPickAndPlace with one difficulty taken away.
#[derive(Parser)]
struct PartsArgs {
    /// Every goal on the table.
    #[arg(long, required_unless_present_any = ["closed_fingers", "resume"], conflicts_with = "resume")]
    table_goals: bool,
    /// The fingers held closed.
    #[arg(long, conflicts_with = "resume")]
    closed_fingers: bool,
    #[command(flatten)]
    common: common::Args,
}

/// Which difficulties are taken away.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
struct Part {
    table_goals: bool,
    closed_fingers: bool,
}

impl Part {
    /// Every variant the example trains.
    const ALL: [Part; 3] = [
        Part { table_goals: true, closed_fingers: false },
        Part { table_goals: false, closed_fingers: true },
        Part { table_goals: true, closed_fingers: true },
    ];

    /// What the run's env name appends to `FetchPickAndPlace`.
    fn suffix(self) -> String {
        let mut s = String::new();
        if self.table_goals {
            s.push_str("TableGoals");
        }
        if self.closed_fingers {
            s.push_str("ClosedFingers");
        }
        s
    }
}

/// FetchPickAndPlace with `part` taken away.
#[derive(Debug, Clone)]
struct Parts {
    inner: Fetch<PickAndPlace>,
    part: Part,
    action: Vec<f64>,
}

impl GoalEnv for Parts {
    type Error = FetchError;

    fn spec(&self) -> &EnvSpec {
        self.inner.spec()
    }

    /// The task's own reset; with `table_goals`, a goal drawn in the air is lowered to the
    /// table's (`height_offset`, where gymnasium puts a goal on the table), the object staying where
    /// the reset put it.
    fn reset(&mut self, rng: &mut dyn Rng) -> Result<GoalObs, FetchError> {
        let obs = self.inner.reset(rng)?;
        let table = self.inner.height_offset().unwrap_or(obs.achieved_goal[2]);
        if self.part.table_goals && obs.desired_goal[2] > table {
            let goal = [obs.desired_goal[0], obs.desired_goal[1], table];
            return self.inner.reset_with_object(&obs.achieved_goal[..2], &goal);
        }
        Ok(obs)
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, FetchError> {
        if !self.part.closed_fingers {
            return self.inner.step(action);
        }
        self.action.clear();
        self.action.extend_from_slice(action);
        if let Some(fingers) = self.action.get_mut(3) {
            *fingers = -1.0;
        }
        self.inner.step(&self.action)
    }

    fn reward(&self, achieved: &[f64], desired: &[f64]) -> f64 {
        self.inner.reward(achieved, desired)
    }

    fn is_success(&self, achieved: &[f64], desired: &[f64]) -> bool {
        self.inner.is_success(achieved, desired)
    }

    fn terminated(&self, achieved: &[f64], desired: &[f64]) -> bool {
        self.inner.terminated(achieved, desired)
    }
}

fn main() -> ExitCode {
    let args = PartsArgs::parse();
    common::exit((|| {
        let part = match &args.common.resume {
            Some(dir) => {
                let path = common::checkpoint_path(dir);
                let ck = hippo_rl::checkpoint::Checkpoint::read(&path)?;
                let env = ck.user_metadata().get("env").cloned().unwrap_or_default();
                Part::ALL
                    .into_iter()
                    .find(|p| env == format!("{}{}", PickAndPlace::PARAMS.name, p.suffix()))
                    .ok_or_else(|| {
                        format!("{} was saved by a run on `{env}`, not a variant of this example", path.display())
                    })?
            }
            None => Part { table_goals: args.table_goals, closed_fingers: args.closed_fingers },
        };
        let model = Fetch::<PickAndPlace>::load_default_model()?;
        let name = format!("{}{}", PickAndPlace::PARAMS.name, part.suffix());
        common::train_from::<_, hippo_rl::nn::GaussianPolicy>(
            &args.common,
            &name,
            &common::Preset::fetch(),
            |reward: RewardType| -> Result<Parts, Box<dyn Error>> {
                Ok(Parts { inner: Fetch::<PickAndPlace>::new(model.clone(), reward)?, part, action: Vec::new() })
            },
        )
    })())
}
