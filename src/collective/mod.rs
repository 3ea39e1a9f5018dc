//! Collective operations for data-parallel training: `K` processes (ranks), each with its own
//! actors, that train one model together (see `docs/distributed.md`).
//!
//! A [`Collective`] is the group a trainer belongs to ([`crate::Trainer::with_collective`]). It
//! offers the few operations the trainer needs, all on `f64` buffers and all *deterministic*:
//! every rank contributes a buffer of the same length, and a reduction is always an all-gather
//! followed by a sum taken in rank order `0, 1, ..., K - 1` on every rank. The result is then
//! bit-identical on every rank and from one run to the next, whatever tree a communication
//! library would have reduced in.
//!
//! - [`Local`]: the group of one (what a trainer without a collective behaves as).
//! - [`ThreadGroup`]: `K` ranks inside one process, as threads; for tests and for simulating a
//!   distributed run on one machine.
//! - `Mpi` (feature `mpi`): the processes of an MPI job, one rank each (`mpirun -np K`).
//!
//! Every rank must make the same sequence of calls with the same buffer lengths; a call whose
//! lengths disagree between ranks fails on every rank with [`CollectiveError::LengthMismatch`].
//!
//! ```
//! use hippo_rl::collective::{Collective, ThreadGroup};
//!
//! // two ranks, each on its own thread, sum their buffers in rank order
//! let sums: Vec<Vec<f64>> = std::thread::scope(|s| {
//!     let handles: Vec<_> = ThreadGroup::ranks(2)
//!         .into_iter()
//!         .map(|rank| {
//!             s.spawn(move || {
//!                 let local = [rank.rank() as f64 + 1.0, 10.0];
//!                 let mut sum = [0.0; 2];
//!                 rank.gather_sum_in_rank_order(&local, &mut sum)?;
//!                 Ok::<_, hippo_rl::collective::CollectiveError>(sum.to_vec())
//!             })
//!         })
//!         .collect();
//!     handles.into_iter().map(|h| h.join().unwrap()).collect::<Result<_, _>>()
//! })?;
//! assert_eq!(sums, [[3.0, 20.0], [3.0, 20.0]]);
//! # Ok::<(), hippo_rl::collective::CollectiveError>(())
//! ```

use std::sync::{Arc, Condvar, Mutex, MutexGuard};

#[cfg(feature = "mpi")]
mod mpi_group;
#[cfg(feature = "mpi")]
pub use mpi_group::Mpi;

/// What can go wrong in a collective operation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CollectiveError {
    /// An output buffer does not have the length the operation needs.
    #[error("{op}: the output buffer holds {got} values, {expected} are needed")]
    OutputLength {
        /// The operation.
        op: &'static str,
        /// Values needed.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// The ranks contributed buffers of different lengths (they are out of step).
    #[error(
        "{op}: rank {rank} contributed {got} values where rank 0 contributed {expected}: the ranks are out of step"
    )]
    LengthMismatch {
        /// The operation.
        op: &'static str,
        /// The first rank that disagrees with rank 0.
        rank: usize,
        /// Rank 0's length.
        expected: usize,
        /// That rank's length.
        got: usize,
    },
    /// A rank left the group (it was dropped, or its thread panicked) while others wait on it.
    #[error("a rank left the group: the collective operation cannot complete")]
    Disconnected,
    /// The communication library failed.
    #[error("the collective backend failed: {0}")]
    Backend(String),
}

/// A group of ranks that run the same program and exchange `f64` buffers (see the
/// [module documentation](self)).
///
/// Implementations must make [`Collective::all_gather`] and [`Collective::broadcast`] blocking
/// and collective: every rank of the group calls them in the same order.
pub trait Collective: std::fmt::Debug {
    /// This process's rank, `0..size()`.
    fn rank(&self) -> usize;

    /// Number of ranks in the group (at least 1).
    fn size(&self) -> usize;

    /// Every rank's `local` (all of the same length `n`), one after another in rank order, into
    /// `out` (`size() * n` values), on every rank.
    fn all_gather(&self, local: &[f64], out: &mut [f64]) -> Result<(), CollectiveError>;

    /// Rank 0's `buf` into `buf` on every rank (every rank passes a buffer of the same length).
    fn broadcast(&self, buf: &mut [f64]) -> Result<(), CollectiveError>;

