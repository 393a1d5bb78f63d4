//! APIC transfers between particles and the MAC grid (Jiang et al. 2015, per face component), and
//! the paper's mass-weighted velocity overwrite (section 3.2.1, equations 1 and 2).
//!
//! Particle to grid is a scatter into a small box per tile (its faces and one layer around them)
//! followed by a gather of the boxes overlapping each tile, in a fixed order: parallel over tiles,
//! no atomics, and bit-identical whatever the thread count.

use crate::advect::VelocitySampler;
use crate::grid::{tile_origin, Coord, Field, Padded, SubField, Topology, NO_SLOT, TILE_VOXELS};
use crate::particles::PADDED_FROM;
use crate::particles::{Bucket, Particles};
use nalgebra::Matrix3;
use rayon::prelude::*;

/// Faces per axis of a tile's scatter box: its own 8 and one more on each side.
const BOX: usize = 10;
const BOX_CELLS: usize = BOX * BOX * BOX;

/// Particle mass and momentum splatted onto one velocity component's faces, held only on the
/// tiles the particles reach (a band under the surface, not the whole liquid).
pub struct Splat {
    /// Σ w m_p per face (in cell volumes).
    pub mass: SubField<f32>,
    /// Σ w m_p (v_p + C_p (x_f − x_p)) per face.
    pub momentum: SubField<f32>,
}

/// Trilinear weights and their gradients at own-space position q: base node and, for the 8 nodes
/// (x-major, z fastest), weight and ∇weight (per cell).
#[inline]
fn weights(q: [f32; 3]) -> ([i32; 3], [f32; 8], [[f32; 3]; 8]) {
    let base = [
        crate::grid::floor_i32(q[0]),
        crate::grid::floor_i32(q[1]),
        crate::grid::floor_i32(q[2]),
    ];
    let t = [
        q[0] - base[0] as f32,
        q[1] - base[1] as f32,
        q[2] - base[2] as f32,
    ];
    let mut w = [0.0f32; 8];
    let mut g = [[0.0f32; 3]; 8];
    for k in 0..8 {
        let o = [(k >> 2) & 1, (k >> 1) & 1, k & 1];
        let f = |a: usize| if o[a] == 1 { t[a] } else { 1.0 - t[a] };
        let d = |a: usize| if o[a] == 1 { 1.0 } else { -1.0 };
        let (fx, fy, fz) = (f(0), f(1), f(2));
        w[k] = fx * fy * fz;
        g[k] = [d(0) * fy * fz, fx * d(1) * fz, fx * fy * d(2)];
    }
    (base, w, g)
}

/// A tile's scatter box: (mass, momentum) per face node of one velocity component.
type ScatterBox = [[f32; 2]; BOX_CELLS];

/// Splats every liquid particle's mass (`mass` per particle, in cell volumes) and APIC momentum
/// onto the faces of the three velocity components (one pass over the particles).
pub fn particles_to_grid(topology: &Topology, particles: &Particles, mass: f32) -> [Splat; 3] {
    // Scatter into per-tile boxes (origin: the tile's first face minus one), per component.
    let boxes: Vec<Option<Box<[ScatterBox; 3]>>> = particles
        .buckets
        .par_iter()
        .enumerate()
        .map(|(s, b)| {
            if b.is_empty() {
                return None;
            }
            Some(scatter_bucket(b, tile_origin(topology.coord(s)), mass))
        })
        .collect();
    std::array::from_fn(|a| gather_boxes(topology, &boxes, a))
}

/// Each tile a box reaches sums the parts of its 27 neighbours' boxes of component `a` that
/// overlap it, in the neighbours' order.
fn gather_boxes(topology: &Topology, boxes: &[Option<Box<[ScatterBox; 3]>>], a: usize) -> Splat {
    let reached = |s: usize| {
        topology
            .neighbors(s)
            .iter()
            .any(|&t| t != NO_SLOT && boxes[t as usize].is_some())
    };
    let mut m = SubField::new(topology, 0.0f32, reached);
    let mut p = SubField::new(topology, 0.0f32, reached);
    m.par_tiles_mut()
        .zip(p.par_tiles_mut())
        .for_each(|((s, mt), (_, pt))| {
            let row = topology.neighbors(s);
            let o = tile_origin(topology.coord(s));
            for &t in row.iter() {
                if t == NO_SLOT {
                    continue;
                }
                let Some(bx) = &boxes[t as usize] else {
                    continue;
                };
                let to = tile_origin(topology.coord(t as usize));
                add_overlap(&bx[a], [to[0] - 1, to[1] - 1, to[2] - 1], o, (mt, pt));
            }
        });
    Splat {
        mass: m,
        momentum: p,
    }
}

