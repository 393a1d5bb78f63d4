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

use crate::grid::{extend, local_coord, Field, Halo, SubField, Topology, BLOCKED, TILE_VOXELS};
use rayon::prelude::*;

/// Extends each component outwards from its valid faces by up to `layers` faces; faces still
/// without a value afterwards are set to zero. `valid` comes in as 1 on the faces the projection
/// set and leaves marked with the layer each face was filled in (2 for the first, …). Faces
/// `barriers` marks (non-zero: those obstacles close) are neither filled nor read: velocity
/// carried through a closed face reached the far side of a thin wall, and a back-trace there
/// brought the liquid through it (a 2-cell wall passed 0.9 % of the liquid it held back in
/// 0.1 s of sloshing). Ghost tiles are refreshed before each pass and on return; the passes
/// stop when no process's tiles grow. Collective.
pub fn extrapolate(
    topology: &Topology,
    vel: &mut [Field<f32>; 3],
    valid: &mut [Field<u8>; 3],
    barriers: Option<&[SubField<u8>; 3]>,
    layers: u32,
    halo: &dyn Halo,
) {
    for (a, (u, ok)) in vel.iter_mut().zip(valid.iter_mut()).enumerate() {
        if let Some(b) = barriers.map(|b| &b[a]) {
            ok.tiles_mut()
                .par_iter_mut()
                .enumerate()
                .filter(|(s, _)| b.has(*s))
                .for_each(|(s, f)| {
                    for (flag, &closed) in f.iter_mut().zip(b.tile(s).iter()) {
                        if closed != 0 {
                            *flag = BLOCKED;
                        }
                    }
                });
        }
        extend(topology, u, ok, layers, halo);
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
