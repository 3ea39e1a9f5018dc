//! The training loop: run to the planned end, checkpoint every K iterations, stop cleanly when
//! asked (a flag a signal handler can set, or an observer).

use super::Trainer;
use crate::checkpoint::Persist;
use crate::env::GoalEnv;
use crate::error::TrainError;
use crate::observe::Observer;
use crate::policy::{Policy, ValueFn};
use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// A request to stop a run after the iteration in progress. Clones share one flag: keep one, hand
/// one to a signal handler (or another thread) that calls [`StopFlag::request`].
#[derive(Debug, Clone, Default)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// A flag not yet raised.
    pub fn new() -> Self {
        Self::default()
    }

    /// Asks the run to stop after the iteration in progress. Returns whether it had been asked
    /// already (a second request, say, on which a signal handler may quit at once).
    pub fn request(&self) -> bool {
        self.0.swap(true, Ordering::SeqCst)
    }

    /// Whether a stop was requested.
    pub fn is_requested(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }

    /// A flag raised by Ctrl-C, SIGTERM or SIGHUP (feature `ctrlc`). The first signal asks the run to
    /// stop after the iteration in progress (with a message on stderr); a second one exits the
    /// process at once with status 130. There can be one such handler per process.
    #[cfg(feature = "ctrlc")]
    pub fn on_ctrl_c() -> Result<Self, TrainError> {
        let flag = StopFlag::new();
        let handler = flag.clone();
        ctrlc::set_handler(move || {
            if handler.request() {
                eprintln!("\nsecond interrupt: quitting now, without finishing the iteration");
                std::process::exit(130);
            }
            eprintln!(
                "\ninterrupted: finishing the iteration in progress, then stopping (interrupt again to quit now)"
            );
        })
        .map_err(|e| TrainError::Setup(format!("cannot catch Ctrl-C: {e}")))?;
        Ok(flag)
    }
}

/// Checkpoints of a run: where, how often, and the caller's metadata to keep in each.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct Checkpointing {
    /// The file, rewritten atomically each time (see [`Trainer::save_checkpoint`]).
    pub path: PathBuf,
    /// Every this many iterations (counted from the start of the run, not of this call), at the
    /// end of the run and when it stops early. At least 1.
    pub every: usize,
    /// The caller's entries (`user.*` in the file, [`crate::checkpoint::Checkpoint::user_metadata`]);
    /// the loop adds `timesteps`, the env steps done when the file was written.
    pub metadata: BTreeMap<String, String>,
}

impl Checkpointing {
    /// Checkpoints to `path` every `every` iterations, without metadata of the caller's.
    pub fn new(path: impl AsRef<Path>, every: usize) -> Self {
        Checkpointing { path: path.as_ref().to_path_buf(), every, metadata: BTreeMap::new() }
    }

    /// The same, keeping `metadata` in each file.
    pub fn with_metadata(mut self, metadata: BTreeMap<String, String>) -> Self {
        self.metadata = metadata;
        self
    }
}

/// How [`Trainer::run_to_end`] runs: start from `RunOptions::default()` and add what you need.
#[derive(Debug, Clone, Default)]
#[non_exhaustive]
pub struct RunOptions {
    /// Checkpoints (`None`: none).
    pub checkpoint: Option<Checkpointing>,
    /// A flag that stops the run after the iteration in progress (`None`: only an observer can).
    pub stop: Option<StopFlag>,
}

impl RunOptions {
    /// Checkpoints as `c` says.
    pub fn checkpoint(mut self, c: Checkpointing) -> Self {
        self.checkpoint = Some(c);
        self
    }

