//! Extrapolation of velocity from the faces the projection set into the rest of the band, one
//! layer of faces per pass (each new face takes the mean of its valid neighbours), as in Bridson's
//! book. Passes are Jacobi over tiles: deterministic and parallel.

use crate::grid::{local_coord, Field, Topology, TILE_VOXELS};
use rayon::prelude::*;

/// Extends each component outwards from its valid faces by up to `layers` faces; faces still
/// without a value afterwards are set to zero.
pub fn extrapolate(
    topology: &Topology,
    vel: &mut [Field<f32>; 3],
    valid: &mut [Field<u8>; 3],
    layers: u32,
) {
    for (u, ok) in vel.iter_mut().zip(valid.iter_mut()) {
        for _ in 0..layers {
            let todo: Vec<usize> = (0..topology.len())
                .into_par_iter()
                .filter(|&s| ok.tile(s).contains(&0))
                .collect();
            if todo.is_empty() {
                break;
            }
            let results: Vec<Option<([f32; TILE_VOXELS], [u8; TILE_VOXELS])>> = todo
                .par_iter()
                .map(|&s| layer(topology, u, ok, s))
                .collect();
            let mut grew = false;
            for (&s, r) in todo.iter().zip(results) {
                if let Some((vals, flags)) = r {
                    *u.tile_mut(s) = vals;
                    *ok.tile_mut(s) = flags;
                    grew = true;
                }
            }
            if !grew {
                break;
            }
        }
        u.tiles_mut()
            .par_iter_mut()
            .zip(ok.tiles().par_iter())
            .for_each(|(t, f)| {
                for n in 0..TILE_VOXELS {
                    if f[n] == 0 {
                        t[n] = 0.0;
                    }
                }
            });
    }
}

/// One layer on tile `s`; `None` when nothing in the tile changed.
fn layer(
    topology: &Topology,
    u: &Field<f32>,
    ok: &Field<u8>,
    s: usize,
) -> Option<([f32; TILE_VOXELS], [u8; TILE_VOXELS])> {
    let un = u.neighborhood(topology, s);
    let on = ok.neighborhood(topology, s);
    let mut vals = *un.home();
    let mut flags = *on.home();
    let mut changed = false;
    for n in 0..TILE_VOXELS {
        if flags[n] != 0 {
            continue;
        }
        let l = local_coord(n);
        let mut sum = 0.0f32;
        let mut count = 0u32;
        for a in 0..3 {
            for d in [-1, 1] {
                let mut q = l;
                q[a] += d;
                if on.at(q[0], q[1], q[2]) != 0 {
                    sum += un.at(q[0], q[1], q[2]);
                    count += 1;
                }
            }
        }
        if count > 0 {
            vals[n] = sum / count as f32;
            flags[n] = 1;
            changed = true;
        }
    }
    changed.then_some((vals, flags))
}
