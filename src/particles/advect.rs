//! Moving particles: liquid ones along the grid velocity (second-order Runge–Kutta, as Zhu and
//! Bridson 2005), ballistic ones along a parabola.

use super::{Particles, Spray};
use crate::advect::{trace_rk2, PositionClamp, VelocitySampler};
use crate::grid::Domain;
use crate::grid::{Field, Halo, Sampler, Topology};
use crate::vec3::dot;
use rayon::prelude::*;

/// Pushes a position out of the obstacles (node distances `solid`) along their gradient.
#[inline]
pub(crate) fn push_out_of_solid(solid: &Sampler, walls: &PositionClamp, p: [f32; 3]) -> [f32; 3] {
    // Node (i,j,k) sits at cell-centred position (i − ½, j − ½, k − ½).
    let q = [p[0] + 0.5, p[1] + 0.5, p[2] + 0.5];
    let d = solid.trilinear(walls.solid_nodes(q));
    if d >= 0.0 {
        return p;
    }
    let e = 0.25;
    let mut g = [0.0f32; 3];
    for a in 0..3 {
        let mut hi = q;
        let mut lo = q;
        hi[a] += e;
        lo[a] -= e;
        let (hi, lo) = (walls.solid_nodes(hi), walls.solid_nodes(lo));
        g[a] = (solid.trilinear(hi) - solid.trilinear(lo)) / (2.0 * e);
    }
    // g is in metres per cell, so −d·g/|g|² is the way out in cells, whatever the cell size.
    let n2 = dot(g, g);
    if n2 < 1e-20 {
        return p;
    }
    let step = -d / n2;
    [p[0] + g[0] * step, p[1] + g[1] * step, p[2] + g[2] * step]
}

/// Advects every liquid particle through `vel` over `dt` and keeps it inside the domain and out
/// of the obstacles (`solid`: their node distances). Buckets are not re-sorted here. Only the
/// owned buckets of `halo` move (ghost buckets are copies).
pub fn advect_liquid(
    topology: &Topology,
    domain: &Domain,
    particles: &mut Particles,
    vel: &[Field<f32>; 3],
    solid: Option<&Field<f32>>,
    dt: f64,
    halo: &dyn Halo,
) {
    let clamp = PositionClamp::new(domain);
    let scale = (dt / domain.h()) as f32;
    particles
        .buckets
        .par_iter_mut()
        .enumerate()
        .for_each(|(s, b)| {
            if b.is_empty() || !halo.owns(s) {
                return;
            }
            let u = VelocitySampler::new(vel, topology, s);
            let solid = solid.map(|f| Sampler::new(f, topology, s));
            for p in b.pos.iter_mut() {
                let mut q = trace_rk2(&u, &clamp, *p, -scale);
                if let Some(sd) = &solid {
                    q = clamp.apply(push_out_of_solid(sd, &clamp, q));
                }
                *p = q;
            }
        });
}

/// Moves ballistic particles under gravity, ages them, and removes those whose lifetime is over or
/// that left the domain. Ballistic particles do not cool.
pub fn advect_spray(spray: &mut Spray, domain: &Domain, gravity: [f64; 3], dt: f64) {
    let h = domain.h() as f32;
    let (dtf, g) = (
        dt as f32,
        [gravity[0] as f32, gravity[1] as f32, gravity[2] as f32],
    );
    let clamp = PositionClamp::new(domain);
    for i in 0..spray.len() {
        let v = &mut spray.vel[i];
        let p = &mut spray.pos[i];
        for a in 0..3 {
            p[a] += (v[a] * dtf + 0.5 * g[a] * dtf * dtf) / h;
            v[a] += g[a] * dtf;
        }
        // Walls stop the normal motion.
        let q = clamp.apply(*p);
        for a in 0..3 {
            if q[a] != p[a] {
                v[a] = 0.0;
            }
        }
        *p = q;
        spray.life[i] -= dtf;
    }
    let alive: Vec<bool> = spray.life.iter().map(|&l| l > 0.0).collect();
    spray.retain_indices(|i| alive[i]);
}
