//! Extension of a field from its valid voxels into the rest, one layer per pass: each new voxel
//! takes the mean of its valid face neighbours (Bridson's extrapolation). Passes are Jacobi over
//! tiles, so the result is deterministic and parallel, and the same over any split into ranks.

use super::{local_coord, Field, Halo, Topology, TILE_VOXELS};
use rayon::prelude::*;

/// A voxel [`extend`] neither fills nor reads: a barrier (a closed face, so that velocity never
/// passes through a thin wall to its far side).
pub const BLOCKED: u8 = u8::MAX;

/// Extends `u` from the voxels where `ok` is non-zero (and not [`BLOCKED`]) by up to `layers`
/// voxels; the others keep their values. `ok` leaves marked with the layer each voxel was
/// filled in (2 for the first, …, at most 254). Ghost tiles are refreshed before each pass and
/// on return; the passes stop when no process's tiles grow. Collective.
pub fn extend(
    topology: &Topology,
    u: &mut Field<f32>,
    ok: &mut Field<u8>,
    layers: u32,
    halo: &dyn Halo,
) {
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
            .map(|&s| layer(topology, u, ok, s, (pass + 2).min(254) as u8))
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
                let f = on.at(q[0], q[1], q[2]);
                if f != 0 && f != BLOCKED {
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
