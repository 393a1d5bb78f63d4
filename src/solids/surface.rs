//! The obstacles' own narrow-band level set, for renderers: their signed distance at cell
//! corners on the tiles within a band of their surface, found coarse to fine from the domain's
//! box, whatever the liquid's tiles are (the solver's solid field lives only on those).

use super::Solids;
use crate::grid::{tile_origin, Coord, Domain, TILE_VOXELS};
use crate::shapes::Shape;
use rayon::prelude::*;

/// The obstacles' level set at `time` inside the domain's box: the tiles (in the grid's index
/// space, node (i,j,k) at the domain's origin + (i,j,k)·h) within `band` (m) of their surface
/// with their node distances (m, negative inside, clamped to ±`band`), and the tiles wholly
/// inside a primitive farther than `band` from its surface; each in the order of their
/// coordinates. Moving obstacles' distances are not clamped to the solver's reach (it clamps
/// them to a few cells), only to the band like every other.
pub type SurfaceTiles = (Vec<(Coord, [f32; TILE_VOXELS])>, Vec<Coord>);

/// See [`SurfaceTiles`].
pub fn surface_tiles(solids: &Solids, domain: &Domain, time: f64, band: f64) -> SurfaceTiles {
    let now = solids.at(time);
    let (lo, mut hi) = domain.tile_bounds();
    // The nodes on the high walls (index `cells`) belong to the next tile.
    for (a, v) in hi.iter_mut().enumerate() {
        *v = (*v).max(crate::grid::tile_of(domain.cells)[a]);
    }
    let all: Vec<usize> = (0..solids.obstacles.len()).collect();
    let mut found = Found::default();
    near_tiles(solids, &now, domain, (lo, hi), &all, band, &mut found);
    found.band.sort_unstable_by_key(|t| t.0);
    found.inside.sort_unstable();
    let band_tiles = (found.band.into_par_iter())
        .map(|(t, near)| (t, tile_distances(&now, domain, t, &near, band)))
        .collect();
    (band_tiles, found.inside)
}

/// What the search finds: band tiles with the obstacles near each, and tiles wholly inside.
#[derive(Default)]
struct Found {
    band: Vec<(Coord, Vec<usize>)>,
    inside: Vec<Coord>,
}

/// Appends the tiles of the block `lo..=hi` (tile coordinates) that obstacles of `near` may come
/// within `band` of, each with the obstacles that may: the block is split in halves along its
/// longest side until it is one tile, and an obstacle is dropped from a block it cannot reach.
fn near_tiles(
    solids: &Solids,
    now: &super::Snapshot,
    domain: &Domain,
    (lo, hi): (Coord, Coord),
    near: &[usize],
    band: f64,
    out: &mut Found,
) {
    let h = domain.h();
    let o = domain.transform.origin;
    let corner = |t: Coord| -> [f64; 3] { std::array::from_fn(|a| o[a] + (t[a] * 8) as f64 * h) };
    let (wlo, whi) = (corner(lo), corner([hi[0] + 1, hi[1] + 1, hi[2] + 1]));
    let mut reach = Vec::with_capacity(near.len());
    for &i in near {
        match may_reach(solids, now, i, (wlo, whi), band) {
            Reach::Near => reach.push(i),
            Reach::Far => {}
            Reach::Inside => {
                for x in lo[0]..=hi[0] {
                    for y in lo[1]..=hi[1] {
                        out.inside.extend((lo[2]..=hi[2]).map(|z| [x, y, z]));
                    }
                }
                return;
            }
        }
    }
    let near = reach;
    if near.is_empty() {
        return;
    }
    let size: [i32; 3] = std::array::from_fn(|a| hi[a] - lo[a] + 1);
    let a = (0..3).max_by_key(|&a| (size[a], 3 - a)).unwrap();
    if size[a] == 1 {
        out.band.push((lo, near));
        return;
    }
    let mid = lo[a] + size[a] / 2;
    let (mut first_hi, mut second_lo) = (hi, lo);
    first_hi[a] = mid - 1;
    second_lo[a] = mid;
    near_tiles(solids, now, domain, (lo, first_hi), &near, band, out);
    near_tiles(solids, now, domain, (second_lo, hi), &near, band, out);
}

/// Where a box lies from an obstacle's surface.
enum Reach {
    /// Maybe within the band.
    Near,
    /// Farther than the band, outside.
    Far,
    /// Farther than the band, inside.
    Inside,
}

/// Whether obstacle `i` may have surface within `band` of the world box `lo..hi`. A primitive's
/// (or a plane's) signed distance is 1-Lipschitz, also when it moves rigidly, so its value at the
/// box's centre bounds it over the box; a sampled shape or a wave is bounded only by its box (a
/// moving one, not at all).
fn may_reach(
    solids: &Solids,
    now: &super::Snapshot,
    i: usize,
    (lo, hi): ([f64; 3], [f64; 3]),
    band: f64,
) -> Reach {
    let o = &solids.obstacles[i];
    let exact = matches!(
        o.shape,
        Shape::Box { .. }
            | Shape::Sphere { .. }
            | Shape::Cylinder { .. }
            | Shape::Capsule { .. }
            | Shape::Plane { .. }
    );
    if exact {
        let c: [f64; 3] = std::array::from_fn(|a| 0.5 * (lo[a] + hi[a]));
        let r = 0.5 * (0..3).map(|a| (hi[a] - lo[a]).powi(2)).sum::<f64>().sqrt();
        let d = now.exact_distance(i, c);
        return if d.abs() <= r + band {
            Reach::Near
        } else if d < 0.0 {
            Reach::Inside
        } else {
            Reach::Far
        };
    }
    let overlaps = match (o.motion.is_some(), o.shape.bounds()) {
        (false, Some((blo, bhi))) => {
            (0..3).all(|a| blo[a] - band <= hi[a] && bhi[a] + band >= lo[a])
        }
        _ => true,
    };
    if overlaps {
        Reach::Near
    } else if o.invert {
        // Solid all around a bounded shape's box.
        Reach::Inside
    } else {
        Reach::Far
    }
}

/// The node distances of tile `t` to the obstacles `near` (the others are farther than `band`).
fn tile_distances(
    now: &super::Snapshot,
    domain: &Domain,
    t: Coord,
    near: &[usize],
    band: f64,
) -> [f32; TILE_VOXELS] {
    let h = domain.h();
    let o = domain.transform.origin;
    let to = tile_origin(t);
    let mut out = [band as f32; TILE_VOXELS];
    for (n, v) in out.iter_mut().enumerate() {
        let l = crate::grid::local_coord(n);
        let p: [f64; 3] = std::array::from_fn(|a| o[a] + (to[a] + l[a]) as f64 * h);
        let d = near
            .iter()
            .map(|&i| now.exact_distance(i, p))
            .fold(f64::INFINITY, f64::min);
        *v = d.clamp(-band, band) as f32;
    }
    out
}
