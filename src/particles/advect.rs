//! Moving particles: liquid ones along the grid velocity (second-order Runge–Kutta, as Zhu and
//! Bridson 2005), ballistic ones along a parabola.

use super::{ObstacleField, Particles, Spray};
use crate::advect::{trace_rk2, trace_rk2_from, PositionClamp, VelocitySampler};
use crate::grid::Domain;
use crate::grid::{Field, Halo, Padded, Topology};

/// Particles in a bucket from which its samples read a padded copy of the velocity (the copy
/// costs about as much as sampling this many particles the slow way).
pub const PADDED_FROM: usize = 16;
use crate::vec3::dot;
use rayon::prelude::*;

/// Advects every liquid particle through `vel` over `dt` and keeps it inside the domain and out
/// of the obstacles (`solid`: their node distances). A particle that would travel more than
/// `substep_cells` cells moves in as many equal RK2 substeps as keep each one that short, through
/// the same velocity field, and is pushed out of the obstacles after each: a long step then
/// follows curved flow and cannot cross a thin wall. Returns the most substeps a particle took.
/// Buckets are not re-sorted here. Only the owned buckets of `halo` move (ghost buckets are
/// copies).
#[allow(clippy::too_many_arguments)]
pub fn advect_liquid(
    topology: &Topology,
    domain: &Domain,
    particles: &mut Particles,
    vel: &[Field<f32>; 3],
    solid: Option<&Field<f32>>,
    dt: f64,
    substep_cells: f32,
    halo: &dyn Halo,
) -> u32 {
    let clamp = PositionClamp::new(domain);
    let scale = (dt / domain.h()) as f32;
    let obstacles = solid.map(ObstacleField::new);
    particles
        .buckets
        .par_iter_mut()
        .enumerate()
        .map_init(Default::default, |pads: &mut [Padded; 3], (s, b)| {
            if b.is_empty() || !halo.owns(s) {
                return 0;
            }
            let mut u = VelocitySampler::new(vel, topology, s);
            if b.len() >= PADDED_FROM {
                u = u.through(pads);
            }
            let solid = obstacles.as_ref().map(|o| o.around(topology, s));
            let mut most = 1;
            for p in b.pos.iter_mut() {
                let v0 = u.at(*p);
                let travel = dot(v0, v0).sqrt() * scale;
                let n = substeps(travel, substep_cells);
                most = most.max(n);
                let sub = -scale / n as f32;
                let mut q = trace_rk2_from(&u, &clamp, *p, v0, sub);
                if let Some(ob) = &solid {
                    q = clamp.apply(ob.push_out(&clamp, q));
                }
                for _ in 1..n {
                    q = trace_rk2(&u, &clamp, q, sub);
                    if let Some(ob) = &solid {
                        q = clamp.apply(ob.push_out(&clamp, q));
                    }
                }
                *p = q;
            }
            most
        })
        .max()
        .unwrap_or(0)
}

/// Removes the particles (liquid and ballistic) that crossed an open face of the box: they left
/// the simulation. Positions are in cell-centred index space, so the box spans
/// `[-0.5, cells - 0.5]` per axis. Only the owned buckets of `halo` are visited.
pub fn leave_through_open_faces(particles: &mut Particles, domain: &Domain, halo: &dyn Halo) {
    if !domain.any_open() {
        return;
    }
    let (mut lo, mut hi) = ([f32::NEG_INFINITY; 3], [f32::INFINITY; 3]);
    for a in 0..3 {
        if domain.is_open(a, 0) {
            lo[a] = -0.5;
        }
        if domain.is_open(a, 1) {
            hi[a] = domain.cells[a] as f32 - 0.5;
        }
    }
    let inside = move |p: &[f32; 3]| (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]);
    particles
        .buckets
        .par_iter_mut()
        .enumerate()
        .for_each(|(s, b)| {
            if halo.owns(s) && !b.pos.iter().all(inside) {
                let keep: Vec<bool> = b.pos.iter().map(inside).collect();
                b.retain_indices(|i| keep[i]);
            }
        });
    let spray = &mut particles.spray;
    if !spray.pos.iter().all(inside) {
        let keep: Vec<bool> = spray.pos.iter().map(inside).collect();
        spray.retain_indices(|i| keep[i]);
    }
}

