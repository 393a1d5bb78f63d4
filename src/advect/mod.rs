//! Advection on the grid: semi-Lagrangian back-traces (RK2) for the level set, MacCormack with the
//! Selle et al. 2008 clamp for the MAC velocity. Every pass runs per tile in parallel and writes only
//! its own tile, so results do not depend on the thread count.

use crate::grid::{local_coord, tile_origin, Field, Sampler, Topology, TILE_VOXELS};
use crate::sim::domain::Domain;
use rayon::prelude::*;

/// Velocity (m/s) at cell-centred index positions, read from the MAC components around a home tile.
#[derive(Clone, Copy)]
pub struct VelocitySampler<'a> {
    s: [Sampler<'a>; 3],
}

impl<'a> VelocitySampler<'a> {
    /// A sampler whose fast path covers the tiles around `slot`.
    pub fn new(vel: &'a [Field<f32>; 3], topology: &'a Topology, slot: usize) -> Self {
        VelocitySampler {
            s: [
                Sampler::new(&vel[0], topology, slot),
                Sampler::new(&vel[1], topology, slot),
                Sampler::new(&vel[2], topology, slot),
            ],
        }
    }

    /// Velocity at cell-centred index position `p` (cell centres at integers; the face of
    /// component `a` stored at voxel v sits at `v − ½e_a`).
    #[inline]
    pub fn at(&self, p: [f32; 3]) -> [f32; 3] {
        [
            self.s[0].trilinear([p[0] + 0.5, p[1], p[2]]),
            self.s[1].trilinear([p[0], p[1] + 0.5, p[2]]),
            self.s[2].trilinear([p[0], p[1], p[2] + 0.5]),
        ]
    }

    /// The sampler of one component.
    pub fn component(&self, a: usize) -> &Sampler<'a> {
        &self.s[a]
    }
}

/// Limits of cell-centred positions: walls clamp to the first and last cell centres (a Neumann
/// condition for sampled fields), open faces allow a cell beyond.
#[derive(Clone, Copy, Debug)]
pub struct PositionClamp {
    lo: [f32; 3],
    hi: [f32; 3],
}

impl PositionClamp {
    /// The limits of `domain`.
    pub fn new(domain: &Domain) -> Self {
        let mut lo = [0.0; 3];
        let mut hi = [0.0; 3];
        for a in 0..3 {
            lo[a] = if domain.is_open(a, 0) { -1.0 } else { 0.0 };
            let n = domain.cells[a] as f32;
            hi[a] = if domain.is_open(a, 1) { n } else { n - 1.0 };
        }
        PositionClamp { lo, hi }
    }

    /// `p` moved inside the limits.
    #[inline(always)]
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        [
            p[0].clamp(self.lo[0], self.hi[0]),
            p[1].clamp(self.lo[1], self.hi[1]),
            p[2].clamp(self.lo[2], self.hi[2]),
        ]
    }
}

/// Second-order (midpoint) trace of `p` through `u` over `scale = Δt/h` (negative to trace
/// forward in time).
#[inline]
pub fn trace_rk2(u: &VelocitySampler, clamp: &PositionClamp, p: [f32; 3], scale: f32) -> [f32; 3] {
    let v0 = u.at(p);
    let mid = clamp.apply([
        p[0] - 0.5 * scale * v0[0],
        p[1] - 0.5 * scale * v0[1],
        p[2] - 0.5 * scale * v0[2],
    ]);
    let v1 = u.at(mid);
    clamp.apply([
        p[0] - scale * v1[0],
        p[1] - scale * v1[1],
        p[2] - scale * v1[2],
    ])
}

/// Semi-Lagrangian advection of a cell-centred scalar (the level set) by `vel` over `dt`.
/// Cells outside the domain take the field's background.
pub fn advect_scalar(
    topology: &Topology,
    domain: &Domain,
    field: &Field<f32>,
    vel: &[Field<f32>; 3],
    dt: f64,
) -> Field<f32> {
    let clamp = PositionClamp::new(domain);
    let scale = (dt / domain.h()) as f32;
    let bg = field.background();
    let mut out = Field::new(topology, bg);
    out.tiles_mut()
        .par_iter_mut()
        .enumerate()
        .for_each(|(s, dst)| {
            let src = Sampler::new(field, topology, s);
            // Tiles deep inside (or far outside) the band: nothing to move.
            if is_uniform(field.tile(s)) && neighbours_uniform(field, topology, s) {
                *dst = *field.tile(s);
                return;
            }
            let u = VelocitySampler::new(vel, topology, s);
            let o = tile_origin(topology.coord(s));
            let mask = topology.active_mask(s);
            for (n, d) in dst.iter_mut().enumerate() {
                if !mask.get(n) {
                    continue;
                }
                let l = local_coord(n);
                let p = [(o[0] + l[0]) as f32, (o[1] + l[1]) as f32, (o[2] + l[2]) as f32];
                let b = trace_rk2(&u, &clamp, p, scale);
                *d = src.trilinear(b);
            }
        });
    out
}

fn is_uniform(t: &[f32; TILE_VOXELS]) -> bool {
    let v = t[0];
    t.iter().all(|&x| x == v)
}

