//! The initial level set and velocity from the scene's liquid bodies, evaluated only on tiles near
//! the liquid: the candidate tiles come from the bodies' bounding boxes, never from the domain.

use crate::grid::Domain;
use crate::grid::{tile_of, tile_origin, tile_voxels, Coord, Field, Topology, TILE_VOXELS};
use crate::shapes::Shape;
use rayon::prelude::*;

/// A body of liquid at the start of the run.
#[derive(Clone, Debug, PartialEq)]
pub struct LiquidBody {
    /// Where it is.
    pub shape: Shape,
    /// Its initial velocity in m/s.
    pub velocity: [f64; 3],
    /// Carved out of the other bodies rather than added.
    pub subtract: bool,
}

/// Signed distance to the union of the added bodies less the subtracted ones at a world point, and
/// the index of the nearest added body.
fn union_sdf(bodies: &[LiquidBody], p: [f64; 3]) -> (f64, usize) {
    let mut best = (f64::INFINITY, 0);
    for (i, b) in bodies.iter().enumerate().filter(|(_, b)| !b.subtract) {
        let d = b.shape.sdf(p);
        if d < best.0 {
            best = (d, i);
        }
    }
    for b in bodies.iter().filter(|b| b.subtract) {
        best.0 = best.0.max(-b.shape.sdf(p));
    }
    best
}

/// φ on one tile: the union's signed distance at cell centres, clamped to ±band; cells outside the
/// domain are air.
pub fn liquid_sdf_tile(
    bodies: &[LiquidBody],
    domain: &Domain,
    tile: Coord,
    band: f32,
) -> [f32; TILE_VOXELS] {
    let o = tile_origin(tile);
    let mut out = [band; TILE_VOXELS];
    for ((_, c), v) in tile_voxels(o).zip(out.iter_mut()) {
        if domain.contains(c) {
            let p = domain.transform.voxel_center(c);
            *v = (union_sdf(bodies, p).0 as f32).clamp(-band, band);
        }
    }
    out
}

/// The tiles that hold liquid or lie within `band` of it, found from the bodies' bounding boxes.
pub fn initial_tiles(bodies: &[LiquidBody], domain: &Domain, band: f32) -> Vec<Coord> {
    let (dlo, dhi) = domain.tile_bounds();
    let h = domain.h();
    let mut candidates = Vec::new();
    for b in bodies.iter().filter(|b| !b.subtract) {
        let (lo, hi) = match b.shape.bounds() {
            Some((lo, hi)) => {
                let to_tile = |p: [f64; 3], pad: f64| -> Coord {
                    let ijk = domain
                        .transform
                        .world_to_index([p[0] + pad, p[1] + pad, p[2] + pad]);
                    tile_of([
                        ijk[0].floor().clamp(-1e9, 1e9) as i32,
                        ijk[1].floor().clamp(-1e9, 1e9) as i32,
                        ijk[2].floor().clamp(-1e9, 1e9) as i32,
                    ])
                };
                let pad = band as f64 + h;
                (to_tile(lo, -pad), to_tile(hi, pad))
            }
            None => (dlo, dhi),
        };
        let lo = [lo[0].max(dlo[0]), lo[1].max(dlo[1]), lo[2].max(dlo[2])];
        let hi = [hi[0].min(dhi[0]), hi[1].min(dhi[1]), hi[2].min(dhi[2])];
        for x in lo[0]..=hi[0] {
            for y in lo[1]..=hi[1] {
                for z in lo[2]..=hi[2] {
                    candidates.push([x, y, z]);
                }
            }
        }
    }
    candidates.par_sort_unstable();
    candidates.dedup();
    candidates
        .into_par_iter()
        .filter(|&t| {
            liquid_sdf_tile(bodies, domain, t, band)
                .iter()
                .any(|&v| v < band)
        })
        .collect()
}

/// Initial MAC velocity: each face takes the velocity of the body nearest to it.
pub fn initial_velocity(
    bodies: &[LiquidBody],
    domain: &Domain,
    topology: &Topology,
    vel: &mut [Field<f32>; 3],
) {
    if bodies.iter().all(|b| b.velocity == [0.0; 3]) {
        return;
    }
    crate::velocity::fill_faces(domain, topology, vel, |p, a| {
        let (_, i) = union_sdf(bodies, p);
        bodies[i].velocity[a] as f32
    });
}