/// Substeps for a trace of `travel` cells so that each is at most `per_substep` cells (at
/// least one; capped at 64, a step of 64 cells' travel per substep cap being far past any CFL
/// the scene allows).
#[inline]
fn substeps(travel: f32, per_substep: f32) -> u32 {
    // NaN travel (a non-finite velocity, reported by the step's checks) takes one substep.
    if travel.is_nan() || travel <= per_substep {
        return 1;
    }
    ((travel / per_substep).ceil() as u32).clamp(1, 64)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::{tile_origin, voxel_coord, TILE_DIM, TILE_VOXELS};
    use nalgebra::Matrix3;

    /// A particle carried a quarter turn around the centre of a 64³ box of unit cells by a
    /// rigid rotation, in one step: RK2 through the (exactly interpolated, linear) field drifts
    /// off its circle in one long step; substeps of a cell keep it on the circle and at the
    /// angle the rotation gives.
    #[test]
    fn substeps_keep_a_long_step_on_the_rotations_circle() {
        let domain = Domain::walled_unit_cells([64; 3]);
        let n = 64 / TILE_DIM;
        let topology = Topology::from_tiles(
            (0..n).flat_map(|x| (0..n).flat_map(move |y| (0..n).map(move |z| [x, y, z]))),
        );
        // u = ω × (x − c) about z through c = (31.5, 31.5): faces of axis a sit at v − ½e_a.
        let (c, omega) = (31.5f32, 1.0f32);
        let mut vel: [Field<f32>; 3] = std::array::from_fn(|_| Field::new(&topology, 0.0));
        for (a, f) in vel.iter_mut().enumerate() {
            for s in 0..topology.len() {
                let o = tile_origin(topology.coord(s));
                for n in 0..TILE_VOXELS {
                    let v = voxel_coord(o, n);
                    let mut p = [v[0] as f32, v[1] as f32, v[2] as f32];
                    p[a] -= 0.5;
                    f.tile_mut(s)[n] = match a {
                        0 => -omega * (p[1] - c),
                        1 => omega * (p[0] - c),
                        _ => 0.0,
                    };
                }
            }
        }
        let radius = 20.0f32;
        let start = [c + radius, c, 31.0];
        let dt = std::f64::consts::FRAC_PI_2 / omega as f64;
        let run = |substep_cells: f32| {
            let mut particles = Particles::new(&topology, Default::default(), 8);
            let s = topology
                .slot(crate::grid::tile_of(super::super::cell_of(start)))
                .unwrap();
            particles.buckets[s].push(start, [0.0; 3], Matrix3::zeros(), None, None);
            let most = advect_liquid(
                &topology,
                &domain,
                &mut particles,
                &vel,
                None,
                dt,
                substep_cells,
                &crate::grid::WholeGrid,
            );
            (particles.buckets[s].pos[0], most)
        };
        let off = |p: [f32; 3]| {
            let r = ((p[0] - c).powi(2) + (p[1] - c).powi(2)).sqrt();
            let exact = [c, c + radius, 31.0];
            let miss = ((p[0] - exact[0]).powi(2) + (p[1] - exact[1]).powi(2)).sqrt();
            ((r - radius).abs(), miss)
        };
        let (one, n1) = run(64.0);
        let (sub, n) = run(1.0);
        let (r1, miss1) = off(one);
        let (r, miss) = off(sub);
        assert_eq!(n1, 1, "one substep when each may cross 64 cells");
        // The quarter arc is 31.4 cells long.
        assert!((32..=40).contains(&n), "{n} substeps for a 31-cell path");
        assert!(
            r1 > 1.0 && miss1 > 1.0,
            "one RK2 step: off by {r1} / {miss1}"
        );
        assert!(
            r < 0.02 && miss < 0.05,
            "substeps: off by {r} / {miss} cells"
        );
    }
}