    /// The element-wise sum of every rank's `local` into `out` (of the same length), taken in rank
    /// order: `((local_0 + local_1) + local_2) + ...`. The result is bit-identical on every rank.
    /// With one rank, `out` is a copy of `local`.
    fn gather_sum_in_rank_order(&self, local: &[f64], out: &mut [f64]) -> Result<(), CollectiveError> {
        let n = local.len();
        if out.len() != n {
            return Err(CollectiveError::OutputLength { op: "gather_sum_in_rank_order", expected: n, got: out.len() });
        }
        if self.size() == 1 {
            out.copy_from_slice(local);
            return Ok(());
        }
        let mut all = vec![0.0; n * self.size()];
        self.all_gather(local, &mut all)?;
        sum_in_rank_order(&all, out);
        Ok(())
    }
}

/// Sums the rank-ordered rows of `all` (`out.len()` values each) into `out`, row 0 first.
fn sum_in_rank_order(all: &[f64], out: &mut [f64]) {
    let n = out.len();
    let mut rows = all.chunks_exact(n.max(1));
    match rows.next() {
        Some(first) if n > 0 => out.copy_from_slice(first),
        _ => return,
    }
    for row in rows {
        for (o, &x) in out.iter_mut().zip(row) {
            *o += x;
        }
    }
}

fn check_out(op: &'static str, expected: usize, got: usize) -> Result<(), CollectiveError> {
    if expected == got { Ok(()) } else { Err(CollectiveError::OutputLength { op, expected, got }) }
}

/// The group of one process: rank 0 of size 1, every operation a copy.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Local;

impl Collective for Local {
    fn rank(&self) -> usize {
        0
    }

    fn size(&self) -> usize {
        1
    }

    fn all_gather(&self, local: &[f64], out: &mut [f64]) -> Result<(), CollectiveError> {
        check_out("all_gather", local.len(), out.len())?;
        out.copy_from_slice(local);
        Ok(())
    }

    fn broadcast(&self, _buf: &mut [f64]) -> Result<(), CollectiveError> {
        Ok(())
    }
}

/// `K` ranks inside one process, one per thread: [`ThreadGroup::ranks`] gives the ranks, each
/// thread takes one and uses it as its [`Collective`].
///
/// Every operation meets all ranks at a barrier, so each rank must run on its own thread. When a
/// rank is dropped (its thread ended or panicked), operations that wait on it fail with
/// [`CollectiveError::Disconnected`] instead of waiting for ever.
#[derive(Debug)]
pub struct ThreadGroup {
    rank: usize,
    shared: Arc<Shared>,
}

#[derive(Debug)]
struct Shared {
    size: usize,
    state: Mutex<State>,
    turn: Condvar,
}

#[derive(Debug)]
struct State {
    /// Each rank's contribution to the operation under way.
    slots: Vec<Vec<f64>>,
    /// Ranks at the barrier.
    arrived: usize,
    /// Barriers passed so far.
    generation: u64,
    /// A rank was dropped.
    broken: bool,
}

impl ThreadGroup {
    /// The `size` ranks of a new group, rank 0 first (`size` 0 is taken as 1): give each to its
    /// own thread.
    pub fn ranks(size: usize) -> Vec<ThreadGroup> {
        let size = size.max(1);
        let shared = Arc::new(Shared {
            size,
            state: Mutex::new(State { slots: vec![Vec::new(); size], arrived: 0, generation: 0, broken: false }),
            turn: Condvar::new(),
        });
        (0..size).map(|rank| ThreadGroup { rank, shared: Arc::clone(&shared) }).collect()
    }

    fn lock(&self) -> Result<MutexGuard<'_, State>, CollectiveError> {
        // the lock is only held by this module's code, which does not panic while holding it
        self.shared.state.lock().map_err(|_| CollectiveError::Disconnected)
    }

    /// Waits until every rank has arrived.
    fn barrier<'a>(&'a self, mut st: MutexGuard<'a, State>) -> Result<MutexGuard<'a, State>, CollectiveError> {
        if st.broken {
            return Err(CollectiveError::Disconnected);
        }
        st.arrived += 1;
        if st.arrived == self.shared.size {
            st.arrived = 0;
            st.generation += 1;
            self.shared.turn.notify_all();
            return Ok(st);
        }
        let generation = st.generation;
        while st.generation == generation {
            if st.broken {
                return Err(CollectiveError::Disconnected);
            }
            st = self.shared.turn.wait(st).map_err(|_| CollectiveError::Disconnected)?;
        }
        Ok(st)
    }

    /// Puts `local` in this rank's slot, waits for every rank, runs `read` on all the slots, and
    /// waits again so that no slot is overwritten before every rank has read it.
    fn exchange<R>(
        &self,
        op: &'static str,
        local: &[f64],
        read: impl FnOnce(&[Vec<f64>]) -> R,
    ) -> Result<R, CollectiveError> {
        let mut st = self.lock()?;
        st.slots[self.rank].clear();
        st.slots[self.rank].extend_from_slice(local);
        let st = self.barrier(st)?;
        let expected = st.slots[0].len();
        let mismatch = st.slots.iter().position(|s| s.len() != expected);
        let result = match mismatch {
            Some(rank) => Err(CollectiveError::LengthMismatch { op, rank, expected, got: st.slots[rank].len() }),
            None => Ok(read(&st.slots)),
        };
        drop(self.barrier(st)?);
        result
    }
}

