//! Extrapolation of velocity from the faces the projection set into the rest of the band, one
//! layer of faces per pass (each new face takes the mean of its valid neighbours), as in Bridson's
//! book. Passes are Jacobi over tiles: deterministic and parallel.
//!
//! That constant continuation is what the grid's own advection needs: it creates no new extrema,
//! so a surface face whose departure point lies in the air keeps its own value. A linear one
//! (u₁ plus the minmod of the slopes) feeds ever larger values back into a falling column's top:
//! the level set's dam break blows up within 0.2 s. Particles need the other: one within a
//! cell of the surface interpolates between the last liquid face and the first air face, and
//! there a rotating field held constant is slower by ωΔx. [`continue_linearly`] gives them a copy
//! whose first air layer continues the field linearly.

use crate::grid::{local_coord, Field, Halo, SubField, Topology, TILE_VOXELS};
use rayon::prelude::*;

/// Extends each component outwards from its valid faces by up to `layers` faces; faces still
/// without a value afterwards are set to zero. `valid` comes in as 1 on the faces the projection
/// set and leaves marked with the layer each face was filled in (2 for the first, …). Ghost
/// tiles are refreshed before each pass and on return; the passes stop when no process's tiles
/// grow. Collective.
pub fn extrapolate(
    topology: &Topology,
    vel: &mut [Field<f32>; 3],
    valid: &mut [Field<u8>; 3],
    layers: u32,
    halo: &dyn Halo,
) {
    for (u, ok) in vel.iter_mut().zip(valid.iter_mut()) {
        halo.refresh(u);
        halo.refresh(ok);
        for pass in 0..layers {
            let todo: Vec<usize> = (0..topology.len())
                .into_par_iter()
                .filter(|&s| halo.owns(s) && ok.tile(s).contains(&0))
                .collect();
            if !halo.any(!todo.is_empty()) {
                break;
            }
            let results: Vec<Option<([f32; TILE_VOXELS], [u8; TILE_VOXELS])>> = todo
                .par_iter()
                .map(|&s| layer(topology, u, ok, s, (pass + 2).min(255) as u8))
                .collect();
            let mut grew = false;
            for (&s, r) in todo.iter().zip(results) {
                if let Some((vals, flags)) = r {
                    *u.tile_mut(s) = vals;
                    *ok.tile_mut(s) = flags;
                    grew = true;
                }
            }
            halo.refresh(u);
            halo.refresh(ok);
            if !halo.any(grew) {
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

/// One layer on tile `s`, its new faces marked `mark`; `None` when nothing in the tile changed.
fn layer(
    topology: &Topology,
    u: &Field<f32>,
    ok: &Field<u8>,
    s: usize,
    mark: u8,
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
            flags[n] = mark;
            changed = true;
        }
    }
    changed.then_some((vals, flags))
}

/// A copy of the extrapolated `vel` whose first layer of air faces (marked 2 by [`extrapolate`])
/// continues the liquid's field linearly where three projected faces line up along an axis:
/// u₁ plus the minmod of the two slopes, averaged over such lines. Closed faces (`weights` 0)
/// are copied as they are (zero once `enforce_solid` has run). For particles to read; the grid
/// keeps the constant continuation.
pub fn continue_linearly(
    topology: &Topology,
    vel: &[Field<f32>; 3],
    valid: &[Field<u8>; 3],
    weights: &[SubField<f32>; 3],
) -> [Field<f32>; 3] {
    std::array::from_fn(|a| {
        let (u, ok, w) = (&vel[a], &valid[a], &weights[a]);
        let mut out = u.clone();
        out.tiles_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, t)| {
                let flags = ok.tile(s);
                if !flags.contains(&2) {
                    return;
                }
                let un = u.neighborhood(topology, s);
                let on = ok.neighborhood(topology, s);
                let wt = w.tile(s);
                for n in 0..TILE_VOXELS {
                    if flags[n] != 2 || wt[n] <= 0.0 {
                        continue;
                    }
                    let l = local_coord(n);
                    let mut sum = 0.0f32;
                    let mut count = 0u32;
                    for axis in 0..3 {
                        for d in [-1, 1] {
                            let line: [[i32; 3]; 3] = std::array::from_fn(|k| {
                                let mut q = l;
                                q[axis] += d * (k as i32 + 1);
                                q
                            });
                            if line.iter().all(|q| on.at(q[0], q[1], q[2]) == 1) {
                                let [u1, u2, u3] = line.map(|q| un.at(q[0], q[1], q[2]));
                                sum += u1 + minmod(u1 - u2, u2 - u3);
                                count += 1;
                            }
                        }
                    }
                    if count > 0 {
                        t[n] = sum / count as f32;
                    }
                }
            });
        out
    })
}

/// The smaller of two slopes of the same sign, zero where they disagree: a line is continued
/// exactly, a kink or a wiggle is not amplified.
#[inline]
fn minmod(a: f32, b: f32) -> f32 {
    if a * b <= 0.0 {
        0.0
    } else if a.abs() < b.abs() {
        a
    } else {
        b
    }
}
