//! The few collective operations a distributed run needs, over byte buffers, and what they cost:
//! bytes sent and the time spent inside them (waiting for the slowest rank and moving the data).
//!
//! Collectives are called from the thread that started the run, between stages, never from rayon
//! workers: MPI runs at its "funneled" threading level (threads exist, only the main one calls).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A group of processes running one scene together.
pub trait Comm: Send + Sync {
    /// This process's rank, from 0.
    fn rank(&self) -> usize;
    /// Number of ranks.
    fn size(&self) -> usize;
    /// Every rank's `mine`, in rank order (on every rank).
    fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>>;
    /// Sends `out[r]` to rank r; returns what each rank sent this one, in rank order.
    fn all_to_all(&self, out: &[Vec<u8>]) -> Vec<Vec<u8>>;
    /// Every rank's `mine` on rank 0 (in rank order); `None` on the others.
    fn gather(&self, mine: &[u8]) -> Option<Vec<Vec<u8>>>;
    /// Sends each `(rank, bytes)` of `to` and receives `len` bytes from each `(rank, len)` of
    /// `from`, talking only to those ranks (a halo refresh's neighbours); returns what was
    /// received, in `from`'s order. Both sides agree on every pair's length. The default goes
    /// through [`Comm::all_to_all`].
    fn exchange(&self, to: &[(usize, &[u8])], from: &[(usize, usize)]) -> Vec<Vec<u8>> {
        let mut out = vec![Vec::new(); self.size()];
        for &(p, b) in to {
            out[p] = b.to_vec();
        }
        let mut got = self.all_to_all(&out);
        from.iter()
            .map(|&(p, _)| std::mem::take(&mut got[p]))
            .collect()
    }
    /// The largest of every rank's value.
    fn max(&self, v: f64) -> f64;
    /// Ends every rank of the run with exit status `code` (a rank that cannot go on must not leave
    /// the others waiting for it).
    fn abort(&self, code: i32) -> !;
}

/// What a rank's collectives cost so far.
#[derive(Debug, Default)]
pub struct Traffic {
    bytes_sent: AtomicU64,
    wait_ns: AtomicU64,
    calls: AtomicU64,
    exchanges: AtomicU64,
    gathered: AtomicU64,
}

/// A snapshot of [`Traffic`].
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct TrafficTotals {
    /// Bytes this rank sent to other ranks.
    pub bytes_sent: u64,
    /// Seconds spent inside collectives.
    pub wait_s: f64,
    /// Collective calls.
    pub calls: u64,
    /// Of those, halo exchanges (each talks only to neighbouring ranks).
    pub exchanges: u64,
    /// Bytes received by all-gathers (reductions in tile order, unions of tiles): what grows
    /// with the whole run rather than with a rank's share.
    pub gathered_bytes: u64,
}

impl Traffic {
    /// Totals so far.
    pub fn totals(&self) -> TrafficTotals {
        TrafficTotals {
            bytes_sent: self.bytes_sent.load(Ordering::Relaxed),
            wait_s: self.wait_ns.load(Ordering::Relaxed) as f64 * 1e-9,
            calls: self.calls.load(Ordering::Relaxed),
            exchanges: self.exchanges.load(Ordering::Relaxed),
            gathered_bytes: self.gathered.load(Ordering::Relaxed),
        }
    }

    fn add(&self, bytes: usize, since: Instant) {
        self.bytes_sent.fetch_add(bytes as u64, Ordering::Relaxed);
        self.wait_ns
            .fetch_add(since.elapsed().as_nanos() as u64, Ordering::Relaxed);
        self.calls.fetch_add(1, Ordering::Relaxed);
    }
}

/// A communicator with its traffic counted, and optionally watched: a collective that waits
/// longer than the timeout for the other ranks (one was stopped, hung or lost its machine) ends
/// the run on every rank instead of spinning forever.
#[derive(Clone)]
pub struct Counted {
    inner: Arc<dyn Comm>,
    traffic: Arc<Traffic>,
    /// When this rank entered the collective it waits in (ns since `epoch`, 0: in none).
    waiting: Arc<AtomicU64>,
    epoch: Instant,
}

