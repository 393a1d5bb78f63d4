//! Which tiles exist: a hashbrown map from tile coordinate to dense slot, the slots' coordinates in
//! sorted order, the 27-neighbour slot table and the per-tile active-voxel masks.

use super::coord::Coord;
use super::mask::Mask;
use crate::vec3::add;
use hashbrown::HashMap;
use rayon::prelude::*;

/// Marks a missing neighbour in the neighbour table and in a [`Remap`].
pub const NO_SLOT: u32 = u32::MAX;

/// The set of active tiles shared by every field of a grid.
///
/// Slots are assigned in lexicographic (x, y, z) order of tile coordinates, so the layout (and every
/// per-slot reduction) depends only on the set of tiles, never on how or by how many threads it was
/// built.
#[derive(Clone, Debug, Default)]
pub struct Topology {
    map: HashMap<Coord, u32>,
    coords: Vec<Coord>,
    neighbors: Vec<[u32; 27]>,
    active: Vec<Mask>,
}

/// How the slots of a new topology relate to those of the old one: `old_slot[new]` is the old slot
/// holding the same tile, or [`NO_SLOT`] for a tile that is new.
#[derive(Clone, Debug)]
pub struct Remap {
    /// Per new slot, the old slot of the same tile, or [`NO_SLOT`].
    pub old_slot: Vec<u32>,
}

impl Remap {
    /// The new slots whose tiles did not exist before.
    pub fn new_slots(&self) -> impl Iterator<Item = usize> + '_ {
        self.old_slot
            .iter()
            .enumerate()
            .filter(|(_, &o)| o == NO_SLOT)
            .map(|(s, _)| s)
    }
}

/// What a topology costs in memory.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct TopologyMemory {
    /// The hash map from tile coordinate to slot (its allocated capacity).
    pub map_bytes: usize,
    /// Tile coordinates, neighbour table and active masks.
    pub table_bytes: usize,
}

impl TopologyMemory {
    /// Total bytes.
    pub fn total(&self) -> usize {
        self.map_bytes + self.table_bytes
    }
}

impl Topology {
    /// A topology without tiles.
    pub fn empty() -> Self {
        Self::default()
    }

    /// Builds a topology from any collection of tile coordinates (duplicates are merged); every voxel
    /// of every tile is active.
    pub fn from_tiles(tiles: impl IntoIterator<Item = Coord>) -> Self {
        Self::build(tiles.into_iter().collect(), |_| Mask::FULL)
    }

    /// Builds a topology whose per-tile active voxel masks come from `active`.
    pub fn build(mut tiles: Vec<Coord>, active: impl Fn(Coord) -> Mask + Sync) -> Self {
        tiles.par_sort_unstable();
        tiles.dedup();
        let mut map = HashMap::with_capacity(tiles.len());
        for (slot, &t) in tiles.iter().enumerate() {
            map.insert(t, slot as u32);
        }
        let neighbors = tiles
            .par_iter()
            .map(|&t| {
                let mut row = [NO_SLOT; 27];
                for (n, entry) in row.iter_mut().enumerate() {
                    let d = neighbor_offset(n);
                    let c = add(t, d);
                    if let Some(&s) = map.get(&c) {
                        *entry = s;
                    }
                }
                row
            })
            .collect();
        let active = tiles.par_iter().map(|&t| active(t)).collect();
        Topology {
            map,
            coords: tiles,
            neighbors,
            active,
        }
    }

    /// A new topology holding `tiles`, with the remap that carries fields across.
    pub fn rebuild(
        &self,
        tiles: Vec<Coord>,
        active: impl Fn(Coord) -> Mask + Sync,
    ) -> (Topology, Remap) {
        let next = Topology::build(tiles, active);
        let old_slot = next
            .coords
            .par_iter()
            .map(|t| self.map.get(t).copied().unwrap_or(NO_SLOT))
            .collect();
        (next, Remap { old_slot })
    }

    /// Number of tiles (slots).
    pub fn len(&self) -> usize {
        self.coords.len()
    }

