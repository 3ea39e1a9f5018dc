//! [`BitFlip`]: the bit-flipping task of the HER paper (Andrychowicz et al., 2017), the first
//! benchmark of every hindsight method.

use rand::{Rng, RngExt};

use crate::env::{ActionSpace, EnvSpec, EpisodeStatus, GoalEnv, GoalObs, Step};

/// Errors of [`BitFlip`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum BitFlipError {
    /// [`BitFlip::new`] was asked for zero bits.
    #[error("BitFlip: the number of bits must be at least 1")]
    NoBits,
    /// The action slice does not have exactly one component (the index of the bit to flip).
    #[error("BitFlip: action has length {got}, expected 1 (the index of the bit to flip)")]
    ActionLength {
        /// The length passed.
        got: usize,
    },
    /// The action is not the index of a bit: not a whole number in `0..n`.
    #[error("BitFlip: action {value} is not a bit index in 0..{n}")]
    InvalidAction {
        /// The value passed.
        value: f64,
        /// The number of bits.
        n: usize,
    },
    /// A start state or goal passed to [`BitFlip::reset_with`] does not have `n` components.
    #[error("BitFlip: {what} has length {got}, expected {expected}")]
    Length {
        /// `"start"` or `"goal"`.
        what: &'static str,
        /// The number of bits.
        expected: usize,
        /// The length passed.
        got: usize,
    },
    /// A component of a start state or goal passed to [`BitFlip::reset_with`] is neither 0 nor 1.
    #[error("BitFlip: {what} component {index} is {value}, not 0 or 1")]
    NotBits {
        /// `"start"` or `"goal"`.
        what: &'static str,
        /// Index of the first offending component.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// `step` was called before the first `reset`.
    #[error("BitFlip: step called before reset")]
    NotReset,
    /// `step` was called after the episode had ended (call `reset`).
    #[error("BitFlip: step called after the episode ended at step {steps}; call reset")]
    EpisodeOver {
        /// Steps the episode lasted.
        steps: usize,
    },
}

/// `n` bits to turn into a goal pattern, one flip at a time.
///
/// - Observation, achieved goal and desired goal are `n` values, each `0.0` or `1.0`: the state,
///   the state again, and the goal pattern. Each goal coordinate has period 2
///   ([`EnvSpec::goal_periods`]), so with [`GoalInput::Relative`](crate::config::GoalInput::Relative)
///   the networks get `g XOR s`, the bits still to flip.
/// - Action: `n` discrete actions ([`ActionSpace::Discrete`]); action `i` flips bit `i`.
/// - Reward: `0` when the state equals the goal, else `-1` (the HER paper's).
/// - The episode *terminates* when the state equals the goal and is *truncated* after `n` steps,
///   which is always enough: flipping each differing bit once solves it.
/// - [`GoalEnv::reset`] draws the state and the goal uniformly, the goal again until it differs from
///   the state (a solved start would have no step to learn from); with
///   [`BitFlip::with_fixed_start`] the state starts at all zeros.
///
/// ```
/// use hippo_rl::env::{EpisodeStatus, GoalEnv};
/// use hippo_rl::envs::BitFlip;
/// use rand::SeedableRng;
///
/// let mut env = BitFlip::new(4).unwrap();
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
/// env.reset_with(&[0.0; 4], &[1.0, 0.0, 0.0, 1.0]).unwrap();
/// assert_eq!(env.step(&[0.0]).unwrap().status, EpisodeStatus::Running);
/// let last = env.step(&[3.0]).unwrap();
/// assert_eq!((last.reward, last.status), (0.0, EpisodeStatus::Terminated));
/// # let _ = env.reset(&mut rng).unwrap();
/// ```
#[derive(Debug, Clone)]
pub struct BitFlip {
    spec: EnvSpec,
    fixed_start: bool,
    state: Vec<f64>,
    goal: Vec<f64>,
    steps: usize,
    started: bool,
    over: bool,
}