/// The exit status of a run ended because a collective waited past its timeout.
pub const TIMED_OUT: i32 = 5;

impl Counted {
    /// Counts the traffic of `inner`.
    pub fn new(inner: Arc<dyn Comm>) -> Counted {
        Counted {
            inner,
            traffic: Arc::new(Traffic::default()),
            waiting: Arc::new(AtomicU64::new(0)),
            epoch: Instant::now(),
        }
    }

    /// Counts the traffic of `inner` and watches its collectives: one that waits more than
    /// `timeout` seconds ends every rank with status [`TIMED_OUT`] (from a watchdog thread,
    /// which checks a few times a second).
    pub fn watched(inner: Arc<dyn Comm>, timeout: f64) -> Counted {
        let c = Counted::new(inner);
        // Weak: the communicator must drop when the run ends (dropping it finalises MPI).
        let (waiting, epoch) = (Arc::downgrade(&c.waiting), c.epoch);
        let comm = Arc::downgrade(&c.inner);
        let period = Duration::from_secs_f64((timeout / 4.0).clamp(0.05, 1.0));
        std::thread::spawn(move || loop {
            std::thread::sleep(period);
            let Some(since) = waiting.upgrade().map(|w| w.load(Ordering::Relaxed)) else {
                return;
            };
            if since == 0 {
                continue;
            }
            let Some(comm) = comm.upgrade() else {
                return;
            };
            let waited = epoch.elapsed().as_secs_f64() - since as f64 * 1e-9;
            if waited > timeout {
                eprintln!(
                    "exnb: rank {}: waited {waited:.0} s for the other ranks in a collective, past \
                     --collective-timeout {timeout} s (a rank stopped, hung or lost its machine): \
                     ending all {} ranks",
                    comm.rank(),
                    comm.size()
                );
                comm.abort(TIMED_OUT);
            }
        });
        c
    }

    /// Marks this rank as waiting in a collective until the guard drops.
    fn enter(&self) -> Waiting<'_> {
        let now = self.epoch.elapsed().as_nanos().max(1) as u64;
        self.waiting.store(now, Ordering::Relaxed);
        Waiting(&self.waiting)
    }

    /// What the collectives cost so far.
    pub fn traffic(&self) -> TrafficTotals {
        self.traffic.totals()
    }

    /// This rank.
    pub fn rank(&self) -> usize {
        self.inner.rank()
    }

    /// Number of ranks.
    pub fn size(&self) -> usize {
        self.inner.size()
    }

    /// See [`Comm::all_gather`].
    pub fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>> {
        let t0 = Instant::now();
        let r = {
            let _waiting = self.enter();
            self.inner.all_gather(mine)
        };
        self.traffic.add(mine.len() * (self.size() - 1), t0);
        let got: usize = r.iter().map(|b| b.len()).sum();
        self.traffic
            .gathered
            .fetch_add((got - mine.len()) as u64, Ordering::Relaxed);
        r
    }

    /// See [`Comm::all_to_all`].
    pub fn all_to_all(&self, out: &[Vec<u8>]) -> Vec<Vec<u8>> {
        let t0 = Instant::now();
        let r = {
            let _waiting = self.enter();
            self.inner.all_to_all(out)
        };
        let me = self.rank();
        let sent = out
            .iter()
            .enumerate()
            .filter(|(p, _)| *p != me)
            .map(|(_, b)| b.len())
            .sum();
        self.traffic.add(sent, t0);
        r
    }

    /// See [`Comm::exchange`].
    pub fn exchange(&self, to: &[(usize, &[u8])], from: &[(usize, usize)]) -> Vec<Vec<u8>> {
        let t0 = Instant::now();
        let r = {
            let _waiting = self.enter();
            self.inner.exchange(to, from)
        };
        let me = self.rank();
        let sent = to
            .iter()
            .filter(|(p, _)| *p != me)
            .map(|(_, b)| b.len())
            .sum();
        self.traffic.add(sent, t0);
        self.traffic.exchanges.fetch_add(1, Ordering::Relaxed);
        r
    }

    /// See [`Comm::gather`].
    pub fn gather(&self, mine: &[u8]) -> Option<Vec<Vec<u8>>> {
        let t0 = Instant::now();
        let r = {
            let _waiting = self.enter();
            self.inner.gather(mine)
        };
        let sent = if self.rank() == 0 { 0 } else { mine.len() };
        self.traffic.add(sent, t0);
        r
    }

    /// See [`Comm::max`].
    pub fn max(&self, v: f64) -> f64 {
        let t0 = Instant::now();
        let r = {
            let _waiting = self.enter();
            self.inner.max(v)
        };
        self.traffic.add(8 * (self.size() - 1), t0);
        r
    }

    /// See [`Comm::abort`].
    pub fn abort(&self, code: i32) -> ! {
        self.inner.abort(code)
    }
}

