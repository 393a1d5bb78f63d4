//! A process's share of a topology: which slots it computes, how the others (ghost tiles, copies
//! of tiles another process owns) are brought up to date, and reductions over the owned slots in
//! an order that does not depend on how the tiles are shared out.
//!
//! A stage that reads neighbours after writing (a sweep, a two-pass scheme) refreshes between its
//! passes, and every stage leaves the ghost tiles of what it wrote fresh. On one process every slot
//! is owned and nothing is exchanged ([`WholeGrid`]); the distributed share lives in `crate::dist`.

use super::coord::{Coord, TILE_VOXELS};
use super::field::Field;
use super::topology::Topology;

/// The slots this process computes and the exchanges that keep the other slots current.
pub trait Halo: Sync {
    /// Whether this process owns (computes) `slot`; ghost slots are copies of another's.
    fn owns(&self, slot: usize) -> bool;

    /// Overwrites the ghost slots of a per-slot array (`per_slot` consecutive values per slot of
    /// the topology) with their owners' values.
    fn refresh_values(&self, data: &mut [f32], per_slot: usize);

    /// The sum of `parts` (one per slot of `topology`) over every owned slot of every process, added
    /// in the order of the tiles' coordinates: the order one process adds them in.
    fn sum(&self, topology: &Topology, parts: &[f64]) -> f64;

    /// The largest of every process's `local`.
    fn max(&self, local: f64) -> f64;

    /// Whether any process's `local` is true.
    fn any(&self, local: bool) -> bool;

    /// The sum of every process's `local` count.
    fn total(&self, local: u64) -> u64;

    /// Every tile any process proposes (its `mine`), sorted and without duplicates.
    fn union(&self, mine: Vec<Coord>) -> Vec<Coord>;
}

impl dyn Halo + '_ {
    /// Overwrites the ghost tiles of `f` with their owners' values.
    pub fn refresh(&self, f: &mut Field<f32>) {
        self.refresh_values(f.tiles_mut().as_flattened_mut(), TILE_VOXELS);
    }

    /// Whether every process's `local` is true.
    pub fn all(&self, local: bool) -> bool {
        !self.any(!local)
    }
}

/// One process holding every tile: all slots owned, nothing to exchange.
#[derive(Clone, Copy, Debug, Default)]
pub struct WholeGrid;

impl Halo for WholeGrid {
    fn owns(&self, _slot: usize) -> bool {
        true
    }

    fn refresh_values(&self, _data: &mut [f32], _per_slot: usize) {}

    fn sum(&self, _topology: &Topology, parts: &[f64]) -> f64 {
        parts.iter().sum()
    }

    fn max(&self, local: f64) -> f64 {
        local
    }

    fn any(&self, local: bool) -> bool {
        local
    }

    fn total(&self, local: u64) -> u64 {
        local
    }

    fn union(&self, mut mine: Vec<Coord>) -> Vec<Coord> {
        mine.sort_unstable();
        mine.dedup();
        mine
    }
}