    /// Whether there are no tiles.
    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    /// The slot of tile `t`, if it is active. This hashes: keep it out of inner loops.
    #[inline]
    pub fn slot(&self, t: Coord) -> Option<usize> {
        self.map.get(&t).map(|&s| s as usize)
    }

    /// Whether tile `t` is active.
    pub fn contains(&self, t: Coord) -> bool {
        self.map.contains_key(&t)
    }

    /// Tile coordinate of a slot.
    #[inline]
    pub fn coord(&self, slot: usize) -> Coord {
        self.coords[slot]
    }

    /// All tile coordinates in slot order.
    pub fn coords(&self) -> &[Coord] {
        &self.coords
    }

    /// The 27 neighbour slots of `slot` (index from [`super::neighbor_index`]; 13 is the slot itself).
    #[inline]
    pub fn neighbors(&self, slot: usize) -> &[u32; 27] {
        &self.neighbors[slot]
    }

    /// The neighbour of `slot` at tile offset `d` (each component in -1..=1).
    #[inline]
    pub fn neighbor(&self, slot: usize, d: Coord) -> Option<usize> {
        let s = self.neighbors[slot][super::neighbor_index(d)];
        (s != NO_SLOT).then_some(s as usize)
    }

    /// The active voxels of a tile.
    #[inline]
    pub fn active_mask(&self, slot: usize) -> &Mask {
        &self.active[slot]
    }

    /// Number of active voxels over all tiles.
    pub fn active_voxels(&self) -> u64 {
        self.active.iter().map(|m| m.count() as u64).sum()
    }

    /// Bytes held by the topology itself.
    pub fn memory(&self) -> TopologyMemory {
        let entry = std::mem::size_of::<(Coord, u32)>() + 1; // key, value and one control byte
        TopologyMemory {
            map_bytes: self.map.capacity() * entry,
            table_bytes: self.coords.capacity() * std::mem::size_of::<Coord>()
                + self.neighbors.capacity() * std::mem::size_of::<[u32; 27]>()
                + self.active.capacity() * std::mem::size_of::<Mask>(),
        }
    }
}

/// Tile offset of neighbour-table entry `n` (inverse of [`super::neighbor_index`]).
#[inline]
pub(crate) fn neighbor_offset(n: usize) -> Coord {
    let n = n as i32;
    [n / 9 - 1, (n / 3) % 3 - 1, n % 3 - 1]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::neighbor_index;

    #[test]
    fn neighbour_table_matches_map() {
        let tiles: Vec<Coord> = (-2..2)
            .flat_map(|x| (0..3).flat_map(move |y| (0..2).map(move |z| [x, y, z])))
            .filter(|t| (t[0] + t[1] + t[2]) % 3 != 0)
            .collect();
        let topo = Topology::from_tiles(tiles.iter().rev().copied());
        assert_eq!(topo.len(), tiles.len());
        for s in 0..topo.len() {
            let c = topo.coord(s);
            assert_eq!(topo.slot(c), Some(s));
            for n in 0..27 {
                let d = neighbor_offset(n);
                assert_eq!(neighbor_index(d), n);
                let expect = topo.slot(add(c, d));
                assert_eq!(topo.neighbor(s, d), expect);
            }
        }
        // Slots follow sorted coordinates whatever the input order.
        let mut sorted = tiles.clone();
        sorted.sort();
        assert_eq!(topo.coords(), &sorted[..]);
    }

    #[test]
    fn rebuild_remaps_kept_tiles() {
        let a = Topology::from_tiles([[0, 0, 0], [1, 0, 0], [2, 0, 0]]);
        let (b, remap) = a.rebuild(vec![[2, 0, 0], [5, 5, 5], [0, 0, 0]], |_| Mask::FULL);
        assert_eq!(b.coords(), &[[0, 0, 0], [2, 0, 0], [5, 5, 5]]);
        assert_eq!(remap.old_slot, vec![0, 2, NO_SLOT]);
        assert_eq!(remap.new_slots().collect::<Vec<_>>(), vec![2]);
    }
}