/// A collective in progress (see [`Counted::enter`]).
struct Waiting<'a>(&'a AtomicU64);

impl Drop for Waiting<'_> {
    fn drop(&mut self) {
        self.0.store(0, Ordering::Relaxed);
    }
}

/// A run of one process (a communicator of size 1), for tests of the distributed code paths.
#[derive(Clone, Copy, Debug, Default)]
pub struct Alone;

impl Comm for Alone {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>> {
        vec![mine.to_vec()]
    }
    fn all_to_all(&self, out: &[Vec<u8>]) -> Vec<Vec<u8>> {
        out.to_vec()
    }
    fn gather(&self, mine: &[u8]) -> Option<Vec<Vec<u8>>> {
        Some(vec![mine.to_vec()])
    }
    fn max(&self, v: f64) -> f64 {
        v
    }
    fn abort(&self, code: i32) -> ! {
        std::process::exit(code)
    }
}

#[cfg(feature = "mpi")]
pub use mpi_comm::Mpi;

#[cfg(feature = "mpi")]
mod mpi_comm {
    use super::Comm;
    use mpi::datatype::{Partition, PartitionMut};
    use mpi::topology::{Communicator, SimpleCommunicator};
    use mpi::traits::*;
    use mpi::Count;

    /// MPI's world communicator.
    pub struct Mpi {
        // Kept for the life of the run: dropping it finalises MPI.
        _universe: mpi::environment::Universe,
        world: SimpleCommunicator,
    }

    // SAFETY: MPI is initialised at the funneled level and exnb calls it only from the thread
    // that started the run (between stages, never from rayon workers, which only read which
    // tiles a rank owns); the communicator is shared only so that the simulation state that
    // holds it can be `Send + Sync`.
    unsafe impl Send for Mpi {}
    unsafe impl Sync for Mpi {}

    impl Mpi {
        /// Initialises MPI at the funneled threading level; `None` if it was initialised
        /// already or cannot give that level.
        pub fn init() -> Option<Mpi> {
            let (universe, level) =
                mpi::initialize_with_threading(mpi::environment::Threading::Funneled)?;
            if level < mpi::environment::Threading::Funneled {
                return None;
            }
            let world = universe.world();
            Some(Mpi {
                _universe: universe,
                world,
            })
        }
    }

    fn count(n: usize) -> Count {
        Count::try_from(n).unwrap_or_else(|_| {
            eprintln!("exnb: a message of {n} bytes is more than MPI's 2 GiB limit");
            std::process::abort()
        })
    }

    fn displacements(counts: &[Count]) -> Vec<Count> {
        let mut d = Vec::with_capacity(counts.len());
        let mut at: i64 = 0;
        for &c in counts {
            d.push(count(at as usize));
            at += c as i64;
        }
        d
    }

    /// A buffer of `n` bytes and one more: an empty Vec's pointer is 0x1, which OpenMPI reads as
    /// `MPI_IN_PLACE`.
    fn buffer(n: usize) -> Vec<u8> {
        vec![0u8; n + 1]
    }

    /// `data` with one byte more (see [`buffer`]).
    fn padded(data: &[u8]) -> Vec<u8> {
        let mut v = Vec::with_capacity(data.len() + 1);
        v.extend_from_slice(data);
        v.push(0);
        v
    }

