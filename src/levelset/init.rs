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
/// the index (in `bodies`' order) of the nearest added body.
fn union_sdf<'a, I>(bodies: I, p: [f64; 3]) -> (f64, usize)
where
    I: IntoIterator<Item = &'a LiquidBody> + Clone,
{
    let mut best = (f64::INFINITY, 0);
    for (i, b) in bodies.clone().into_iter().enumerate() {
        if !b.subtract {
            let d = b.shape.sdf(p);
            if d < best.0 {
                best = (d, i);
            }
        }
    }
    for b in bodies.into_iter().filter(|b| b.subtract) {
        best.0 = best.0.max(-b.shape.sdf(p));
    }
    best
}

/// φ on one tile: the union's signed distance at cell centres, clamped to ±band; cells outside the
/// domain are air. Only the bodies that can reach the tile within the band are evaluated, so a
/// scene of many small bodies costs each tile its neighbours, not all of them.
pub fn liquid_sdf_tile(
    bodies: &[LiquidBody],
    domain: &Domain,
    tile: Coord,
    band: f32,
) -> [f32; TILE_VOXELS] {
    let o = tile_origin(tile);
    let first = domain.transform.voxel_center(o);
    let last = domain
        .transform
        .voxel_center([o[0] + 7, o[1] + 7, o[2] + 7]);
    let near: Vec<&LiquidBody> = bodies
        .iter()
        .filter(|b| may_reach(&b.shape, first, last, band as f64))
        .collect();
    let mut out = [band; TILE_VOXELS];
    if near.is_empty() {
        return out;
    }
    for ((_, c), v) in tile_voxels(o).zip(out.iter_mut()) {
        if domain.contains(c) {
            let p = domain.transform.voxel_center(c);
            *v = (union_sdf(near.iter().copied(), p).0 as f32).clamp(-band, band);
        }
    }
    out
}

/// Whether `shape` may be within `band` of a point of the box `lo..hi`. An exact signed distance
/// is at least the distance to the shape's bounding box, so a primitive farther than the band
/// clamps to the band wherever it is evaluated in the box; unbounded and sampled shapes (whose
/// values off their band are not distances) are always evaluated.
fn may_reach(shape: &Shape, lo: [f64; 3], hi: [f64; 3], band: f64) -> bool {
    let exact = matches!(
        shape,
        Shape::Box { .. } | Shape::Sphere { .. } | Shape::Cylinder { .. } | Shape::Capsule { .. }
    );
    let Some((blo, bhi)) = shape.bounds().filter(|_| exact) else {
        return true;
    };
    let gap2: f64 = (0..3)
        .map(|a| (blo[a] - hi[a]).max(lo[a] - bhi[a]).max(0.0).powi(2))
        .sum();
    gap2.sqrt() <= band * (1.0 + 1e-6) + 1e-12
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
