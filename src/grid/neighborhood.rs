//! Branch-free access to a tile and its 26 neighbours, for stencils that cross tile faces.

use super::coord::{Coord, TILE_VOXELS};

/// Index into a 27-entry neighbour table of the tile at offset `d` (each component in -1..=1).
#[inline(always)]
pub fn neighbor_index(d: Coord) -> usize {
    ((d[0] + 1) * 9 + (d[1] + 1) * 3 + (d[2] + 1)) as usize
}

/// The blocks of one tile and its 26 neighbours. Missing neighbours point at a block filled with the
/// field's background, so a read never branches on existence.
#[derive(Clone, Copy)]
pub struct Neighborhood<'a, T> {
    /// Blocks indexed by [`neighbor_index`].
    pub tiles: [&'a [T; TILE_VOXELS]; 27],
}

impl<'a, T: Copy> Neighborhood<'a, T> {
    /// The value at local coordinate `(x, y, z)` relative to the home tile's origin; each component
    /// may range over -8..16, i.e. anywhere in the 3×3×3 tile block.
    #[inline(always)]
    pub fn at(&self, x: i32, y: i32, z: i32) -> T {
        let t = (((x >> 3) + 1) * 9 + ((y >> 3) + 1) * 3 + ((z >> 3) + 1)) as usize;
        let o = (((x & 7) << 6) | ((y & 7) << 3) | (z & 7)) as usize;
        self.tiles[t][o]
    }

    /// The home tile's block.
    #[inline(always)]
    pub fn home(&self) -> &'a [T; TILE_VOXELS] {
        self.tiles[13]
    }
}

impl<'a, T: Copy> Neighborhood<'a, T> {
    /// The 8 values along z of the row at local `(x, y)`, each in -8..16 (the row may lie in a
    /// neighbouring tile). Stencils that walk rows pay one table lookup per row, not per voxel.
    #[inline(always)]
    pub fn row(&self, x: i32, y: i32) -> &'a [T; 8] {
        let t = (((x >> 3) + 1) * 9 + ((y >> 3) + 1) * 3 + 1) as usize;
        let o = (((x & 7) << 6) | ((y & 7) << 3)) as usize;
        self.tiles[t][o..o + 8].try_into().unwrap()
    }
}
