//! Static obstacles: their signed distance sampled at cell corners on active tiles, and the open
//! fraction of each MAC face that the variational pressure solve (Batty, Bertails, Bridson 2007)
//! weights with. A scene without obstacles has no solid field at all: only the domain walls close
//! faces then.

mod fraction;

pub use fraction::{fraction_inside_quad, fraction_inside_segment};

use crate::grid::{
    local_coord, tile_origin, tile_voxels, Domain, Field, SubField, Topology, TILE_VOXELS,
};
use crate::shapes::Shape;
use crate::vec3::add;
use rayon::prelude::*;

/// A static solid.
#[derive(Clone, Debug, PartialEq)]
pub struct Obstacle {
    /// Its shape.
    pub shape: Shape,
    /// Solid outside the shape instead of inside (a container).
    pub invert: bool,
}

impl Obstacle {
    /// Signed distance to the solid, negative inside it.
    pub fn sdf(&self, p: [f64; 3]) -> f64 {
        let d = self.shape.sdf(p);
        if self.invert {
            -d
        } else {
            d
        }
    }
}

/// The union of a scene's static obstacles.
#[derive(Clone, Debug, Default)]
pub struct Solids {
    /// The obstacles, united.
    pub obstacles: Vec<Obstacle>,
}

impl Solids {
    /// Whether there is anything solid besides the domain walls.
    pub fn is_empty(&self) -> bool {
        self.obstacles.is_empty()
    }

    /// Signed distance to the nearest obstacle at a world point, negative inside.
    pub fn sdf(&self, p: [f64; 3]) -> f64 {
        self.obstacles
            .iter()
            .map(|o| o.sdf(p))
            .fold(f64::INFINITY, f64::min)
    }

    /// The node signed distances of one tile: voxel (i,j,k) holds the value at the cell's lowest
    /// corner, world `origin + (i,j,k)·h`.
    pub fn node_tile(&self, domain: &Domain, tile: [i32; 3]) -> [f32; TILE_VOXELS] {
        let o = tile_origin(tile);
        let h = domain.h();
        let w = domain.transform.origin;
        let mut out = [0.0f32; TILE_VOXELS];
        for ((_, c), v) in tile_voxels(o).zip(out.iter_mut()) {
            let p = [
                w[0] + c[0] as f64 * h,
                w[1] + c[1] as f64 * h,
                w[2] + c[2] as f64 * h,
            ];
            *v = self.sdf(p) as f32;
        }
        out
    }

    /// A node-distance field on every tile of `topology`.
    pub fn node_field(&self, domain: &Domain, topology: &Topology) -> Field<f32> {
        let mut f = Field::new(topology, f32::MAX);
        f.tiles_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, t)| *t = self.node_tile(domain, topology.coord(s)));
        f
    }
}

/// Open fractions below this count as closed.
pub const MIN_OPEN_FRACTION: f32 = 0.01;

/// Open fractions of the three faces stored at each voxel (face `a` of voxel v lies between cells
/// `v - e_a` and `v`), from the domain walls and, when present, the obstacles' node distances.
/// Held only on the tiles where some face is not fully open (walls, obstacles): every other
/// tile of the topology reads 1, and tiles beyond it 0 (closed).
pub fn face_weights(
    domain: &Domain,
    topology: &Topology,
    solid: Option<&Field<f32>>,
) -> [SubField<f32>; 3] {
    std::array::from_fn(|axis| {
        SubField::from_blocks(topology, 0.0f32, 1.0, |s, out| {
            tile_face_weights(domain, topology, solid, axis, s, out)
        })
    })
}

/// The open fractions of the faces of one axis stored in tile `s`.
fn tile_face_weights(
    domain: &Domain,
    topology: &Topology,
    solid: Option<&Field<f32>>,
    axis: usize,
    s: usize,
    out: &mut [f32; TILE_VOXELS],
) {
    let o = tile_origin(topology.coord(s));
    let nb = solid.map(|f| f.neighborhood(topology, s));
    let (b, c) = ((axis + 1) % 3, (axis + 2) % 3);
    for (n, wv) in out.iter_mut().enumerate() {
        let l = local_coord(n);
        let g = add(o, l);
        let mut open = face_open_in_domain(domain, g, axis);
        if open > 0.0 {
            if let Some(nb) = &nb {
                // The face's four corners: nodes v, v+e_b, v+e_c, v+e_b+e_c (cyclic order).
                let at = |db: i32, dc: i32| {
                    let mut q = l;
                    q[b] += db;
                    q[c] += dc;
                    nb.at(q[0], q[1], q[2])
                };
                let inside = fraction_inside_quad(at(0, 0), at(1, 0), at(1, 1), at(0, 1));
                open = 1.0 - inside;
                // A sliver of a face barely constrains the divergence, so the projection
                // leaves its velocity free to run away (60 m/s seen at w = 5e-4 beside the
                // obstacle course's posts): treat it as closed.
                if open < MIN_OPEN_FRACTION {
                    open = 0.0;
                }
            }
        }
        *wv = open;
    }
}

/// 1 for a face between two cells the liquid may occupy, 0 for a face on or beyond a wall.
#[inline]
fn face_open_in_domain(domain: &Domain, g: [i32; 3], axis: usize) -> f32 {
    for (a, &ga) in g.iter().enumerate() {
        let lo = if domain.is_open(a, 0) { -8 } else { 0 };
        let hi = if domain.is_open(a, 1) {
            domain.cells[a] + 8
        } else {
            domain.cells[a]
        };
        if a == axis {
            // Faces 0..=cells; the wall faces themselves are closed.
            let closed_lo = !domain.is_open(a, 0) && ga <= 0;
            let closed_hi = !domain.is_open(a, 1) && ga >= domain.cells[a];
            if closed_lo || closed_hi || ga < lo || ga > hi {
                return 0.0;
            }
        } else if ga < lo || ga >= hi {
            return 0.0;
        }
    }
    1.0
}
