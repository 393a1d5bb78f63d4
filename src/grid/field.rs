//! A channel: one 512-value block per slot of a shared [`Topology`], plus a background value.

use super::coord::{tile_of, voxel_offset, Coord, TILE_VOXELS};
use super::neighborhood::Neighborhood;
use super::topology::{Remap, Topology, NO_SLOT};
use rayon::prelude::*;

/// Values on the active tiles of a topology. The field does not own the topology: several fields
/// share one, and the owner keeps them in step by calling [`Field::remap`] whenever it changes.
#[derive(Clone, Debug)]
pub struct Field<T> {
    tiles: Vec<[T; TILE_VOXELS]>,
    background: T,
    /// A block of background values that stands in for missing neighbours.
    background_tile: Box<[T; TILE_VOXELS]>,
}

/// What a field costs in memory.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct FieldMemory {
    /// Allocated bytes of voxel data.
    pub bytes: usize,
    /// Number of tiles stored.
    pub tiles: usize,
}

impl<T: Copy + Send + Sync> Field<T> {
    /// A field on `topology` with every voxel at `background`.
    pub fn new(topology: &Topology, background: T) -> Self {
        Field {
            tiles: vec![[background; TILE_VOXELS]; topology.len()],
            background,
            background_tile: Box::new([background; TILE_VOXELS]),
        }
    }

    /// The value of voxels outside active tiles.
    pub fn background(&self) -> T {
        self.background
    }

    /// Number of tiles stored (equals the topology's length).
    pub fn len(&self) -> usize {
        self.tiles.len()
    }

    /// Whether the field holds no tiles.
    pub fn is_empty(&self) -> bool {
        self.tiles.is_empty()
    }

    /// The block of one slot.
    #[inline(always)]
    pub fn tile(&self, slot: usize) -> &[T; TILE_VOXELS] {
        &self.tiles[slot]
    }

    /// The block of one slot, writable.
    #[inline(always)]
    pub fn tile_mut(&mut self, slot: usize) -> &mut [T; TILE_VOXELS] {
        &mut self.tiles[slot]
    }

    /// All blocks in slot order.
    pub fn tiles(&self) -> &[[T; TILE_VOXELS]] {
        &self.tiles
    }

    /// All blocks in slot order, writable (use `par_iter_mut` for parallel passes).
    pub fn tiles_mut(&mut self) -> &mut [[T; TILE_VOXELS]] {
        &mut self.tiles
    }

    /// The value at voxel `v`. Hashes the tile coordinate: for tests, I/O and rare fallbacks only.
    pub fn get(&self, topology: &Topology, v: Coord) -> T {
        match topology.slot(tile_of(v)) {
            Some(s) => self.tiles[s][voxel_offset(v)],
            None => self.background,
        }
    }

    /// Sets voxel `v` if its tile is active; returns whether it was.
    pub fn set(&mut self, topology: &Topology, v: Coord, value: T) -> bool {
        match topology.slot(tile_of(v)) {
            Some(s) => {
                self.tiles[s][voxel_offset(v)] = value;
                true
            }
            None => false,
        }
    }

    /// A tile's block with its 26 neighbours, missing ones reading as background.
    #[inline]
    pub fn neighborhood<'a>(&'a self, topology: &Topology, slot: usize) -> Neighborhood<'a, T> {
        let row = topology.neighbors(slot);
        let bg: &[T; TILE_VOXELS] = &self.background_tile;
        let mut tiles = [bg; 27];
        for (entry, &s) in tiles.iter_mut().zip(row.iter()) {
            if s != NO_SLOT {
                *entry = &self.tiles[s as usize];
            }
        }
        Neighborhood { tiles }
    }

    /// Carries the field to a new topology: kept tiles keep their values, new tiles start at the
    /// background, released tiles are dropped.
    pub fn remap(&mut self, remap: &Remap) {
        self.remap_with(remap, |_| None);
    }

    /// Like [`Field::remap`], but new tiles are filled by `init(new_slot)` when it returns a block.
    pub fn remap_with(
        &mut self,
        remap: &Remap,
        init: impl Fn(usize) -> Option<[T; TILE_VOXELS]> + Sync,
    ) {
        let bg = self.background;
        let old = &self.tiles;
        let next: Vec<[T; TILE_VOXELS]> = remap
            .old_slot
            .par_iter()
            .enumerate()
            .map(|(s, &o)| {
                if o != NO_SLOT {
                    old[o as usize]
                } else {
                    init(s).unwrap_or([bg; TILE_VOXELS])
                }
            })
            .collect();
        self.tiles = next;
    }

    /// Sets every voxel of every tile to `value`.
    pub fn fill(&mut self, value: T) {
        self.tiles
            .par_iter_mut()
            .for_each(|t| *t = [value; TILE_VOXELS]);
    }

    /// Copies another field's values (same topology) into this one without reallocating.
    pub fn copy_from(&mut self, other: &Field<T>) {
        self.tiles.clear();
        self.tiles.extend_from_slice(&other.tiles);
    }

    /// Allocated bytes.
    pub fn memory(&self) -> FieldMemory {
        FieldMemory {
            bytes: self.tiles.capacity() * std::mem::size_of::<[T; TILE_VOXELS]>()
                + std::mem::size_of::<[T; TILE_VOXELS]>(),
            tiles: self.tiles.len(),
        }
    }
}