/// Whether the tile and all its existing neighbours hold one and the same value.
fn neighbours_uniform(field: &Field<f32>, topology: &Topology, s: usize) -> bool {
    let v = field.tile(s)[0];
    topology.neighbors(s).iter().all(|&n| {
        if n == crate::grid::NO_SLOT {
            field.background() == v
        } else {
            is_uniform(field.tile(n as usize)) && field.tile(n as usize)[0] == v
        }
    })
}

/// Which faces to advect: those next to a cell whose level set is below `below` (m). The others keep
/// their old value; the projection's extrapolation overwrites them.
#[derive(Clone, Copy)]
pub struct NearLiquid<'a> {
    /// The level set after advection.
    pub phi: &'a Field<f32>,
    /// Threshold in metres.
    pub below: f32,
}

impl NearLiquid<'_> {
    /// Per face of tile `s` on `axis`, whether it is needed.
    fn mask(&self, topology: &Topology, s: usize, axis: usize) -> [bool; TILE_VOXELS] {
        let nb = self.phi.neighborhood(topology, s);
        let mut m = [false; TILE_VOXELS];
        for (n, v) in m.iter_mut().enumerate() {
            let mut l = local_coord(n);
            let here = nb.home()[n];
            l[axis] -= 1;
            *v = here < self.below || nb.at(l[0], l[1], l[2]) < self.below;
        }
        m
    }
}

/// Advects the MAC velocity by itself over `dt`: MacCormack with the Selle et al. 2008 clamp (falls
/// back to the semi-Lagrangian value wherever the corrected one leaves the range of the values it
/// was interpolated from), or plain semi-Lagrangian. Only the faces `near` selects are advected.
///
/// Components are done one at a time so the forward result and its clamp range exist for one
/// component only: the peak is three new components plus three scratch fields.
pub fn advect_velocity(
    topology: &Topology,
    domain: &Domain,
    vel: &[Field<f32>; 3],
    dt: f64,
    maccormack: bool,
    near: NearLiquid,
) -> [Field<f32>; 3] {
    let clamp = PositionClamp::new(domain);
    let scale = (dt / domain.h()) as f32;
    let advect_one = |a: usize| -> Field<f32> {
        // Forward semi-Lagrangian step, keeping the range of the values interpolated from.
        let mut hat = vel[a].clone();
        let mut lo = Field::new(topology, 0.0f32);
        let mut hi = Field::new(topology, 0.0f32);
        hat.tiles_mut()
            .par_iter_mut()
            .zip(lo.tiles_mut().par_iter_mut().zip(hi.tiles_mut().par_iter_mut()))
            .enumerate()
            .for_each(|(s, (dst, (lo_t, hi_t)))| {
                let needed = near.mask(topology, s, a);
                if !needed.iter().any(|&x| x) {
                    return;
                }
                let u = VelocitySampler::new(vel, topology, s);
                let o = tile_origin(topology.coord(s));
                for (n, d) in dst.iter_mut().enumerate() {
                    if !needed[n] {
                        continue;
                    }
                    let p = face_position(o, n, a);
                    let b = trace_rk2(&u, &clamp, p, scale);
                    let (v, l, h) = u.component(a).trilinear_with_range(own_index(b, a));
                    *d = v;
                    lo_t[n] = l;
                    hi_t[n] = h;
                }
            });
        if !maccormack {
            return hat;
        }
        // Backward step from the forward result, half the error back, clamped.
        let mut out = vel[a].clone();
        out.tiles_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, dst)| {
                let needed = near.mask(topology, s, a);
                if !needed.iter().any(|&x| x) {
                    return;
                }
                let u = VelocitySampler::new(vel, topology, s);
                let back = Sampler::new(&hat, topology, s);
                let o = tile_origin(topology.coord(s));
                let (old, fwd) = (vel[a].tile(s), hat.tile(s));
                let (lo_t, hi_t) = (lo.tile(s), hi.tile(s));
                for (n, d) in dst.iter_mut().enumerate() {
                    if !needed[n] {
                        continue;
                    }
                    let p = face_position(o, n, a);
                    let ahead = trace_rk2(&u, &clamp, p, -scale);
                    let again = back.trilinear(own_index(ahead, a));
                    let corrected = fwd[n] + 0.5 * (old[n] - again);
                    *d = if corrected >= lo_t[n] && corrected <= hi_t[n] {
                        corrected
                    } else {
                        fwd[n]
                    };
                }
            });
        out
    };
    [advect_one(0), advect_one(1), advect_one(2)]
}

/// Cell-centred index position of the face of component `a` stored at offset `n` of a tile.
#[inline]
fn face_position(o: [i32; 3], n: usize, a: usize) -> [f32; 3] {
    let l = local_coord(n);
    let mut p = [(o[0] + l[0]) as f32, (o[1] + l[1]) as f32, (o[2] + l[2]) as f32];
    p[a] -= 0.5;
    p
}

/// A cell-centred position in the index space of component `a`'s own samples.
#[inline]
fn own_index(p: [f32; 3], a: usize) -> [f32; 3] {
    let mut q = p;
    q[a] += 0.5;
    q
}
