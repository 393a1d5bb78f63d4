//! The pressure Poisson operator on the active liquid cells, matrix-free.
//!
//! In units where the unknown is P = Δt·p/(ρ·h) (a velocity), the update of the face between cells
//! i and j = i + e_a is u ← u − (P_j − P_i), and incompressibility of every liquid cell reads
//!
//!   Σ_faces w_f (P_i − P_j) = −Σ_faces ±w_f u_f,
//!
//! with w_f the open fraction of the face (Batty, Bertails, Bridson 2007). Where j is air, the
//! ghost-fluid condition (Enright, Nguyen, Gibou, Fedkiw 2003) puts the surface at fraction
//! θ = φ_i/(φ_i − φ_j) of the way and P_j = −P_i(1 − θ)/θ, which adds w_f/θ to the diagonal. The
//! matrix is symmetric positive (semi-)definite; the off-diagonal coefficients are the face weights
//! themselves, and every vector is zero outside the unknowns, so the weights serve as the stencil.

use crate::grid::{Field, Halo, Neighborhood, SubField, Topology, WholeGrid, TILE_VOXELS};
use rayon::prelude::*;

/// Smallest surface fraction θ the ghost-fluid condition uses. The face velocity next to the
/// surface is corrected by p/(θh), so the solver's residual is amplified by 1/θ there: at 1e-5 a
/// cell whose centre sat on the surface next to an obstacle fed that error back step after step
/// until the velocity blew up (the obstacle course, t ≈ 0.67 s). 1e-3 keeps the amplification
/// at the solver's tolerance, and the O(θ_min·h) shift of the boundary stays below the scheme's
/// O(h²) error at practical resolutions (the manufactured-solution test keeps its order).
pub const THETA_MIN: f32 = 1e-3;

/// The assembled operator: diagonal and face weights on the grid's topology.
pub struct Poisson {
    /// Diagonal; zero where a cell is not an unknown.
    pub diag: Field<f32>,
    /// Open fraction of each face (component `a` at voxel v: the face between v − e_a and v),
    /// held on the tiles where some face is not fully open.
    pub weights: [SubField<f32>; 3],
    /// Per slot, whether the tile holds at least one unknown.
    pub in_system: Vec<bool>,
    /// Number of unknowns.
    pub unknowns: usize,
    /// Whether any unknown touches air (a Dirichlet condition). Without one the operator is
    /// singular (a closed box full of liquid): pressure is defined up to a constant, and only a
    /// right-hand side summing to zero has a solution.
    pub has_dirichlet: bool,
}

/// The surface fraction between a liquid cell (φ_i < 0) and an air neighbour (φ_j ≥ 0).
#[inline(always)]
pub fn ghost_theta(phi_i: f32, phi_j: f32) -> f32 {
    (phi_i / (phi_i - phi_j)).max(THETA_MIN)
}

impl Poisson {
    /// Bytes it holds: the diagonal, the face weights and the per-tile flags.
    pub fn memory_bytes(&self) -> usize {
        self.diag.memory().bytes
            + self.weights.iter().map(|w| w.memory_bytes()).sum::<usize>()
            + self.in_system.capacity()
    }

    /// Builds the operator from the level set and the face weights (consumed; they stay available
    /// as `weights`). Liquid cells (φ < 0) with an open face are the unknowns; air cells are
    /// Dirichlet through the ghost-fluid condition.
    pub fn assemble(topology: &Topology, phi: &Field<f32>, weights: [SubField<f32>; 3]) -> Poisson {
        Self::assemble_on(topology, phi, weights, &WholeGrid)
    }

    /// [`Poisson::assemble`] over this process's share `halo` of the tiles: `unknowns` and
    /// `has_dirichlet` count every process's owned tiles. Collective.
    pub fn assemble_on(
        topology: &Topology,
        phi: &Field<f32>,
        weights: [SubField<f32>; 3],
        halo: &dyn Halo,
    ) -> Poisson {
        let mut diag = Field::new(topology, 0.0f32);
        let counts: Vec<(usize, bool)> = diag
            .tiles_mut()
            .par_iter_mut()
            .enumerate()
            .map(|(s, d)| {
                let p = phi.neighborhood(topology, s);
                let w = [
                    weights[0].neighborhood(topology, s),
                    weights[1].neighborhood(topology, s),
                    weights[2].neighborhood(topology, s),
                ];
                let mask = topology.active_mask(s);
                let mut count = 0;
                let mut dirichlet = false;
                for n in mask.iter_ones() {
                    let l = crate::grid::local_coord(n);
                    let pi = p.home()[n];
                    if pi >= 0.0 {
                        continue;
                    }
                    let mut sum = 0.0f32;
                    for a in 0..3 {
                        for side in [0, 1] {
                            let mut q = l;
                            let mut f = l;
                            if side == 0 {
                                q[a] -= 1;
                            } else {
                                q[a] += 1;
                                f[a] += 1;
                            }
                            let wf = w[a].at(f[0], f[1], f[2]);
                            if wf <= 0.0 {
                                continue;
                            }
                            let pj = p.at(q[0], q[1], q[2]);
                            sum += if pj < 0.0 {
                                wf
                            } else {
                                dirichlet = true;
                                wf / ghost_theta(pi, pj)
                            };
                        }
                    }
                    if sum > 0.0 {
                        d[n] = sum;
                        count += 1;
                    }
                }
                (count, dirichlet)
            })
            .collect();
        let owned = || (0..topology.len()).filter(|&s| halo.owns(s));
        let unknowns = owned().map(|s| counts[s].0 as u64).sum();
        let dirichlet = owned().any(|s| counts[s].1);
        Poisson {
            diag,
            weights,
            in_system: counts.iter().map(|&c| c.0 > 0).collect(),
            unknowns: halo.total(unknowns) as usize,
            has_dirichlet: halo.any(dirichlet),
        }
    }