impl BitFlip {
    /// `n` bits (HER runs up to 50, HTRPO up to 100), random starts.
    pub fn new(n: usize) -> Result<Self, BitFlipError> {
        if n == 0 {
            return Err(BitFlipError::NoBits);
        }
        Ok(BitFlip {
            spec: EnvSpec::new(n, n, ActionSpace::Discrete { n }, n).with_goal_periods(vec![Some(2.0); n]),
            fixed_start: false,
            state: vec![0.0; n],
            goal: vec![0.0; n],
            steps: 0,
            started: false,
            over: false,
        })
    }

    /// Starts every episode from all zeros instead of a random state (builder style).
    pub fn with_fixed_start(mut self, fixed: bool) -> Self {
        self.fixed_start = fixed;
        self
    }

    /// The number of bits.
    pub fn bits(&self) -> usize {
        self.spec.goal_dim
    }

    /// Whether episodes start from all zeros.
    pub fn fixed_start(&self) -> bool {
        self.fixed_start
    }

    /// Starts an episode from the given state towards the given goal (each component 0 or 1). A
    /// goal equal to the start is allowed: the first flip then leaves it.
    pub fn reset_with(&mut self, start: &[f64], goal: &[f64]) -> Result<GoalObs, BitFlipError> {
        let n = self.bits();
        for (what, bits) in [("start", start), ("goal", goal)] {
            if bits.len() != n {
                return Err(BitFlipError::Length { what, expected: n, got: bits.len() });
            }
            if let Some((index, &value)) = bits.iter().enumerate().find(|(_, v)| **v != 0.0 && **v != 1.0) {
                return Err(BitFlipError::NotBits { what, index, value });
            }
        }
        self.state.copy_from_slice(start);
        self.goal.copy_from_slice(goal);
        self.begin();
        Ok(self.observe())
    }

    fn begin(&mut self) {
        self.steps = 0;
        self.started = true;
        self.over = false;
    }

    fn observe(&self) -> GoalObs {
        GoalObs { observation: self.state.clone(), achieved_goal: self.state.clone(), desired_goal: self.goal.clone() }
    }
}

fn draw_bits(rng: &mut dyn Rng, out: &mut [f64]) {
    for b in out {
        *b = if rng.random_bool(0.5) { 1.0 } else { 0.0 };
    }
}

/// Whether two bit vectors are equal (values are 0 or 1; anything above one half counts as 1).
fn same_bits(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (*x > 0.5) == (*y > 0.5))
}

