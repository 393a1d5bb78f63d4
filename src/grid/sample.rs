//! Trilinear sampling at arbitrary positions, served from a home tile's neighbourhood.

use super::coord::{tile_origin, Coord};
use super::neighborhood::Neighborhood;
use super::subfield::Voxels;
use super::topology::Topology;
use crate::vec3::add;

/// Samples a field around one home tile. Positions within the home tile's 3×3×3 tile block (the usual
/// case for back-traces at moderate CFL numbers) read through the neighbour table; anything farther
/// falls back to a hashed lookup, so the result is right for any position.
#[derive(Clone, Copy)]
pub struct Sampler<'a> {
    field: &'a dyn Voxels,
    topology: &'a Topology,
    nb: Neighborhood<'a, f32>,
    origin: Coord,
    pad: Option<&'a Padded>,
}

/// Voxels a [`Padded`] copy holds beyond each face of its tile.
const PAD: i32 = 2;
/// Side of a [`Padded`] copy.
const PAD_SIDE: usize = 8 + 2 * PAD as usize;
const PAD_VOXELS: usize = PAD_SIDE * PAD_SIDE * PAD_SIDE;

/// A copy of a field over one tile and `PAD` voxels around it, in one array: a loop that samples
/// many points near one tile (its particles) reads their corners at fixed offsets, as in the
/// home tile, instead of looking up the neighbour block of each corner. The values are the
/// field's, so sampling through it gives the same bits.
pub struct Padded {
    v: Box<[f32; PAD_VOXELS]>,
}

impl Default for Padded {
    fn default() -> Self {
        Padded {
            v: Box::new([0.0; PAD_VOXELS]),
        }
    }
}

impl Padded {
    /// Copies the field around `slot` (its neighbourhood `nb`).
    pub fn fill(&mut self, nb: &Neighborhood<f32>) {
        let mut n = 0;
        for x in -PAD..8 + PAD {
            for y in -PAD..8 + PAD {
                for z in -PAD..0 {
                    self.v[n] = nb.at(x, y, z);
                    n += 1;
                }
                self.v[n..n + 8].copy_from_slice(nb.row(x, y));
                n += 8;
                for z in 8..8 + PAD {
                    self.v[n] = nb.at(x, y, z);
                    n += 1;
                }
            }
        }
    }

    /// The eight corners from local `l`, if they all lie in the copy.
    #[inline(always)]
    fn corners(&self, l: Coord) -> Option<[f32; 8]> {
        let inside = |v: i32| ((v + PAD) as u32) < (PAD_SIDE - 1) as u32;
        if !(inside(l[0]) && inside(l[1]) && inside(l[2])) {
            return None;
        }
        let (a, b) = (PAD_SIDE, PAD_SIDE * PAD_SIDE);
        let i = ((l[0] + PAD) as usize * PAD_SIDE + (l[1] + PAD) as usize) * PAD_SIDE
            + (l[2] + PAD) as usize;
        let v = &self.v;
        Some([
            v[i],
            v[i + 1],
            v[i + a],
            v[i + a + 1],
            v[i + b],
            v[i + b + 1],
            v[i + b + a],
            v[i + b + a + 1],
        ])
    }
}

impl<'a> Sampler<'a> {
    /// A sampler whose fast path covers the tiles around `slot`.
    pub fn new(field: &'a impl Voxels, topology: &'a Topology, slot: usize) -> Self {
        Sampler {
            field,
            topology,
            nb: field.neighborhood(topology, slot),
            origin: tile_origin(topology.coord(slot)),
            pad: None,
        }
    }

    /// This sampler reading through `pad`, filled here with the values around its tile (the
    /// same values, read faster when many samples fall near one tile).
    pub fn through(self, pad: &'a mut Padded) -> Self {
        pad.fill(&self.nb);
        Sampler {
            pad: Some(pad),
            ..self
        }
    }

    /// The value at local coordinate `l` relative to the home tile's origin, each component in
    /// -8..16 (within the home tile's 3×3×3 block: no range check).
    #[inline(always)]
    pub fn local(&self, l: Coord) -> f32 {
        self.nb.at(l[0], l[1], l[2])
    }

    /// The value at voxel `v` (global index coordinates).
    #[inline(always)]
    pub fn voxel(&self, v: Coord) -> f32 {
        let l = [
            v[0] - self.origin[0],
            v[1] - self.origin[1],
            v[2] - self.origin[2],
        ];
        if ((l[0] + 8) as u32) < 24 && ((l[1] + 8) as u32) < 24 && ((l[2] + 8) as u32) < 24 {
            self.nb.at(l[0], l[1], l[2])
        } else {
            self.far_voxel(v)
        }
    }

    /// A voxel beyond the home tile's block: a hashed lookup, kept out of line so the fast path
    /// inlines into the stencils.
    #[cold]
    #[inline(never)]
    fn far_voxel(&self, v: Coord) -> f32 {
        self.field.voxel(self.topology, v)
    }

    /// Trilinear interpolation at continuous index coordinates `p` (voxel centres at integers).
    #[inline(always)]
    pub fn trilinear(&self, p: [f32; 3]) -> f32 {
        let (c, t) = self.corners(p);
        trilinear_weights(c, t)
    }

    /// The interpolated value at `p` and the range of the eight values it blends, for limiters
    /// that clamp to the stencil's range (MacCormack).
    #[inline]
    pub fn trilinear_with_range(&self, p: [f32; 3]) -> (f32, f32, f32) {
        let (c, t) = self.corners(p);
        let lo = c.iter().copied().fold(f32::INFINITY, f32::min);
        let hi = c.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        (trilinear_weights(c, t), lo, hi)
    }