impl Drop for ThreadGroup {
    fn drop(&mut self) {
        if let Ok(mut st) = self.shared.state.lock() {
            st.broken = true;
        }
        self.shared.turn.notify_all();
    }
}

impl Collective for ThreadGroup {
    fn rank(&self) -> usize {
        self.rank
    }

    fn size(&self) -> usize {
        self.shared.size
    }

    fn all_gather(&self, local: &[f64], out: &mut [f64]) -> Result<(), CollectiveError> {
        check_out("all_gather", local.len() * self.size(), out.len())?;
        self.exchange("all_gather", local, |slots| {
            for (o, s) in out.chunks_exact_mut(local.len().max(1)).zip(slots) {
                o.copy_from_slice(s);
            }
        })
    }

    fn broadcast(&self, buf: &mut [f64]) -> Result<(), CollectiveError> {
        let local = buf.to_vec();
        self.exchange("broadcast", &local, |slots| buf.copy_from_slice(&slots[0]))
    }

    fn gather_sum_in_rank_order(&self, local: &[f64], out: &mut [f64]) -> Result<(), CollectiveError> {
        check_out("gather_sum_in_rank_order", local.len(), out.len())?;
        self.exchange("gather_sum_in_rank_order", local, |slots| {
            out.copy_from_slice(&slots[0]);
            for s in &slots[1..] {
                for (o, &x) in out.iter_mut().zip(s) {
                    *o += x;
                }
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on_ranks<R: Send>(size: usize, f: impl Fn(ThreadGroup) -> R + Sync) -> Vec<R> {
        std::thread::scope(|s| {
            let hs: Vec<_> = ThreadGroup::ranks(size).into_iter().map(|g| s.spawn(|| f(g))).collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        })
    }

    #[test]
    fn the_sum_is_taken_in_rank_order_on_every_rank() {
        // in rank order ((1 + 1e16) + 1) - 1e16 = 0; reversed it is 1, starting elsewhere 1 or 2
        let vals = [1.0, 1e16, 1.0, -1e16];
        let sums = on_ranks(4, |g| {
            let mut out = [0.0];
            g.gather_sum_in_rank_order(&[vals[g.rank()]], &mut out).unwrap();
            out[0]
        });
        assert_eq!(sums, [0.0; 4]);
        // the default method (all-gather, then the sum) agrees
        let mut out = [0.0];
        sum_in_rank_order(&vals, &mut out);
        assert_eq!(out, [0.0]);
    }

    #[test]
    fn all_gather_and_broadcast_on_threads() {
        let r = on_ranks(3, |g| {
            let mut all = [0.0; 6];
            g.all_gather(&[g.rank() as f64, 1.0], &mut all).unwrap();
            let mut b = [g.rank() as f64 + 5.0];
            g.broadcast(&mut b).unwrap();
            (all, b[0])
        });
        for (all, b) in r {
            assert_eq!(all, [0.0, 1.0, 1.0, 1.0, 2.0, 1.0]);
            assert_eq!(b, 5.0);
        }
    }

    #[test]
    fn ranks_out_of_step_fail_on_every_rank_and_a_dropped_rank_does_not_hang() {
        let r = on_ranks(2, |g| {
            let local = vec![1.0; 1 + g.rank()];
            let mut out = vec![0.0; local.len()];
            g.gather_sum_in_rank_order(&local, &mut out)
        });
        assert!(r.iter().all(|e| matches!(e, Err(CollectiveError::LengthMismatch { rank: 1, .. }))), "{r:?}");

        let r = on_ranks(2, |g| {
            if g.rank() == 1 {
                return Ok(());
            }
            g.broadcast(&mut [1.0])
        });
        assert_eq!(r[0], Err(CollectiveError::Disconnected));
    }

    #[test]
    fn local_is_the_identity() {
        let mut out = [0.0; 2];
        Local.gather_sum_in_rank_order(&[1.0, 2.0], &mut out).unwrap();
        assert_eq!(out, [1.0, 2.0]);
        assert!(matches!(Local.all_gather(&[1.0], &mut out), Err(CollectiveError::OutputLength { .. })));
    }
}
