//! Velocity-field stages: body forces, extrapolation into the air band, solid boundary conditions,
//! and the measures the time step and statistics need.

mod extrapolate;

pub use extrapolate::{continue_linearly, extrapolate};

use crate::grid::Domain;
use crate::grid::{
    local_coord, tile_origin, tile_voxels, Field, Halo, SubField, Topology, WholeGrid,
};
use rayon::prelude::*;

/// u += g Δt on every face.
pub fn add_gravity(vel: &mut [Field<f32>; 3], gravity: [f64; 3], dt: f64) {
    for (a, f) in vel.iter_mut().enumerate() {
        let dv = (gravity[a] * dt) as f32;
        if dv == 0.0 {
            continue;
        }
        f.tiles_mut().par_iter_mut().for_each(|t| {
            for v in t.iter_mut() {
                *v += dv;
            }
        });
    }
}

/// The solid's velocity on closed faces (weight 0): zero on walls and faces buried in static
/// obstacles, `solid`'s on faces a moving obstacle closes.
pub fn enforce_solid(
    vel: &mut [Field<f32>; 3],
    weights: &[SubField<f32>; 3],
    solid: Option<&[SubField<f32>; 3]>,
) {
    for (a, (f, w)) in vel.iter_mut().zip(weights.iter()).enumerate() {
        let us = solid.map(|u| &u[a]);
        f.tiles_mut()
            .par_iter_mut()
            .enumerate()
            .filter(|(s, _)| w.has(*s))
            .for_each(|(s, t)| {
                let wt = w.tile(s);
                let moving = us.filter(|u| u.has(s)).map(|u| u.tile(s));
                for n in 0..512 {
                    if wt[n] <= 0.0 {
                        t[n] = moving.map_or(0.0, |u| u[n]);
                    }
                }
            });
    }
}

/// Sets component `a` of every face of the active tiles to `u(p, a)`, `p` the face centre in
/// world coordinates (face `a` of voxel v lies half a cell below v's centre along `a`).
pub fn fill_faces(
    domain: &Domain,
    topology: &Topology,
    vel: &mut [Field<f32>; 3],
    u: impl Fn([f64; 3], usize) -> f32 + Sync,
) {
    let h = domain.h();
    for (a, field) in vel.iter_mut().enumerate() {
        field
            .tiles_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, t)| {
                let o = tile_origin(topology.coord(s));
                for ((_, c), v) in tile_voxels(o).zip(t.iter_mut()) {
                    let mut p = domain.transform.voxel_center(c);
                    p[a] -= 0.5 * h;
                    *v = u(p, a);
                }
            });
    }
}

/// An upper bound on the speed anywhere: the norm of the per-component maxima (m/s).
pub fn max_speed(vel: &[Field<f32>; 3]) -> f64 {
    max_speed_on(vel, &WholeGrid)
}

