//! Modified incomplete Cholesky, MIC(0), as in Bridson's book: the classic baseline, sequential by
//! nature (forward and backward substitution).
//!
//! Slots are sorted by tile coordinate and voxels inside a tile are x-major, so each cell's −x, −y
//! and −z neighbours always come before it: the factorisation is the usual one for that ordering.

use super::operator::Poisson;
use super::pcg::Preconditioner;
use crate::grid::{local_coord, neighbor_index, Field, Topology, NO_SLOT, TILE_VOXELS};

/// Tuning of MIC(0): the modification weight τ and the safety threshold σ (Bridson's values).
const TAU: f32 = 0.97;
const SIGMA: f32 = 0.25;

/// The MIC(0) factor: one value per unknown.
pub struct Mic0<'a> {
    op: &'a Poisson,
    precon: Field<f32>,
}

/// Slot and offset of local coordinate `l` (-8..16 per axis) relative to slot `s`.
#[inline]
fn locate(topology: &Topology, s: usize, l: [i32; 3]) -> Option<(usize, usize)> {
    let t = topology.neighbors(s)[neighbor_index([l[0] >> 3, l[1] >> 3, l[2] >> 3])];
    (t != NO_SLOT).then(|| {
        (
            t as usize,
            (((l[0] & 7) << 6) | ((l[1] & 7) << 3) | (l[2] & 7)) as usize,
        )
    })
}

impl<'a> Mic0<'a> {
    /// Factors the operator.
    pub fn new(topology: &Topology, op: &'a Poisson) -> Self {
        let mut precon = Field::new(topology, 0.0f32);
        let diag = |s: usize, n: usize| op.diag.tile(s)[n];
        let weight = |a: usize, s: usize, n: usize| op.weights[a].tile(s)[n];
        for s in 0..topology.len() {
            if !op.in_system[s] {
                continue;
            }
            for n in 0..TILE_VOXELS {
                let d = diag(s, n);
                if d <= 0.0 {
                    continue;
                }
                let l = local_coord(n);
                let mut e = d;
                for a in 0..3 {
                    let mut lm = l;
                    lm[a] -= 1;
                    let Some((ms, mn)) = locate(topology, s, lm) else {
                        continue;
                    };
                    if diag(ms, mn) <= 0.0 {
                        continue;
                    }
                    let w = weight(a, s, n);
                    let pm = precon.tile(ms)[mn];
                    e -= (w * pm) * (w * pm);
                    let mut others = 0.0;
                    for b in 0..3 {
                        if b == a {
                            continue;
                        }
                        let mut lb = lm;
                        lb[b] += 1;
                        if let Some((bs, bn)) = locate(topology, s, lb) {
                            if diag(bs, bn) > 0.0 {
                                others += weight(b, bs, bn);
                            }
                        }
                    }
                    e -= TAU * w * others * pm * pm;
                }
                if e < SIGMA * d {
                    e = d;
                }
                precon.tile_mut(s)[n] = 1.0 / e.sqrt();
            }
        }
        Mic0 { op, precon }
    }
}

impl Preconditioner for Mic0<'_> {
    fn memory_bytes(&self) -> usize {
        self.precon.memory().bytes
    }

    fn apply(&self, topology: &Topology, r: &Field<f32>, z: &mut Field<f32>) {
        let op = self.op;
        let pc = &self.precon;
        z.fill(0.0);
        // Forward: L q = r, q stored in z.
        for s in 0..topology.len() {
            if !op.in_system[s] {
                continue;
            }
            for n in 0..TILE_VOXELS {
                if op.diag.tile(s)[n] <= 0.0 {
                    continue;
                }
                let l = local_coord(n);
                let mut t = r.tile(s)[n];
                for a in 0..3 {
                    let mut lm = l;
                    lm[a] -= 1;
                    if let Some((ms, mn)) = locate(topology, s, lm) {
                        if op.diag.tile(ms)[mn] > 0.0 {
                            t += op.weights[a].tile(s)[n] * pc.tile(ms)[mn] * z.tile(ms)[mn];
                        }
                    }
                }
                z.tile_mut(s)[n] = t * pc.tile(s)[n];
            }
        }
        // Backward: Lᵀ z = q.
        for s in (0..topology.len()).rev() {
            if !op.in_system[s] {
                continue;
            }
            for n in (0..TILE_VOXELS).rev() {
                if op.diag.tile(s)[n] <= 0.0 {
                    continue;
                }
                let l = local_coord(n);
                let mut t = z.tile(s)[n];
                let p = pc.tile(s)[n];
                for a in 0..3 {
                    let mut lp = l;
                    lp[a] += 1;
                    if let Some((ps, pn)) = locate(topology, s, lp) {
                        if op.diag.tile(ps)[pn] > 0.0 {
                            t += op.weights[a].tile(ps)[pn] * p * z.tile(ps)[pn];
                        }
                    }
                }
                z.tile_mut(s)[n] = t * p;
            }
        }
    }
}
