//! Values on a subset of a topology's slots: for stages whose intermediate data lives near the
//! particles or the surface, so that it costs what the band costs, not what the liquid does.

use super::coord::{tile_of, voxel_offset, Coord, TILE_VOXELS};
use super::field::Field;
use super::neighborhood::Neighborhood;
use super::topology::{Topology, NO_SLOT};
use rayon::prelude::*;

/// A field whose voxels can be read one at a time and a tile's neighbourhood at once: what a
/// [`super::Sampler`] reads from.
pub trait Voxels {
    /// The value at voxel `v` (hashes the tile coordinate: rare fallbacks only).
    fn voxel(&self, topology: &Topology, v: Coord) -> f32;
    /// The block of tile `slot` with its 26 neighbours.
    fn neighborhood<'a>(&'a self, topology: &Topology, slot: usize) -> Neighborhood<'a, f32>;
    /// The value of voxels without a block.
    fn background(&self) -> f32;
}

impl Voxels for Field<f32> {
    fn voxel(&self, topology: &Topology, v: Coord) -> f32 {
        self.get(topology, v)
    }
    fn neighborhood<'a>(&'a self, topology: &Topology, slot: usize) -> Neighborhood<'a, f32> {
        Field::neighborhood(self, topology, slot)
    }
    fn background(&self) -> f32 {
        Field::background(self)
    }
}

/// Blocks for some slots of a topology. A slot without a block reads as the fill value (like an
/// OpenVDB tile value: uniform over the tile), a tile outside the topology as the background.
#[derive(Clone, Debug)]
pub struct SubField<T> {
    /// Per slot of the topology, its block in `tiles` (`NO_SLOT`: none).
    block: Vec<u32>,
    /// Per block, its slot.
    slots: Vec<u32>,
    tiles: Vec<[T; TILE_VOXELS]>,
    background: T,
    background_tile: Box<[T; TILE_VOXELS]>,
    fill_tile: Box<[T; TILE_VOXELS]>,
}

impl<T: Copy + Send + Sync> SubField<T> {
    /// Blocks at `background` for the slots of `topology` where `include` holds; the other slots
    /// read as the background too.
    pub fn new(topology: &Topology, background: T, include: impl Fn(usize) -> bool + Sync) -> Self {
        Self::with_fill(topology, background, background, include)
    }

    /// Blocks at `fill` for the slots of `topology` where `include` holds; the other slots read
    /// as `fill`, tiles outside the topology as `background`.
    pub fn with_fill(
        topology: &Topology,
        background: T,
        fill: T,
        include: impl Fn(usize) -> bool + Sync,
    ) -> Self {
        let wanted: Vec<bool> = (0..topology.len()).into_par_iter().map(&include).collect();
        let mut block = vec![NO_SLOT; topology.len()];
        let mut slots = Vec::new();
        for (s, _) in wanted.iter().enumerate().filter(|(_, &w)| w) {
            block[s] = slots.len() as u32;
            slots.push(s as u32);
        }
        SubField {
            tiles: vec![[fill; TILE_VOXELS]; slots.len()],
            block,
            slots,
            background,
            background_tile: Box::new([background; TILE_VOXELS]),
            fill_tile: Box::new([fill; TILE_VOXELS]),
        }
    }

    /// Each slot's block from `compute`, kept only where some value differs from `fill` (the
    /// others read as `fill`); tiles outside the topology read as `background`. One pass: a
    /// tile is computed once, and only the kept blocks are stored.
    pub fn from_blocks(
        topology: &Topology,
        background: T,
        fill: T,
        compute: impl Fn(usize, &mut [T; TILE_VOXELS]) + Sync,
    ) -> Self
    where
        T: PartialEq,
    {
        let kept: Vec<(u32, [T; TILE_VOXELS])> = (0..topology.len())
            .into_par_iter()
            .filter_map(|s| {
                let mut t = [fill; TILE_VOXELS];
                compute(s, &mut t);
                t.iter().any(|&v| v != fill).then_some((s as u32, t))
            })
            .collect();
        let mut block = vec![NO_SLOT; topology.len()];
        for (b, (s, _)) in kept.iter().enumerate() {
            block[*s as usize] = b as u32;
        }
        let (slots, tiles) = kept.into_iter().unzip();
        SubField {
            block,
            slots,
            tiles,
            background,
            background_tile: Box::new([background; TILE_VOXELS]),
            fill_tile: Box::new([fill; TILE_VOXELS]),
        }
    }

    /// Whether slot `s` has a block.
    #[inline]
    pub fn has(&self, s: usize) -> bool {
        self.block[s] != NO_SLOT
    }

    /// The block of slot `s`, or a block of the fill value where it has none.
    #[inline]
    pub fn tile(&self, s: usize) -> &[T; TILE_VOXELS] {
        match self.block[s] {
            NO_SLOT => &self.fill_tile,
            b => &self.tiles[b as usize],
        }
    }

    /// The value of slots without a block.
    pub fn fill(&self) -> T {
        self.fill_tile[0]
    }

    /// The block of slot `s`, if it has one.
    #[inline]
    pub fn tile_mut(&mut self, s: usize) -> Option<&mut [T; TILE_VOXELS]> {
        match self.block[s] {
            NO_SLOT => None,
            b => Some(&mut self.tiles[b as usize]),
        }
    }

