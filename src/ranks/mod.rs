//! Runs over several processes: one scene's tiles shared out among MPI ranks.
//!
//! - [`comm`]: the collectives a run needs (MPI's, behind the `mpi` cargo feature), and their cost;
//! - [`partition`]: which rank owns a tile (runs of the Morton curve, balanced by active voxels);
//! - [`decomposition`]: a rank's owned tiles, its ring of ghost tiles and the exchange that keeps
//!   them current; it is the distributed [`crate::grid::Halo`].
//!
//! Nothing here knows about liquids: the simulation moves its fields through these.

pub mod chunked;
pub mod comm;
pub mod decomposition;
pub mod partition;

pub use comm::{Alone, Comm, Counted, TrafficTotals, TIMED_OUT};
pub use decomposition::{
    Carried, Decomposition, Layout, Relocation, PARTICLE_WEIGHT, REBALANCE_ABOVE,
};
pub use partition::{imbalance, morton, Partition};

use std::sync::Arc;

/// The rank count a launcher started this process with, read from the variables it sets for
/// each rank it starts (OpenMPI's mpirun, MPICH's mpiexec); `None` when started on its own (a
/// batch script's own variables, such as Slurm's task count, do not count).
pub fn launched_ranks() -> Option<usize> {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE"]
        .iter()
        .find_map(|k| std::env::var(k).ok()?.parse().ok())
}

/// Joins the run's other ranks when a launcher started this process with more than one.
///
/// `Ok(None)` for a run of one process; an error when started with several ranks by a binary
/// built without the `mpi` feature (each would run the whole scene on its own).
pub fn join() -> Result<Option<Arc<dyn Comm>>, String> {
    match launched_ranks() {
        None | Some(0) | Some(1) => Ok(None),
        Some(n) => connect(n),
    }
}

#[cfg(feature = "mpi")]
fn connect(_n: usize) -> Result<Option<Arc<dyn Comm>>, String> {
    match comm::Mpi::init() {
        // Messages of any size: MPI counts in 32 bits.
        Some(m) => Ok(Some(Arc::new(chunked::Chunked::new(Arc::new(m), None)?))),
        None => Err("MPI could not be initialised".into()),
    }
}

#[cfg(not(feature = "mpi"))]
fn connect(n: usize) -> Result<Option<Arc<dyn Comm>>, String> {
    Err(format!(
        "started as one of {n} ranks, but this exnb was built without MPI; rebuild it with \
         `cargo build --release --features mpi` (needs OpenMPI: apt-get install libopenmpi-dev \
         openmpi-bin) or run it without mpirun"
    ))
}