    /// The right-hand side −Σ ±w_f u_f on the unknowns (zero elsewhere).
    pub fn divergence_rhs(&self, topology: &Topology, vel: &[Field<f32>; 3]) -> Field<f32> {
        let mut b = Field::new(topology, 0.0f32);
        b.tiles_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, out)| {
                if !self.in_system[s] {
                    return;
                }
                let d = self.diag.tile(s);
                let u: [Neighborhood<f32>; 3] = [
                    vel[0].neighborhood(topology, s),
                    vel[1].neighborhood(topology, s),
                    vel[2].neighborhood(topology, s),
                ];
                let w: [Neighborhood<f32>; 3] = [
                    self.weights[0].neighborhood(topology, s),
                    self.weights[1].neighborhood(topology, s),
                    self.weights[2].neighborhood(topology, s),
                ];
                for n in 0..TILE_VOXELS {
                    if d[n] > 0.0 {
                        out[n] = -face_divergence(&u, &w, n, |w| w);
                    }
                }
            });
        b
    }

    /// Subtracts from `b` the divergence of the solid's velocity `us` over the closed part of
    /// each unknown's faces, Σ ±(1 − w)·u_solid: a moving wall pushes the liquid it closes on.
    pub fn add_solid_divergence(
        &self,
        topology: &Topology,
        us: &[SubField<f32>; 3],
        b: &mut Field<f32>,
    ) {
        b.tiles_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, out)| {
                if !self.in_system[s] {
                    return;
                }
                let moving = (0..3).any(|a| {
                    us[a].has(s) || {
                        let mut up = [0; 3];
                        up[a] = 1;
                        topology.neighbor(s, up).is_some_and(|m| us[a].has(m))
                    }
                });
                if !moving {
                    return;
                }
                let d = self.diag.tile(s);
                let u: [Neighborhood<f32>; 3] =
                    std::array::from_fn(|a| us[a].neighborhood(topology, s));
                let w: [Neighborhood<f32>; 3] =
                    std::array::from_fn(|a| self.weights[a].neighborhood(topology, s));
                for n in 0..TILE_VOXELS {
                    if d[n] > 0.0 {
                        out[n] -= face_divergence(&u, &w, n, |w| 1.0 - w);
                    }
                }
            });
    }

    /// y = A x on the unknowns (y is zero elsewhere).
    pub fn apply(&self, topology: &Topology, x: &Field<f32>, y: &mut Field<f32>) {
        y.tiles_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, out)| {
                if self.in_system[s] {
                    self.apply_tile(topology, x, s, out);
                }
            });
    }

    /// A x on one tile, row by row: one neighbour lookup per row of 8 voxels.
    #[inline]
    pub fn apply_tile(
        &self,
        topology: &Topology,
        x: &Field<f32>,
        s: usize,
        out: &mut [f32; TILE_VOXELS],
    ) {
        let xn = x.neighborhood(topology, s);
        let wx = self.weights[0].neighborhood(topology, s);
        let wy = self.weights[1].neighborhood(topology, s);
        let wz = self.weights[2].neighborhood(topology, s);
        let d = self.diag.tile(s);
        for i in 0..8 {
            for j in 0..8 {
                let base = ((i << 6) | (j << 3)) as usize;
                let c = xn.row(i, j);
                let xm = xn.row(i - 1, j);
                let xp = xn.row(i + 1, j);
                let ym = xn.row(i, j - 1);
                let yp = xn.row(i, j + 1);
                let wxl = wx.row(i, j);
                let wxh = wx.row(i + 1, j);
                let wyl = wy.row(i, j);
                let wyh = wy.row(i, j + 1);
                let wzl = wz.row(i, j);
                let zlo = xn.at(i, j, -1);
                let zhi = xn.at(i, j, 8);
                let wz8 = wz.at(i, j, 8);
                for k in 0..8 {
                    let n = base + k;
                    if d[n] <= 0.0 {
                        out[n] = 0.0;
                        continue;
                    }
                    let zm = if k == 0 { zlo } else { c[k - 1] };
                    let zp = if k == 7 { zhi } else { c[k + 1] };
                    let wzh = if k == 7 { wz8 } else { wzl[k + 1] };
                    out[n] = d[n] * c[k]
                        - (wxl[k] * xm[k]
                            + wxh[k] * xp[k]
                            + wyl[k] * ym[k]
                            + wyh[k] * yp[k]
                            + wzl[k] * zm
                            + wzh * zp);
                }
            }
        }
    }
}

/// Σ ±share(w_f)·u_f over the six faces of cell `n`: what flows out of it through the part of
/// each face that `share` takes of its open fraction.
#[inline]
fn face_divergence(
    u: &[Neighborhood<f32>; 3],
    w: &[Neighborhood<f32>; 3],
    n: usize,
    share: impl Fn(f32) -> f32,
) -> f32 {
    let l = crate::grid::local_coord(n);
    let mut div = 0.0f32;
    for a in 0..3 {
        let mut hi = l;
        hi[a] += 1;
        div += share(w[a].at(hi[0], hi[1], hi[2])) * u[a].at(hi[0], hi[1], hi[2])
            - share(w[a].home()[n]) * u[a].home()[n];
    }
    div
}