    /// A tile's block (or fill) with its 26 neighbours, tiles outside the topology reading as
    /// the background.
    #[inline]
    pub fn neighborhood<'a>(&'a self, topology: &Topology, slot: usize) -> Neighborhood<'a, T> {
        let mut tiles = [&*self.background_tile; 27];
        for (entry, &s) in tiles.iter_mut().zip(topology.neighbors(slot).iter()) {
            if s != NO_SLOT {
                *entry = self.tile(s as usize);
            }
        }
        Neighborhood { tiles }
    }

    /// The blocks, in the order of [`SubField::slots`].
    pub fn blocks_mut(&mut self) -> &mut [[T; TILE_VOXELS]] {
        &mut self.tiles
    }

    /// The slots that have blocks, in slot order.
    pub fn slots(&self) -> impl ExactSizeIterator<Item = usize> + '_ {
        self.slots.iter().map(|&s| s as usize)
    }

    /// The blocks with their slots, writable, in parallel.
    pub fn par_tiles_mut(
        &mut self,
    ) -> impl IndexedParallelIterator<Item = (usize, &mut [T; TILE_VOXELS])> {
        self.slots
            .par_iter()
            .map(|&s| s as usize)
            .zip(self.tiles.par_iter_mut())
    }

    /// A whole field with these values (for output, which walks every tile).
    pub fn to_field(&self, topology: &Topology) -> Field<T> {
        let mut f = Field::new(topology, self.background);
        f.tiles_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, t)| *t = *self.tile(s));
        f
    }

    /// The background value.
    pub fn background(&self) -> T {
        self.background
    }

    /// Allocated bytes.
    pub fn memory_bytes(&self) -> usize {
        (self.block.capacity() + self.slots.capacity()) * 4
            + (self.tiles.capacity() + 2) * std::mem::size_of::<[T; TILE_VOXELS]>()
    }
}

impl Voxels for SubField<f32> {
    fn voxel(&self, topology: &Topology, v: Coord) -> f32 {
        match topology.slot(tile_of(v)) {
            Some(s) => self.tile(s)[voxel_offset(v)],
            None => self.background,
        }
    }
    fn neighborhood<'a>(&'a self, topology: &Topology, slot: usize) -> Neighborhood<'a, f32> {
        SubField::neighborhood(self, topology, slot)
    }
    fn background(&self) -> f32 {
        self.background
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::{tile_origin, tile_voxels, Sampler};

    #[test]
    fn a_subfield_reads_like_the_field_it_stands_for() {
        let tiles: Vec<Coord> = (-1..2)
            .flat_map(|x| (-1..2).flat_map(move |y| (-1..2).map(move |z| [x, y, z])))
            .collect();
        let topo = Topology::from_tiles(tiles);
        // The field is zero except on tiles with x >= 0; the subfield holds only those.
        let value = |c: Coord| (c[0] as f32 * 0.3).sin() + c[1] as f32 * 0.01 - c[2] as f32;
        let mut full = Field::new(&topo, 0.0f32);
        let mut sub = SubField::new(&topo, 0.0f32, |s| topo.coord(s)[0] >= 0);
        for s in 0..topo.len() {
            if topo.coord(s)[0] < 0 {
                continue;
            }
            let o = tile_origin(topo.coord(s));
            for ((_, c), v) in tile_voxels(o).zip(full.tile_mut(s).iter_mut()) {
                *v = value(c);
            }
        }
        sub.par_tiles_mut().for_each(|(s, t)| *t = *full.tile(s));
        assert_eq!(sub.slots().len(), 18);
        assert!(!sub.has(topo.slot([-1, 0, 0]).unwrap()));
        let home = topo.slot([0, 0, 0]).unwrap();
        let (a, b) = (
            Sampler::new(&full, &topo, home),
            Sampler::new(&sub, &topo, home),
        );
        for p in [
            [0.5, 0.5, 0.5],
            [-3.2, 7.7, 1.0],
            [7.5, -0.5, 15.2],
            [20.0, 3.0, -9.5],
        ] {
            assert_eq!(a.trilinear(p).to_bits(), b.trilinear(p).to_bits(), "{p:?}");
        }
        assert_eq!(sub.voxel(&topo, [-5, 0, 0]), 0.0);
        assert_eq!(sub.voxel(&topo, [5, 1, 2]), value([5, 1, 2]));
        assert_eq!(sub.voxel(&topo, [500, 0, 0]), 0.0);
        // A fill value: slots without blocks read it, tiles beyond the topology the background.
        let w = SubField::with_fill(&topo, 0.0f32, 1.0, |s| topo.coord(s) == [1, 1, 1]);
        assert_eq!(w.slots().len(), 1);
        let home = topo.slot([0, 0, 0]).unwrap();
        let nb = w.neighborhood(&topo, home);
        assert_eq!(
            (nb.at(3, 3, 3), nb.at(9, 9, 9), nb.at(-4, 0, 0)),
            (1.0, 1.0, 1.0)
        );
        let edge = topo.slot([1, 1, 1]).unwrap();
        assert_eq!(w.neighborhood(&topo, edge).at(8, 0, 0), 0.0);
        assert_eq!(w.voxel(&topo, [20, 0, 0]), 0.0);
        assert_eq!(w.voxel(&topo, [-3, 2, 2]), 1.0);
        // Computed blocks equal to the fill are not stored; to_field writes the fill back.
        let c = SubField::from_blocks(&topo, 0.0f32, 1.0, |s, t| {
            if topo.coord(s) == [0, 1, 0] {
                t[7] = 2.5;
            }
        });
        assert_eq!(
            c.slots().collect::<Vec<_>>(),
            vec![topo.slot([0, 1, 0]).unwrap()]
        );
        let whole = c.to_field(&topo);
        assert_eq!(whole.get(&topo, [0, 8, 7]), 2.5);
        assert_eq!(whole.get(&topo, [0, 8, 6]), 1.0);
        assert_eq!(whole.get(&topo, [-8, 0, 0]), 1.0);
        assert_eq!(whole.get(&topo, [99, 0, 0]), 0.0);
    }
}
