//! Position correction (the paper's section 3.2.2): overlapping particles are pushed apart, and each
//! moved particle's velocity is corrected by the grid velocity's Jacobian, u ← u + J_u Δp, so that
//! moving a sample of the velocity field does not change the field it represents.
//!
//! At a free surface nothing pushes back, so repulsion alone would push the top layer outwards
//! step after step and the liquid would swell (a still pool gained 10 % in 90 steps). Within a cell
//! of the surface the outward normal part of each push is therefore removed: particles there move
//! along the surface or inwards, never out.

use super::{Bucket, ObstacleField, Obstacles, Particles};
use crate::advect::PositionClamp;
use crate::grid::Domain;
use crate::grid::{central_gradient, tile_origin, Field, Halo, Padded, Sampler, Topology};
use crate::vec3::{add, dot};
use rayon::prelude::*;

/// Pairs closer than this fraction of the mean spacing (twice the particle radius) are pushed
/// apart: the full spacing. With seeds placed only where there is room (`seed::resample`), a
/// spinning ball keeps 99.5 % of its angular momentum at 1.0 (98.6 % at 0.95), and a pool at
/// rest around obstacles stays calm (0.071 m/s in 5 s; a closer contact, 0.9, stirs it to
/// 0.19 m/s). The authors' code contacts at ~0.91 (r = ¼Δx at 6 per cell).
pub(crate) const CONTACT: f32 = 1.0;

/// Pushes apart every pair of liquid particles closer than `CONTACT` mean spacings (equal
/// masses: each moves half the overlap), then corrects their velocities. Displacements are all
/// computed from the old positions and applied together (deterministic). Velocities are
/// corrected with each particle's APIC matrix (see below). Buckets must be sorted
/// by cell. Only `halo`'s owned particles move; they are pushed by their neighbours' copies in the
/// ghost buckets, refreshed here and left filled for the migration that follows (which empties
/// them). Returns the number of particles moved on this process.
pub fn correct_positions(
    topology: &Topology,
    domain: &Domain,
    particles: &mut Particles,
    phi: &Field<f32>,
    solid: Option<&Field<f32>>,
    halo: &dyn Halo,
) -> usize {
    particles.refresh_ghosts(topology, halo);
    let h = domain.h() as f32;
    let r2 = 2.0 * particles.radius * CONTACT;
    let clamp = PositionClamp::new(domain);
    let buckets = &particles.buckets;
    let moves: Vec<Vec<[f32; 3]>> = (0..buckets.len())
        .into_par_iter()
        .map(|s| {
            if buckets[s].is_empty() || !halo.owns(s) {
                return Vec::new();
            }
            separations(buckets, topology, s, r2)
        })
        .collect();
    let moved = moves
        .iter()
        .map(|m| {
            m.iter()
                .filter(|d| d[0] != 0.0 || d[1] != 0.0 || d[2] != 0.0)
                .count()
        })
        .sum();
    let obstacles = solid.map(ObstacleField::new);
    particles
        .buckets
        .par_iter_mut()
        .zip(moves.into_par_iter())
        .enumerate()
        .for_each_init(Padded::default, |pad, (s, (b, m))| {
            if m.is_empty() {
                return;
            }
            let ob = obstacles.as_ref().map(|o| o.around(topology, s));
            let mut ph = Sampler::new(phi, topology, s);
            if b.len() >= super::PADDED_FROM {
                ph = ph.through(pad);
            }
            apply_separations(b, &m, &ph, ob.as_ref(), &clamp, h);
        });
    moved
}

/// The push of each particle of bucket `s` away from the particles within `r2` of it (half the
/// overlap each), in bucket order. A pair within the bucket is measured once, from its first
/// particle, and pushes both; a pair across buckets is measured from each side. Every particle
/// must lie in its bucket's tile (as `Particles::migrate` leaves them): one filed under an edge
/// cell it is not in would not be found from its partner, which skips it.
fn separations(buckets: &[Bucket], topology: &Topology, s: usize, r2: f32) -> Vec<[f32; 3]> {
    let b = &buckets[s];
    let origin = tile_origin(topology.coord(s));
    let row = topology.neighbors(s);
    let mut out = vec![[0.0f32; 3]; b.len()];
    let contact2 = r2 * r2;
    for i in 0..b.len() {
        let p = b.pos[i];
        let mut d = out[i];
        super::visit_near_after(buckets, row, origin, p, r2, (s, i), |t, j, o| {
            let e = [p[0] - o[0], p[1] - o[1], p[2] - o[2]];
            let dist2 = dot(e, e);
            if dist2 >= contact2 {
                return true;
            }
            let dist = dist2.sqrt();
            let push = if dist < 1e-6 {
                // Coincident: separate along x, in a direction fixed by the pair's order.
                let dir = if (t, j) < (s, i) { 1.0 } else { -1.0 };
                [dir * 0.5 * r2, 0.0, 0.0]
            } else {
                let k = 0.5 * (r2 - dist) / dist;
                [k * e[0], k * e[1], k * e[2]]
            };
            for a in 0..3 {
                d[a] += push[a];
            }
            if t == s {
                for a in 0..3 {
                    out[j][a] -= push[a];
                }
            }
            true
        });
        out[i] = d;
    }
    out
}

/// Moves the particles of bucket `b` by their pushes `m`, less what would carry a particle near
/// the surface (φ from `ph`, within a cell `h`) outward, kept inside the walls and out of the
/// obstacles (`ob`), with the velocity following the move through the APIC matrix.
fn apply_separations(
    b: &mut Bucket,
    m: &[[f32; 3]],
    ph: &Sampler,
    ob: Option<&Obstacles>,
    clamp: &PositionClamp,
    h: f32,
) {
    for (i, d) in m.iter().enumerate() {
        if d[0] == 0.0 && d[1] == 0.0 && d[2] == 0.0 {
            continue;
        }
        let p = b.pos[i];
        let mut d = *d;
        // φ read with the walls' Neumann clamp (beyond a wall is only background air).
        let phi_at = |q: [f32; 3]| ph.trilinear(clamp.apply(q));
        if phi_at(p) > -h {
            let g = central_gradient(p, phi_at);
            let n2 = dot(g, g);
            let out = dot(d, g);
            if n2 > 0.0 && out > 0.0 {
                for a in 0..3 {
                    d[a] -= out / n2 * g[a];
                }
            }
        }
        let mut q = clamp.apply(add(p, d));
        if let Some(ob) = ob {
            q = clamp.apply(ob.push_out(clamp, q));
        }
        let dp = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
        // u ← u + J_u Δp. J_u is the particle's APIC matrix C: the gradient of the grid
        // velocity (per cell) the last grid-to-particle transfer interpolated, from the same
        // grid velocity the step moves the particles through. Seeds carry C = 0 until their
        // first transfer, as do a source's particles, whose velocity is uniform.
        let c = &b.affine[i];
        for a in 0..3 {
            b.vel[i][a] += c[(a, 0)] * dp[0] + c[(a, 1)] * dp[1] + c[(a, 2)] * dp[2];
        }
        b.pos[i] = q;
    }
}