impl GoalEnv for BitFlip {
    type Error = BitFlipError;

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> Result<GoalObs, BitFlipError> {
        if self.fixed_start {
            self.state.fill(0.0);
        } else {
            draw_bits(rng, &mut self.state);
        }
        loop {
            draw_bits(rng, &mut self.goal);
            if !same_bits(&self.state, &self.goal) {
                break;
            }
        }
        self.begin();
        Ok(self.observe())
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, BitFlipError> {
        if !self.started {
            return Err(BitFlipError::NotReset);
        }
        if self.over {
            return Err(BitFlipError::EpisodeOver { steps: self.steps });
        }
        let n = self.bits();
        let &[a] = action else {
            return Err(BitFlipError::ActionLength { got: action.len() });
        };
        if !(a.is_finite() && a.fract() == 0.0 && a >= 0.0 && a < n as f64) {
            return Err(BitFlipError::InvalidAction { value: a, n });
        }
        let i = a as usize;
        self.state[i] = 1.0 - self.state[i];
        self.steps += 1;
        let solved = same_bits(&self.state, &self.goal);
        let status = if solved {
            EpisodeStatus::Terminated
        } else if self.steps >= self.spec.max_episode_steps {
            EpisodeStatus::Truncated
        } else {
            EpisodeStatus::Running
        };
        self.over = status.is_done();
        Ok(Step { obs: self.observe(), reward: if solved { 0.0 } else { -1.0 }, status })
    }

    fn reward(&self, achieved: &[f64], desired: &[f64]) -> f64 {
        if same_bits(achieved, desired) { 0.0 } else { -1.0 }
    }

    fn is_success(&self, achieved: &[f64], desired: &[f64]) -> bool {
        same_bits(achieved, desired)
    }

    /// The episode ends when the goal is reached.
    fn terminated(&self, achieved: &[f64], desired: &[f64]) -> bool {
        same_bits(achieved, desired)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn every_goal_bit_has_period_two() {
        for n in [1, 7] {
            let env = BitFlip::new(n).unwrap();
            assert_eq!(env.spec().goal_periods, vec![Some(2.0); n]);
            assert_eq!(env.spec().problem(), None);
        }
    }

    #[test]
    fn flipping_every_differing_bit_solves_it_in_at_most_n_steps() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for n in [1, 2, 5, 16, 50] {
            let mut env = BitFlip::new(n).unwrap();
            for _ in 0..20 {
                let obs = env.reset(&mut rng).unwrap();
                assert_ne!(obs.achieved_goal, obs.desired_goal);
                let todo: Vec<usize> = (0..n).filter(|&i| obs.observation[i] != obs.desired_goal[i]).collect();
                for (k, &i) in todo.iter().enumerate() {
                    let step = env.step(&[i as f64]).unwrap();
                    let last = k + 1 == todo.len();
                    assert_eq!(step.reward, if last { 0.0 } else { -1.0 });
                    assert_eq!(step.status == EpisodeStatus::Terminated, last);
                    assert_eq!(step.reward, env.reward(&step.obs.achieved_goal, &step.obs.desired_goal));
                }
            }
        }
    }

    #[test]
    fn an_episode_is_truncated_after_n_steps_and_then_refuses_steps() {
        let mut env = BitFlip::new(3).unwrap();
        env.reset_with(&[0.0; 3], &[1.0, 1.0, 0.0]).unwrap();
        // Flipping bit 2 three times never solves it.
        let statuses: Vec<_> = (0..3).map(|_| env.step(&[2.0]).unwrap().status).collect();
        assert_eq!(statuses, [EpisodeStatus::Running, EpisodeStatus::Running, EpisodeStatus::Truncated]);
        assert_eq!(env.step(&[0.0]), Err(BitFlipError::EpisodeOver { steps: 3 }));
    }

    #[test]
    fn bad_input_is_an_error() {
        assert_eq!(BitFlip::new(0).unwrap_err(), BitFlipError::NoBits);
        let mut env = BitFlip::new(4).unwrap();
        assert_eq!(env.step(&[0.0]), Err(BitFlipError::NotReset));
        env.reset(&mut ChaCha8Rng::seed_from_u64(2)).unwrap();
        for bad in [-1.0, 4.0, 1.5, f64::NAN, f64::INFINITY] {
            assert!(matches!(env.step(&[bad]), Err(BitFlipError::InvalidAction { n: 4, .. })), "{bad}");
        }
        assert_eq!(env.step(&[0.0, 1.0]), Err(BitFlipError::ActionLength { got: 2 }));
        assert_eq!(
            env.reset_with(&[0.0; 4], &[0.0; 3]).unwrap_err(),
            BitFlipError::Length { what: "goal", expected: 4, got: 3 }
        );
        assert_eq!(
            env.reset_with(&[0.0, 0.5, 1.0, 0.0], &[0.0; 4]).unwrap_err(),
            BitFlipError::NotBits { what: "start", index: 1, value: 0.5 }
        );
    }

    #[test]
    fn a_fixed_start_is_all_zeros_and_goals_are_uniform() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut env = BitFlip::new(8).unwrap().with_fixed_start(true);
        let mut ones = 0.0;
        let episodes = 2000;
        for _ in 0..episodes {
            let obs = env.reset(&mut rng).unwrap();
            assert!(obs.observation.iter().all(|&b| b == 0.0));
            ones += obs.desired_goal.iter().sum::<f64>();
        }
        // Uniform over the 255 non-zero patterns: 4 * 256 / 255 ones on average.
        let mean = ones / episodes as f64;
        assert!((mean - 4.0 * 256.0 / 255.0).abs() < 0.15, "mean ones {mean}");
    }
}