/// The least value of a field per tile: a bound on every trilinear sample whose eight voxels lie
/// in a block of tiles (a sample blends its voxels with weights in [0, 1]), so that a caller can
/// skip the samples whose outcome the bound already decides.
pub struct TileMinima {
    least: Vec<f32>,
    background: f32,
}

impl TileMinima {
    /// The least value of each of `field`'s tiles; NaN where a tile holds a NaN (no bound).
    pub fn new(field: &Field<f32>) -> Self {
        let least = field
            .tiles
            .par_iter()
            .map(|t| {
                let (least, nan) = t.iter().fold((f32::INFINITY, false), |(m, nan), &v| {
                    (m.min(v), nan | v.is_nan())
                });
                if nan {
                    f32::NAN
                } else {
                    least
                }
            })
            .collect();
        TileMinima {
            least,
            background: field.background,
        }
    }

    /// The least value over slot `s`'s tile and its 26 neighbours (missing ones read the
    /// background): every voxel of the 3×3×3 block around it is at least this. NaN when any
    /// is NaN.
    pub fn block(&self, topology: &Topology, s: usize) -> f32 {
        let mut least = f32::INFINITY;
        for &n in topology.neighbors(s) {
            let v = match n {
                NO_SLOT => self.background,
                n => self.least[n as usize],
            };
            if v.is_nan() {
                return f32::NAN;
            }
            least = least.min(v);
        }
        least
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn get_set_background_and_remap() {
        let topo = Topology::from_tiles([[0, 0, 0], [1, 0, 0]]);
        let mut f = Field::new(&topo, -1.0f32);
        assert!(f.set(&topo, [9, 2, 3], 5.0));
        assert!(!f.set(&topo, [16, 0, 0], 5.0));
        assert_eq!(f.get(&topo, [9, 2, 3]), 5.0);
        assert_eq!(f.get(&topo, [-1, 0, 0]), -1.0);
        let (next, remap) = topo.rebuild(vec![[1, 0, 0], [-1, 0, 0]], |_| crate::grid::Mask::FULL);
        f.remap(&remap);
        assert_eq!(f.get(&next, [9, 2, 3]), 5.0);
        assert_eq!(f.get(&next, [-3, 0, 0]), -1.0);
        assert_eq!(f.len(), 2);
    }

    #[test]
    fn neighborhood_reads_across_faces() {
        let topo = Topology::from_tiles([[0, 0, 0], [1, 0, 0], [0, -1, 0]]);
        let mut f = Field::new(&topo, 0.0f32);
        f.set(&topo, [8, 3, 4], 1.0);
        f.set(&topo, [2, -1, 7], 2.0);
        let home = topo.slot([0, 0, 0]).unwrap();
        let nb = f.neighborhood(&topo, home);
        assert_eq!(nb.at(8, 3, 4), 1.0);
        assert_eq!(nb.at(2, -1, 7), 2.0);
        assert_eq!(nb.at(-1, 0, 0), 0.0); // missing tile reads background
    }

    /// A tile's block bound is the least voxel over it and its neighbours, missing ones reading
    /// the background, and no bound (NaN) once one of them holds a NaN.
    #[test]
    fn tile_minima_bound_the_block_and_refuse_nan() {
        let topo = Topology::from_tiles([[0, 0, 0], [1, 0, 0], [3, 0, 0]]);
        let mut f = Field::new(&topo, 4.0f32);
        f.set(&topo, [9, 1, 1], 0.5);
        f.set(&topo, [25, 0, 0], -2.0);
        let m = TileMinima::new(&f);
        let slot = |t: Coord| topo.slot(t).unwrap();
        assert_eq!(m.block(&topo, slot([0, 0, 0])), 0.5);
        assert_eq!(m.block(&topo, slot([3, 0, 0])), -2.0);
        f.set(&topo, [3, 3, 3], f32::NAN);
        let m = TileMinima::new(&f);
        assert!(m.block(&topo, slot([1, 0, 0])).is_nan());
        assert_eq!(m.block(&topo, slot([3, 0, 0])), -2.0);
    }
}