    /// Stops when `flag` is raised.
    pub fn stop_on(mut self, flag: StopFlag) -> Self {
        self.stop = Some(flag);
        self
    }
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum RunEnd {
    /// Every planned iteration ran, and the observers were finished ([`Observer::finish`]).
    Finished,
    /// Stopped on request after `iteration`, before the planned end. The observers were not
    /// finished; the checkpoint (if any) holds the state after `iteration`, so that a trainer
    /// loaded from it goes on exactly.
    Stopped {
        /// The last iteration run.
        iteration: usize,
        /// The checkpoint written at the stop, if checkpointing.
        checkpoint: Option<PathBuf>,
    },
}

impl<E, P, V> Trainer<E, P, V>
where
    E: GoalEnv + Send,
    P: Policy + Persist + Send,
    V: ValueFn + Persist + Send,
{
    /// Runs to the planned end ([`Trainer::planned_iterations`]; from wherever the trainer is, so
    /// a trainer loaded from a checkpoint continues its run), handing each iteration's stats to
    /// `observer` ([`Observer::control`] may ask to stop), and checkpointing and stopping as
    /// `opts` says.
    ///
    /// Errors before the first iteration if `opts.checkpoint.every` is 0. An error of an
    /// iteration, an observer or a checkpoint ends the run with that error (an earlier
    /// checkpoint stays as it was).
    ///
    /// The models must be [`Persist`] (the crate's reference networks are); others run with
    /// [`Trainer::run`].
    ///
    /// ```no_run
    /// # use hippo_rl::{observe::Observer, trainer::{Checkpointing, RunEnd, RunOptions, StopFlag}};
    /// # fn go<E: hippo_rl::GoalEnv + Send>(mut trainer: hippo_rl::Trainer<E, hippo_rl::nn::GaussianPolicy, hippo_rl::nn::ValueNet>, observer: &mut dyn Observer) -> Result<(), hippo_rl::TrainError> {
    /// let opts = RunOptions::default()
    ///     .checkpoint(Checkpointing::new("run/checkpoint.safetensors", 10))
    ///     .stop_on(StopFlag::on_ctrl_c()?); // feature `ctrlc`, on by default
    /// match trainer.run_to_end(&opts, observer)? {
    ///     RunEnd::Stopped { iteration, .. } => eprintln!("stopped after iteration {iteration}"),
    ///     _ => eprintln!("done"),
    /// }
    /// # Ok(()) }
    /// ```
    pub fn run_to_end(&mut self, opts: &RunOptions, observer: &mut dyn Observer) -> Result<RunEnd, TrainError> {
        if let Some(c) = &opts.checkpoint
            && c.every == 0
        {
            return Err(TrainError::Setup("checkpointing every 0 iterations: give at least 1".into()));
        }
        let planned = self.planned_iterations();
        let mut last = None;
        while self.iteration() < planned {
            let st = self.train_iteration()?;
            let flow = observer.control(&st)?;
            let asked = flow.is_break() || opts.stop.as_ref().is_some_and(StopFlag::is_requested);
            let stop = asked && st.iteration < planned;
            let mut written = None;
            if let Some(c) = &opts.checkpoint
                && (st.iteration.is_multiple_of(c.every) || st.iteration == planned || stop)
            {
                let mut user = c.metadata.clone();
                user.insert("timesteps".to_string(), self.timesteps().to_string());
                self.save_checkpoint(&c.path, &user)?;
                written = Some(c.path.clone());
            }
            if stop {
                return Ok(RunEnd::Stopped { iteration: st.iteration, checkpoint: written });
            }
            last = Some(st);
        }
        observer.finish(last.as_ref())?;
        Ok(RunEnd::Finished)
    }
}

/// An observer that asks to stop once `when` holds for an iteration's stats (e.g. evaluation
/// success at 0.9), handing every iteration on to nothing else.
pub struct StopWhen<F: FnMut(&crate::stats::IterationStats) -> bool>(pub F);

impl<F: FnMut(&crate::stats::IterationStats) -> bool> Observer for StopWhen<F> {
    fn observe(&mut self, _: &crate::stats::IterationStats) -> Result<(), TrainError> {
        Ok(())
    }

    fn control(&mut self, stats: &crate::stats::IterationStats) -> Result<ControlFlow<()>, TrainError> {
        Ok(if (self.0)(stats) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) })
    }
}