    fn split(buf: Vec<u8>, counts: &[Count]) -> Vec<Vec<u8>> {
        let mut out = Vec::with_capacity(counts.len());
        let mut at = 0usize;
        for &c in counts {
            out.push(buf[at..at + c as usize].to_vec());
            at += c as usize;
        }
        out
    }

    impl Comm for Mpi {
        fn rank(&self) -> usize {
            self.world.rank() as usize
        }

        fn size(&self) -> usize {
            self.world.size() as usize
        }

        fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>> {
            let n = self.size();
            let mut counts = vec![0 as Count; n];
            self.world
                .all_gather_into(&count(mine.len()), &mut counts[..]);
            let displs = displacements(&counts);
            let total: usize = counts.iter().map(|&c| c as usize).sum();
            let mut buf = buffer(total);
            let mine = padded(mine);
            {
                let mut part = PartitionMut::new(&mut buf[..], &counts[..], &displs[..]);
                self.world
                    .all_gather_varcount_into(&mine[..mine.len() - 1], &mut part);
            }
            split(buf, &counts)
        }

        fn all_to_all(&self, out: &[Vec<u8>]) -> Vec<Vec<u8>> {
            let send_counts: Vec<Count> = out.iter().map(|b| count(b.len())).collect();
            let mut recv_counts = vec![0 as Count; self.size()];
            self.world
                .all_to_all_into(&send_counts[..], &mut recv_counts[..]);
            let send: Vec<u8> = padded(&out.concat());
            let send_displs = displacements(&send_counts);
            let recv_displs = displacements(&recv_counts);
            let total: usize = recv_counts.iter().map(|&c| c as usize).sum();
            let mut buf = buffer(total);
            {
                let part = Partition::new(&send[..], &send_counts[..], &send_displs[..]);
                let mut into = PartitionMut::new(&mut buf[..], &recv_counts[..], &recv_displs[..]);
                self.world.all_to_all_varcount_into(&part, &mut into);
            }
            split(buf, &recv_counts)
        }

        fn gather(&self, mine: &[u8]) -> Option<Vec<Vec<u8>>> {
            let root = self.world.process_at_rank(0);
            let n = count(mine.len());
            if self.rank() == 0 {
                let mut counts = vec![0 as Count; self.size()];
                root.gather_into_root(&n, &mut counts[..]);
                let displs = displacements(&counts);
                let total: usize = counts.iter().map(|&c| c as usize).sum();
                let mut buf = buffer(total);
                let mine = padded(mine);
                {
                    let mut part = PartitionMut::new(&mut buf[..], &counts[..], &displs[..]);
                    root.gather_varcount_into_root(&mine[..mine.len() - 1], &mut part);
                }
                Some(split(buf, &counts))
            } else {
                root.gather_into(&n);
                let mine = padded(mine);
                root.gather_varcount_into(&mine[..mine.len() - 1]);
                None
            }
        }

        fn exchange(&self, to: &[(usize, &[u8])], from: &[(usize, usize)]) -> Vec<Vec<u8>> {
            // Empty messages are skipped on both sides (their lengths agree), which also keeps
            // an empty slice's dangling pointer away from MPI.
            let mut got: Vec<Vec<u8>> = from.iter().map(|&(_, n)| vec![0u8; n]).collect();
            mpi::request::scope(|scope| {
                let mut pending = Vec::new();
                for (buf, &(p, n)) in got.iter_mut().zip(from) {
                    if n > 0 {
                        let source = self.world.process_at_rank(p as i32);
                        pending.push(source.immediate_receive_into(scope, &mut buf[..]));
                    }
                }
                let mut sends = Vec::new();
                for &(p, b) in to {
                    if !b.is_empty() {
                        let dest = self.world.process_at_rank(p as i32);
                        sends.push(dest.immediate_send(scope, b));
                    }
                }
                for r in pending {
                    r.wait();
                }
                for r in sends {
                    r.wait();
                }
            });
            got
        }

        fn max(&self, v: f64) -> f64 {
            let mut out = 0.0f64;
            self.world
                .all_reduce_into(&v, &mut out, mpi::collective::SystemOperation::max());
            out
        }

        fn abort(&self, code: i32) -> ! {
            self.world.abort(code)
        }
    }
}