/// [`max_speed`] over every process's owned tiles (each component's maximum reduced before the
/// norm).
pub fn max_speed_on(vel: &[Field<f32>; 3], halo: &dyn Halo) -> f64 {
    let m: Vec<f64> = vel
        .iter()
        .map(|f| {
            let local = f
                .tiles()
                .par_iter()
                .enumerate()
                .filter(|(s, _)| halo.owns(*s))
                .map(|(_, t)| t.iter().fold(0.0f32, |m, v| m.max(v.abs())))
                .reduce(|| 0.0, f32::max) as f64;
            halo.max(local)
        })
        .collect();
    (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt()
}

/// The liquid volume (m³) that leaves the box through its open faces in a step of `dt` along
/// `vel`, per tile in slot order (owned tiles only): each open face of a liquid cell (φ < 0) carries
/// out `max(u·n, 0)·h²·dt`, the flux the projection's divergence gives that face (it counts a
/// liquid cell's faces whole). Inflow is not counted: nothing lies past an open face but air, so
/// liquid drawn back from it is the method's own drift.
pub fn open_face_outflow_parts(
    topology: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    vel: &[Field<f32>; 3],
    dt: f64,
    halo: &dyn Halo,
) -> Vec<f64> {
    let face = domain.h() * domain.h() * dt;
    let sides: Vec<(usize, usize)> = (0..3)
        .flat_map(|a| [(a, 0), (a, 1)])
        .filter(|&(a, side)| domain.is_open(a, side))
        .collect();
    (0..topology.len())
        .into_par_iter()
        .map(|s| {
            let o = tile_origin(topology.coord(s));
            // Whether the tile holds the box's first (side 0) or last (side 1) layer of cells.
            let touches = |a: usize, side: usize| {
                let edge = if side == 0 { 0 } else { domain.cells[a] - 1 };
                (o[a]..o[a] + crate::grid::TILE_DIM).contains(&edge)
            };
            if sides.is_empty() || !halo.owns(s) || !sides.iter().any(|&(a, d)| touches(a, d)) {
                return 0.0;
            }
            let (mask, p) = (topology.active_mask(s), phi.tile(s));
            let mut sum = 0.0f64;
            for &(a, side) in sides.iter().filter(|&&(a, d)| touches(a, d)) {
                let u = vel[a].neighborhood(topology, s);
                for n in mask.iter_ones() {
                    let l = local_coord(n);
                    let g = o[a] + l[a];
                    // Face a of a cell is stored with it; the high face with the cell past it.
                    let out = match side {
                        0 if g == 0 => -u.home()[n],
                        1 if g == domain.cells[a] - 1 => {
                            let mut q = l;
                            q[a] += 1;
                            u.at(q[0], q[1], q[2])
                        }
                        _ => continue,
                    };
                    if out > 0.0 && p[n] < 0.0 {
                        sum += out as f64;
                    }
                }
            }
            sum * face
        })
        .collect()
}

/// Calls `f` with the squared speed at the centre of each liquid cell of tile `s` (per axis the
/// mean of the cell's two faces), in mask order.
fn for_liquid_centre_speeds(
    topology: &Topology,
    phi: &Field<f32>,
    vel: &[Field<f32>; 3],
    s: usize,
    mut f: impl FnMut(f64),
) {
    let p = phi.tile(s);
    let u = [
        vel[0].neighborhood(topology, s),
        vel[1].neighborhood(topology, s),
        vel[2].neighborhood(topology, s),
    ];
    for n in topology.active_mask(s).iter_ones() {
        if p[n] >= 0.0 {
            continue;
        }
        let l = local_coord(n);
        let mut sq = 0.0f64;
        for (a, ua) in u.iter().enumerate() {
            let mut hi = l;
            hi[a] += 1;
            let c = 0.5 * (ua.home()[n] as f64 + ua.at(hi[0], hi[1], hi[2]) as f64);
            sq += c * c;
        }
        f(sq);
    }
}

/// Kinetic energy of the liquid in J: ½ρ|u|² over liquid cells, with cell-centred velocity.
pub fn kinetic_energy(
    topology: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    vel: &[Field<f32>; 3],
    density: f64,
) -> f64 {
    kinetic_energy_parts(topology, domain, phi, vel, density)
        .into_iter()
        .sum()
}

/// The kinetic energy of each tile's liquid (J), in slot order.
pub fn kinetic_energy_parts(
    topology: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    vel: &[Field<f32>; 3],
    density: f64,
) -> Vec<f64> {
    let cell = domain.h().powi(3);
    (0..topology.len())
        .into_par_iter()
        .map(|s| {
            let mut sum = 0.0f64;
            for_liquid_centre_speeds(topology, phi, vel, s, |sq| sum += sq);
            0.5 * density * cell * sum
        })
        .collect()
}

/// Largest speed (m/s) at the centres of liquid cells, for stability tests and statistics.
pub fn max_liquid_speed(topology: &Topology, phi: &Field<f32>, vel: &[Field<f32>; 3]) -> f64 {
    max_liquid_speed_on(topology, phi, vel, &WholeGrid)
}

/// [`max_liquid_speed`] over every process's owned tiles.
pub fn max_liquid_speed_on(
    topology: &Topology,
    phi: &Field<f32>,
    vel: &[Field<f32>; 3],
    halo: &dyn Halo,
) -> f64 {
    let local = (0..topology.len())
        .into_par_iter()
        .filter(|&s| halo.owns(s))
        .map(|s| {
            let mut m = 0.0f64;
            for_liquid_centre_speeds(topology, phi, vel, s, |sq| m = m.max(sq.sqrt()));
            m
        })
        .reduce(|| 0.0, f64::max);
    halo.max(local)
}

/// Over the liquid cells of every process's owned tiles: the largest centre speed (m/s), how many
/// cells are faster than `limit` (m/s), and how many liquid cells there are.
pub fn liquid_speed_census(
    topology: &Topology,
    phi: &Field<f32>,
    vel: &[Field<f32>; 3],
    limit: f64,
    halo: &dyn Halo,
) -> (f64, u64, u64) {
    let limit2 = limit * limit;
    let (max, over, all) = (0..topology.len())
        .into_par_iter()
        .filter(|&s| halo.owns(s))
        .map(|s| {
            let (mut m, mut over, mut all) = (0.0f64, 0u64, 0u64);
            for_liquid_centre_speeds(topology, phi, vel, s, |sq| {
                m = m.max(sq);
                over += (sq > limit2) as u64;
                all += 1;
            });
            (m, over, all)
        })
        .reduce(|| (0.0, 0, 0), |a, b| (a.0.max(b.0), a.1 + b.1, a.2 + b.2));
    (halo.max(max).sqrt(), halo.total(over), halo.total(all))
}

/// Per slot, the largest speed (m/s) the tile's faces hold (each component's largest magnitude,
/// combined); zero on the tiles `halo` does not own.
pub fn tile_max_speeds(vel: &[Field<f32>; 3], halo: &dyn Halo) -> Vec<f32> {
    (0..vel[0].len())
        .into_par_iter()
        .map(|s| {
            if !halo.owns(s) {
                return 0.0;
            }
            let m: [f32; 3] =
                std::array::from_fn(|a| vel[a].tile(s).iter().fold(0.0f32, |m, v| m.max(v.abs())));
            (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt()
        })
        .collect()
}
