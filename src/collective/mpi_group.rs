//! [`Mpi`]: the group of the processes of an MPI job (feature `mpi`, the `mpi` crate over the
//! system's MPI library).

use super::{Collective, CollectiveError, check_out};
use mpi::Threading;
use mpi::topology::SimpleCommunicator;
use mpi::traits::{Communicator, CommunicatorCollectives, Root};
use std::sync::Mutex;

/// The processes of an MPI job (`MPI_COMM_WORLD`) as a [`Collective`]: start the same program
/// under `mpirun -np K` (or `srun`), and each process is one rank.
///
/// [`Mpi::init`] initialises MPI, once per process; dropping the last handle finalises it (so keep
/// it, or the trainer that holds it, until the end of the program, and drop it on the thread
/// that made it). The operations are the ones every [`Collective`] has, built on `MPI_Allgather`
/// and `MPI_Bcast` so that sums are still taken in rank order by every rank: a job gives the
/// same numbers whatever reduction tree the MPI library would have used. Before each exchange the
/// ranks compare their buffer lengths, so ranks that are out of step fail with
/// [`CollectiveError::LengthMismatch`] instead of reading each other's data wrongly.
///
/// ```no_run
/// use hippo_rl::collective::{Collective, Mpi};
///
/// let group = Mpi::init()?;
/// println!("rank {} of {}", group.rank(), group.size());
/// # Ok::<(), hippo_rl::collective::CollectiveError>(())
/// ```
pub struct Mpi {
    // the communicator is used under the lock only: MPI_THREAD_SERIALIZED asks no more
    world: Mutex<SimpleCommunicator>,
    rank: usize,
    size: usize,
    // finalises MPI when dropped; declared last, so it goes after the communicator
    _universe: mpi::environment::Universe,
}

// SAFETY: MPI is initialised at `MPI_THREAD_SERIALIZED` or above (`init` refuses a library that
// offers less), which allows MPI calls from any thread provided no two are concurrent. Every call
// this type makes goes through `world`'s mutex, so none are. The universe is only dropped (MPI
// finalised) when the last owner drops the value.
unsafe impl Send for Mpi {}
// SAFETY: as above: shared references reach the communicator only under the mutex.
unsafe impl Sync for Mpi {}

impl std::fmt::Debug for Mpi {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mpi").field("rank", &self.rank).field("size", &self.size).finish()
    }
}

impl Mpi {
    /// Initialises MPI for this process and returns its rank in the job (all of
    /// `MPI_COMM_WORLD`). Fails with [`CollectiveError::Backend`] when MPI was initialised before
    /// in this process, or when the library cannot call MPI from more than one thread
    /// (`MPI_THREAD_SERIALIZED`), which the trainer needs since its actors may run on threads.
    pub fn init() -> Result<Mpi, CollectiveError> {
        let (universe, level) = mpi::initialize_with_threading(Threading::Serialized).ok_or_else(|| {
            CollectiveError::Backend("MPI is already initialised in this process (call Mpi::init once)".into())
        })?;
        if level < Threading::Serialized {
            return Err(CollectiveError::Backend(format!(
                "the MPI library offers thread level {level:?}; Serialized or above is needed"
            )));
        }
        let world = universe.world();
        let (rank, size) = (world.rank() as usize, world.size() as usize);
        Ok(Mpi { world: Mutex::new(world), rank, size, _universe: universe })
    }

    fn comm(&self) -> Result<std::sync::MutexGuard<'_, SimpleCommunicator>, CollectiveError> {
        self.world.lock().map_err(|_| CollectiveError::Backend("a thread panicked inside an MPI call".into()))
    }

    /// Every rank's length, compared with rank 0's, on every rank (a collective call itself).
    fn same_length(&self, world: &SimpleCommunicator, op: &'static str, len: usize) -> Result<(), CollectiveError> {
        let mut all = vec![0u64; self.size];
        world.all_gather_into(&(len as u64), &mut all[..]);
        match all.iter().position(|&n| n != all[0]) {
            None => Ok(()),
            Some(rank) => {
                Err(CollectiveError::LengthMismatch { op, rank, expected: all[0] as usize, got: all[rank] as usize })
            }
        }
    }

    /// Ends the whole job at once (`MPI_Abort`), for a rank that cannot go on while the others
    /// would wait on it forever. Prints `why`, naming this rank, first.
    pub fn abort(&self, why: &str, code: i32) -> ! {
        eprintln!("rank {} of {}: {why}; aborting the MPI job", self.rank, self.size);
        match self.world.lock() {
            Ok(w) => w.abort(code),
            Err(p) => p.into_inner().abort(code),
        }
    }
}

impl Collective for Mpi {
    fn rank(&self) -> usize {
        self.rank
    }

    fn size(&self) -> usize {
        self.size
    }

    fn all_gather(&self, local: &[f64], out: &mut [f64]) -> Result<(), CollectiveError> {
        let world = self.comm()?;
        self.same_length(&world, "all_gather", local.len())?;
        // checked after the collective length check, so that every rank takes part in it
        check_out("all_gather", self.size * local.len(), out.len())?;
        if !local.is_empty() {
            world.all_gather_into(local, out);
        }
        Ok(())
    }

    fn broadcast(&self, buf: &mut [f64]) -> Result<(), CollectiveError> {
        let world = self.comm()?;
        self.same_length(&world, "broadcast", buf.len())?;
        if !buf.is_empty() {
            world.process_at_rank(0).broadcast_into(buf);
        }
        Ok(())
    }
}
