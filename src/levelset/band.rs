//! Which tiles the band needs: every tile holding a value inside the band, plus missing neighbours
//! that the band is about to reach.

use crate::grid::Domain;
use crate::grid::{local_coord, Coord, Field, Halo, Topology, NO_SLOT};
use crate::vec3::add;
use rayon::prelude::*;

/// The tiles to keep and to add so the band (|φ| < `band`) is covered. A tile is released once all
/// its cells sit at the clamp value +band. A missing neighbour is added when a cell of this tile
/// next to it lies more than √3 cells inside the band (so the neighbour's own cells do too).
/// Each process proposes from the tiles it owns; the answer is the union, sorted.
pub fn band_tiles(
    topology: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    band: f32,
    halo: &dyn Halo,
) -> Vec<Coord> {
    let h = domain.h() as f32;
    let keep_below = band * (1.0 - 1e-6);
    let grow_below = band - 1.75 * h;
    let per_tile: Vec<Vec<Coord>> = (0..topology.len())
        .into_par_iter()
        .map(|s| {
            let t = phi.tile(s);
            let c = topology.coord(s);
            let min = t.iter().copied().fold(f32::INFINITY, f32::min);
            let mut out = Vec::new();
            if min >= keep_below || !halo.owns(s) {
                return out;
            }
            out.push(c);
            // Minimum over the cells bordering each of the 26 neighbours.
            let mut border = [f32::INFINITY; 27];
            for (n, &v) in t.iter().enumerate() {
                if v >= grow_below {
                    continue;
                }
                let l = local_coord(n);
                let sides = |x: i32| -> [i32; 2] {
                    match x {
                        0 => [-1, 0],
                        7 => [1, 0],
                        _ => [0, 0],
                    }
                };
                let (sx, sy, sz) = (sides(l[0]), sides(l[1]), sides(l[2]));
                for dx in sx {
                    for dy in sy {
                        for dz in sz {
                            let k = crate::grid::neighbor_index([dx, dy, dz]);
                            border[k] = border[k].min(v);
                        }
                    }
                }
            }
            let row = topology.neighbors(s);
            for (k, &b) in border.iter().enumerate() {
                if k == 13 || b >= grow_below {
                    continue;
                }
                let kk = k as i32;
                let d = [kk / 9 - 1, (kk / 3) % 3 - 1, kk % 3 - 1];
                let nc = add(c, d);
                // A tile past an open face holds only air (its φ is the background), so it is
                // kept by the liquid beside it: it carries the open face's velocity and weight.
                if row[k] != NO_SLOT && !domain.tile_beyond_box(nc) {
                    continue;
                }
                if domain.allows_tile(nc) {
                    out.push(nc);
                }
            }
            out
        })
        .collect();
    halo.union(per_tile.into_iter().flatten().collect())
}

/// The most rings of tiles [`reach_tiles`] adds around a tile: liquid that travels further past
/// the band in one step (a local CFL number above about 20) is not followed by the grid, and its
/// particles fly on as spray. It bounds what a non-physical speed can add.
pub const MAX_REACH_RINGS: i32 = 2;

/// The tiles liquid may travel into over the coming step that [`band_tiles`] does not already
/// give: around each tile holding the surface whose `reach` (cells, per slot: see
/// `velocity::tile_max_speeds`) is further than the band's own growth covers, every tile within that reach.
/// Each process proposes from the tiles it owns; the answer is the union, sorted.
pub fn reach_tiles(
    topology: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    band: f32,
    reach: &[f32],
    halo: &dyn Halo,
) -> Vec<Coord> {
    let h = domain.h() as f32;
    // How far past the surface `band_tiles` covers, in cells.
    let covered = band / h - 1.75;
    let per_tile: Vec<Vec<Coord>> = (0..topology.len())
        .into_par_iter()
        .map(|s| {
            let mut out = Vec::new();
            let r = reach[s];
            if !halo.owns(s) || r <= covered || !phi.tile(s).iter().any(|v| v.abs() < h) {
                return out;
            }
            let c = topology.coord(s);
            let rings = (r / crate::grid::TILE_DIM as f32)
                .ceil()
                .min(MAX_REACH_RINGS as f32) as i32;
            for dx in -rings..=rings {
                for dy in -rings..=rings {
                    for dz in -rings..=rings {
                        let nc = add(c, [dx, dy, dz]);
                        if (dx, dy, dz) != (0, 0, 0) && domain.allows_tile(nc) {
                            out.push(nc);
                        }
                    }
                }
            }
            out
        })
        .collect();
    halo.union(per_tile.into_iter().flatten().collect())
}
