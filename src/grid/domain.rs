//! The simulation box: its cells, their size, and what each of its six faces does.

use super::{tile_of, tile_origin, Coord, Mask, Transform, TILE_DIM};
use serde::{Deserialize, Serialize};

/// What a face of the domain does to the liquid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Boundary {
    /// A solid wall: no flow through it.
    #[default]
    Wall,
    /// Open to the air: liquid that crosses it leaves the simulation.
    Open,
}

/// The box of cells `[0, cells)` on each axis, placed in the world by `transform`.
///
/// The domain is nominal: nothing is allocated for it. Only tiles near the liquid exist, so the cost
/// of a scene follows its liquid, whatever the domain's size.
#[derive(Clone, Debug, PartialEq)]
pub struct Domain {
    /// Cell (i,j,k) covers `origin + [i, i+1]·h` (and so on per axis).
    pub transform: Transform,
    /// Number of cells per axis.
    pub cells: [i32; 3],
    /// Per axis, the low and high face.
    pub boundary: [[Boundary; 2]; 3],
}

impl Domain {
    /// `cells` unit cells from the origin, walled on every face: the box unit tests build on.
    #[cfg(test)]
    pub(crate) fn walled_unit_cells(cells: [i32; 3]) -> Self {
        Domain {
            transform: Transform {
                origin: [0.0; 3],
                voxel_size: 1.0,
            },
            cells,
            boundary: [[Boundary::Wall; 2]; 3],
        }
    }

    /// Cell size in metres.
    pub fn h(&self) -> f64 {
        self.transform.voxel_size
    }

    /// Whether a cell lies inside the box.
    #[inline]
    pub fn contains(&self, c: Coord) -> bool {
        (0..3).all(|a| c[a] >= 0 && c[a] < self.cells[a])
    }

    /// Whether face `low` of `axis` (`side` 0) or its opposite (`side` 1) is open.
    #[inline]
    pub fn is_open(&self, axis: usize, side: usize) -> bool {
        self.boundary[axis][side] == Boundary::Open
    }

    /// Whether any face is open.
    pub fn any_open(&self) -> bool {
        self.boundary.iter().flatten().any(|&b| b == Boundary::Open)
    }

    /// The range of tiles that may ever be active, inclusive: those overlapping the box, plus one
    /// layer beyond each open face where outflowing liquid is drained.
    pub fn tile_bounds(&self) -> (Coord, Coord) {
        let mut lo = [0; 3];
        let mut hi = tile_of([self.cells[0] - 1, self.cells[1] - 1, self.cells[2] - 1]);
        for a in 0..3 {
            if self.is_open(a, 0) {
                lo[a] -= 1;
            }
            if self.is_open(a, 1) {
                hi[a] += 1;
            }
        }
        (lo, hi)
    }

    /// Whether tile `t` may be active.
    #[inline]
    pub fn allows_tile(&self, t: Coord) -> bool {
        let (lo, hi) = self.tile_bounds();
        (0..3).all(|a| t[a] >= lo[a] && t[a] <= hi[a])
    }

    /// Whether tile `t` lies wholly outside the box (a tile past an open face).
    #[inline]
    pub fn tile_beyond_box(&self, t: Coord) -> bool {
        let hi = tile_of([self.cells[0] - 1, self.cells[1] - 1, self.cells[2] - 1]);
        (0..3).any(|a| t[a] < 0 || t[a] > hi[a])
    }

    /// The cells of tile `t` that lie inside the box.
    pub fn cell_mask(&self, t: Coord) -> Mask {
        let o = tile_origin(t);
        let inside = (0..3).all(|a| o[a] >= 0 && o[a] + TILE_DIM <= self.cells[a]);
        if inside {
            return Mask::FULL;
        }
        let mut m = Mask::EMPTY;
        for (i, c) in crate::grid::tile_voxels(o) {
            m.set(i, self.contains(c));
        }
        m
    }

    /// Whether every cell of tile `t` is inside the box and away from its faces by one cell, so a
    /// 7-point stencil around any of its cells needs no boundary handling.
    pub fn tile_is_interior(&self, t: Coord) -> bool {
        let o = tile_origin(t);
        (0..3).all(|a| o[a] >= 1 && o[a] + TILE_DIM < self.cells[a])
    }

    /// The nearest cell inside the box across wall faces (a mirror for Neumann conditions); cells
    /// beyond open faces are returned unchanged.
    #[inline]
    pub fn clamp_walls(&self, mut c: Coord) -> Coord {
        for (a, v) in c.iter_mut().enumerate() {
            if *v < 0 && !self.is_open(a, 0) {
                *v = 0;
            } else if *v >= self.cells[a] && !self.is_open(a, 1) {
                *v = self.cells[a] - 1;
            }
        }
        c
    }

    /// The nearest cell inside the box across every face, open ones included: past an open face
    /// lies only the air background, which a distance computed inside must not read as a surface.
    #[inline]
    pub fn clamp_box(&self, c: Coord) -> Coord {
        std::array::from_fn(|a| c[a].clamp(0, self.cells[a] - 1))
    }

    /// World size of the box.
    pub fn size(&self) -> [f64; 3] {
        let h = self.h();
        [
            self.cells[0] as f64 * h,
            self.cells[1] as f64 * h,
            self.cells[2] as f64 * h,
        ]
    }

    /// The number of cells of the nominal box (for comparisons with dense grids; never allocated).
    pub fn nominal_cells(&self) -> u64 {
        self.cells.iter().map(|&c| c as u64).product()
    }
}