    /// The eight voxels from `i` (x-major, z fastest) when some lie beyond the home tile's block.
    #[cold]
    #[inline(never)]
    fn far_corners(&self, i: Coord) -> [f32; 8] {
        let mut c = [0.0; 8];
        for (n, v) in c.iter_mut().enumerate() {
            let d = [(n >> 2) as i32 & 1, (n >> 1) as i32 & 1, n as i32 & 1];
            *v = self.voxel(add(i, d));
        }
        c
    }

    /// The eight voxels around `p` (x-major, z fastest) and the fractional offsets. The home
    /// tile's case inlines into the caller; the others are calls.
    #[inline(always)]
    pub fn corners(&self, p: [f32; 3]) -> ([f32; 8], [f32; 3]) {
        let i = [floor_i32(p[0]), floor_i32(p[1]), floor_i32(p[2])];
        let t = [p[0] - i[0] as f32, p[1] - i[1] as f32, p[2] - i[2] as f32];
        let l = [
            i[0] - self.origin[0],
            i[1] - self.origin[1],
            i[2] - self.origin[2],
        ];
        let home = (l[0] as u32) < 7 && (l[1] as u32) < 7 && (l[2] as u32) < 7;
        let c = if home {
            // All eight corners inside the home tile: fixed offsets from one base index.
            let t = self.nb.home();
            let b = ((l[0] << 6) | (l[1] << 3) | l[2]) as usize;
            [
                t[b],
                t[b + 1],
                t[b + 8],
                t[b + 9],
                t[b + 64],
                t[b + 65],
                t[b + 72],
                t[b + 73],
            ]
        } else if let Some(c) = self.pad.and_then(|pad| pad.corners(l)) {
            c
        } else {
            self.corners_beyond_home(i, l)
        };
        (c, t)
    }

    /// The eight voxels from `i` (local `l`) when some lie outside the home tile.
    #[inline(never)]
    fn corners_beyond_home(&self, i: Coord, l: Coord) -> [f32; 8] {
        let fast = ((l[0] + 8) as u32) < 23 && ((l[1] + 8) as u32) < 23 && ((l[2] + 8) as u32) < 23;
        if !fast {
            return self.far_corners(i);
        }
        let nb = &self.nb;
        [
            nb.at(l[0], l[1], l[2]),
            nb.at(l[0], l[1], l[2] + 1),
            nb.at(l[0], l[1] + 1, l[2]),
            nb.at(l[0], l[1] + 1, l[2] + 1),
            nb.at(l[0] + 1, l[1], l[2]),
            nb.at(l[0] + 1, l[1], l[2] + 1),
            nb.at(l[0] + 1, l[1] + 1, l[2]),
            nb.at(l[0] + 1, l[1] + 1, l[2] + 1),
        ]
    }
}

/// The gradient of `f` at `p` by central differences half a cell either side along each axis
/// (per cell of index space).
#[inline]
pub fn central_gradient(p: [f32; 3], f: impl Fn([f32; 3]) -> f32) -> [f32; 3] {
    std::array::from_fn(|a| {
        let (mut hi, mut lo) = (p, p);
        hi[a] += 0.5;
        lo[a] -= 0.5;
        f(hi) - f(lo)
    })
}

/// ⌊x⌋ without a libm call (baseline x86-64 has no rounding instruction).
#[inline(always)]
pub fn floor_i32(x: f32) -> i32 {
    let i = x as i32;
    if (i as f32) > x {
        i - 1
    } else {
        i
    }
}

/// Blends eight corner values (ordered x-major, z fastest) with fractional offsets `t`.
#[inline(always)]
fn trilinear_weights(c: [f32; 8], t: [f32; 3]) -> f32 {
    let z00 = c[0] + (c[1] - c[0]) * t[2];
    let z01 = c[2] + (c[3] - c[2]) * t[2];
    let z10 = c[4] + (c[5] - c[4]) * t[2];
    let z11 = c[6] + (c[7] - c[6]) * t[2];
    let y0 = z00 + (z01 - z00) * t[1];
    let y1 = z10 + (z11 - z10) * t[1];
    y0 + (y1 - y0) * t[0]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Field;

    #[test]
    fn trilinear_reproduces_linear_functions_across_tiles() {
        let tiles: Vec<Coord> = (-1..3)
            .flat_map(|x| (-1..2).flat_map(move |y| (-1..2).map(move |z| [x, y, z])))
            .collect();
        let topo = Topology::from_tiles(tiles);
        let mut f = Field::new(&topo, 0.0f32);
        let lin = |p: [f32; 3]| 0.5 * p[0] - 0.25 * p[1] + 2.0 * p[2] + 1.0;
        for s in 0..topo.len() {
            let o = tile_origin(topo.coord(s));
            for ((_, c), v) in crate::grid::tile_voxels(o).zip(f.tile_mut(s).iter_mut()) {
                *v = lin(crate::grid::index_position(c));
            }
        }
        let home = topo.slot([0, 0, 0]).unwrap();
        let s = Sampler::new(&f, &topo, home);
        // Inside the fast path, on tile faces, and beyond it (the hashed fallback).
        for p in [
            [3.3, 4.7, 1.1],
            [7.5, -0.5, 7.9],
            [-7.2, 14.1, 0.5],
            [17.25, 2.5, 3.75],
        ] {
            assert!((s.trilinear(p) - lin(p)).abs() < 1e-4, "{p:?}");
        }
        let (v, lo, hi) = s.trilinear_with_range([7.5, 7.5, 7.5]);
        assert!(lo <= v && v <= hi && (v - lin([7.5, 7.5, 7.5])).abs() < 1e-4);
    }
}