/// One bucket's APIC splat of the three velocity components into its tile's boxes (origin `o`
/// less one: the tile's first face minus one), as (mass, momentum) per node.
#[inline]
fn scatter_bucket(b: &Bucket, o: Coord, mass: f32) -> Box<[ScatterBox; 3]> {
    let bo = [o[0] - 1, o[1] - 1, o[2] - 1];
    let mut bx = Box::new([[[0.0f32; 2]; BOX_CELLS]; 3]);
    for i in 0..b.len() {
        for (a, bx) in bx.iter_mut().enumerate() {
            let mut q = b.pos[i];
            q[a] += 0.5;
            let (base, w, _) = weights(q);
            let v = b.vel[i][a];
            let m = &b.affine[i];
            let c = [m[(a, 0)], m[(a, 1)], m[(a, 2)]];
            let l = [base[0] - bo[0], base[1] - bo[1], base[2] - bo[2]];
            // The eight nodes at fixed offsets from the first when all lie in the box; else one
            // by one (a particle not yet migrated past its tile; never far off).
            let inside = l.iter().all(|&x| (0..BOX as i32 - 1).contains(&x));
            let first = (l[0] * BOX as i32 + l[1]) * BOX as i32 + l[2];
            for (k, &wk) in w.iter().enumerate() {
                let o = [((k >> 2) & 1) as i32, ((k >> 1) & 1) as i32, (k & 1) as i32];
                let at = if inside {
                    (first + (o[0] * BOX as i32 + o[1]) * BOX as i32 + o[2]) as usize
                } else {
                    let n = [l[0] + o[0], l[1] + o[1], l[2] + o[2]];
                    if n.iter().any(|&x| x < 0 || x >= BOX as i32) {
                        continue;
                    }
                    ((n[0] * BOX as i32 + n[1]) * BOX as i32 + n[2]) as usize
                };
                let dx = [
                    (base[0] + o[0]) as f32 - q[0],
                    (base[1] + o[1]) as f32 - q[1],
                    (base[2] + o[2]) as f32 - q[2],
                ];
                let affine = c[0] * dx[0] + c[1] * dx[1] + c[2] * dx[2];
                let e = &mut bx[at];
                e[0] += wk * mass;
                e[1] += wk * mass * (v + affine);
            }
        }
    }
    bx
}

/// Adds the part of box `bx` (origin `bo`) that overlaps the tile at `o` into its mass and
/// momentum tiles.
#[inline]
fn add_overlap(
    bx: &[[f32; 2]; BOX_CELLS],
    bo: Coord,
    o: Coord,
    (mt, pt): (&mut [f32; TILE_VOXELS], &mut [f32; TILE_VOXELS]),
) {
    // Overlap of that box with this tile, in this tile's local coordinates.
    let lo = [
        (bo[0] - o[0]).max(0),
        (bo[1] - o[1]).max(0),
        (bo[2] - o[2]).max(0),
    ];
    let hi = [
        (bo[0] + BOX as i32 - o[0]).min(8),
        (bo[1] + BOX as i32 - o[1]).min(8),
        (bo[2] + BOX as i32 - o[2]).min(8),
    ];
    for x in lo[0]..hi[0] {
        for y in lo[1]..hi[1] {
            for z in lo[2]..hi[2] {
                let q = [
                    (x + o[0] - bo[0]) as usize,
                    (y + o[1] - bo[1]) as usize,
                    (z + o[2] - bo[2]) as usize,
                ];
                let e = bx[(q[0] * BOX + q[1]) * BOX + q[2]];
                let n = ((x << 6) | (y << 3) | z) as usize;
                mt[n] += e[0];
                pt[n] += e[1];
            }
        }
    }
}

/// Liquid fraction of the segment between the two cells a face joins (1 inside the liquid, 0 in
/// air), from the level set: the face's fluid fraction ρ of equation 1.
#[inline]
pub fn face_liquid_fraction(phi_lo: f32, phi_hi: f32) -> f32 {
    crate::solids::fraction_inside_segment(phi_lo, phi_hi)
}

/// The overwrite of equations 1 and 2: where particles bring mass m_p, the face velocity becomes
/// (m_grid u_g + p_p) / (m_grid + m_p) with m_grid = max(0, ρV − m_p): unchanged where there are no
/// particles, the particles' own velocity where they fill the face's liquid volume. Returns the
/// number of faces that particles touched.
pub fn overwrite(
    topology: &Topology,
    phi: &Field<f32>,
    u: &mut Field<f32>,
    a: usize,
    splat: &Splat,
) -> usize {
    u.tiles_mut()
        .par_iter_mut()
        .enumerate()
        .map(|(s, ut)| {
            if !splat.mass.has(s) {
                return 0;
            }
            let (mt, pt) = (splat.mass.tile(s), splat.momentum.tile(s));
            if mt.iter().all(|&m| m == 0.0) {
                return 0;
            }
            let ph = phi.neighborhood(topology, s);
            let mut touched = 0;
            for n in 0..TILE_VOXELS {
                let mp = mt[n];
                if mp <= 0.0 {
                    continue;
                }
                let mut l = crate::grid::local_coord(n);
                let hi = ph.home()[n];
                l[a] -= 1;
                let lo = ph.at(l[0], l[1], l[2]);
                let rho = face_liquid_fraction(lo, hi);
                let mg = (rho - mp).max(0.0);
                ut[n] = (mg * ut[n] + pt[n]) / (mg + mp);
                touched += 1;
            }
            touched
        })
        .sum()
}

/// Grid to particles (APIC): each liquid particle takes the interpolated velocity and, as its
/// affine matrix, the interpolated velocity gradient (per cell).
pub fn grid_to_particles(topology: &Topology, particles: &mut Particles, vel: &[Field<f32>; 3]) {
    particles.buckets.par_iter_mut().enumerate().for_each_init(
        Default::default,
        |pads: &mut [Padded; 3], (s, b)| {
            if b.is_empty() {
                return;
            }
            let mut u = VelocitySampler::new(vel, topology, s);
            if b.len() >= PADDED_FROM {
                u = u.through(pads);
            }
            for i in 0..b.len() {
                let mut v = [0.0f32; 3];
                let mut c = Matrix3::<f32>::zeros();
                for a in 0..3 {
                    let mut q = b.pos[i];
                    q[a] += 0.5;
                    let (_, w, g) = weights(q);
                    let (corner, _) = u.component(a).corners(q);
                    for k in 0..8 {
                        v[a] += w[k] * corner[k];
                        for d in 0..3 {
                            c[(a, d)] += g[k][d] * corner[k];
                        }
                    }
                }
                b.vel[i] = v;
                b.affine[i] = c;
            }
        },
    );
}
