//! [`EndAtSuccess`]: a wrapper that ends an episode at its first success.
//!
//! gymnasium-robotics' Fetch tasks never end an episode at the goal: an episode runs its 50 steps and
//! counts as a success when the last step's achieved goal is within the threshold (the puck has to
//! *stay* at the target). Some published on-policy results use a different task: HTRPO's code wraps
//! the envs in a monitor that ends the episode at the first step whose achieved goal is within the
//! threshold and reports that episode as a success, so a puck that slides *through* the target counts.
//! This wrapper makes that task from any [`GoalEnv`], so that such results can be compared with like.
//! It is an easier task than the env it wraps; report it as its own row.

use crate::env::{EnvSpec, EpisodeStatus, GoalEnv, GoalObs, Step};
use rand::Rng;

/// `E` with every episode ended ([`EpisodeStatus::Terminated`]) at the first step whose achieved goal
/// reaches the desired goal (`E::is_success`), and [`GoalEnv::terminated`] saying so, so that the
/// relabelling ends a relabelled episode where it reaches its own goal.
///
/// A start that is already a success ends after its first step if that step is still one (as in the
/// monitor it imitates, which checks after each step).
///
/// ```
/// use hippo_rl::env::{EpisodeStatus, GoalEnv};
/// use hippo_rl::envs::{EndAtSuccess, PointReach, RewardType};
/// use rand::SeedableRng;
///
/// let mut env = EndAtSuccess::new(PointReach::new(RewardType::Sparse));
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
/// let obs = env.reset(&mut rng).unwrap();
/// let step = env.step(&[0.0, 0.0, 0.0]).unwrap();
/// let reached = env.is_success(&step.obs.achieved_goal, &step.obs.desired_goal);
/// assert_eq!(step.status == EpisodeStatus::Terminated, reached);
/// assert_eq!(env.terminated(&obs.desired_goal, &obs.desired_goal), true);
/// ```
#[derive(Debug, Clone)]
pub struct EndAtSuccess<E> {
    inner: E,
}

impl<E: GoalEnv> EndAtSuccess<E> {
    /// Wraps `inner`.
    pub fn new(inner: E) -> Self {
        EndAtSuccess { inner }
    }

    /// The wrapped env.
    pub fn inner(&self) -> &E {
        &self.inner
    }

    /// The wrapped env, unwrapped.
    pub fn into_inner(self) -> E {
        self.inner
    }
}

/// The status of a step of `inner` once success ends the episode: a success terminates (whether
/// the step was also the time limit's or not); anything else is left as `inner` said.
fn status_at(success: bool, inner: EpisodeStatus) -> EpisodeStatus {
    if success { EpisodeStatus::Terminated } else { inner }
}

impl<E: GoalEnv> GoalEnv for EndAtSuccess<E> {
    type Error = E::Error;

    fn spec(&self) -> &EnvSpec {
        self.inner.spec()
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> Result<GoalObs, Self::Error> {
        self.inner.reset(rng)
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, Self::Error> {
        let mut step = self.inner.step(action)?;
        let success = self.inner.is_success(&step.obs.achieved_goal, &step.obs.desired_goal);
        step.status = status_at(success, step.status);
        Ok(step)
    }

    fn reward(&self, achieved: &[f64], desired: &[f64]) -> f64 {
        self.inner.reward(achieved, desired)
    }

    fn is_success(&self, achieved: &[f64], desired: &[f64]) -> bool {
        self.inner.is_success(achieved, desired)
    }

    fn terminated(&self, achieved: &[f64], desired: &[f64]) -> bool {
        self.inner.is_success(achieved, desired) || self.inner.terminated(achieved, desired)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::{PointReach, RewardType};
    use rand::SeedableRng;

    #[test]
    fn a_success_terminates_and_nothing_else_changes() {
        use EpisodeStatus::*;
        for inner in [Running, Truncated, Terminated] {
            assert_eq!(status_at(true, inner), Terminated);
            assert_eq!(status_at(false, inner), inner);
        }
    }

    /// Drives PointReach towards its goal: the wrapped episode ends exactly at the first step the
    /// plain env counts as a success, with the same observations and rewards up to there.
    #[test]
    fn episodes_end_at_the_first_success_of_the_plain_env() {
        use EpisodeStatus::Terminated;
        let mut plain = PointReach::new(RewardType::Sparse);
        let mut wrapped = EndAtSuccess::new(PointReach::new(RewardType::Sparse));
        let mut ended_early = 0;
        for seed in 0..20 {
            let mut r1 = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut r2 = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut o1 = plain.reset(&mut r1).unwrap();
            let o2 = wrapped.reset(&mut r2).unwrap();
            assert_eq!(o1, o2);
            for t in 0..plain.spec().max_episode_steps {
                // a slow move towards the goal, so that some episodes arrive within the limit
                let action: Vec<f64> = o1
                    .desired_goal
                    .iter()
                    .zip(&o1.achieved_goal)
                    .map(|(d, a)| ((d - a) * (0.2 + 0.05 * seed as f64)).clamp(-1.0, 1.0))
                    .collect();
                let s1 = plain.step(&action).unwrap();
                let s2 = wrapped.step(&action).unwrap();
                assert_eq!((&s1.obs, s1.reward), (&s2.obs, s2.reward));
                let success = plain.is_success(&s1.obs.achieved_goal, &s1.obs.desired_goal);
                assert_eq!(s2.status == Terminated, success, "seed {seed}, step {t}");
                if success {
                    ended_early += usize::from(s1.status == EpisodeStatus::Running);
                    break;
                }
                assert_eq!(s2.status, s1.status);
                if s1.status.is_done() {
                    break;
                }
                o1 = s1.obs;
            }
        }
        assert!(ended_early > 0, "no episode reached its goal before the time limit: the test tests nothing");
    }

    #[test]
    fn the_relabelling_sees_success_as_termination() {
        let env = EndAtSuccess::new(PointReach::new(RewardType::Sparse));
        let g = [1.0, 1.0, 1.0];
        assert!(env.terminated(&g, &g));
        assert!(!env.terminated(&[0.0, 0.0, 0.0], &g));
        assert!(!PointReach::new(RewardType::Sparse).terminated(&g, &g));
    }
}
