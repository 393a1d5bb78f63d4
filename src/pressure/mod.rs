//! Pressure projection: the variational, ghost-fluid Poisson problem on the liquid cells, its
//! solvers, and the velocity update that makes the flow divergence-free.

mod direct;
mod jacobi;
mod mic;
mod multigrid;
mod operator;
mod pcg;

pub use direct::{Direct, DirectError};
pub use jacobi::Jacobi;
pub use mic::Mic0;
pub use multigrid::{Multigrid, MultigridParams};
pub use operator::{ghost_theta, Poisson, THETA_MIN};
pub use pcg::{
    dot, max_abs, pcg, pcg_refined, pcg_refined_on, residual_f64, Preconditioner, SolveInfo,
};

use crate::grid::{local_coord, Field, Halo, SubField, Topology, WholeGrid, TILE_VOXELS};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// What a projection did.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct ProjectionStats {
    /// Unknowns (liquid cells with an open face).
    pub unknowns: usize,
    /// The linear solve.
    pub solve: SolveInfo,
    /// Bytes the projection held at its peak besides the state: the operator, the right-hand
    /// side, the faces it set, and the solve's scratch (the solution is the pressure field).
    pub working_bytes: usize,
    /// Whether no liquid cell borders air: the liquid cannot change its volume, and a
    /// divergence asked of it (the controller's, a rate source's or drain's) is not applied.
    pub closed: bool,
}

/// The result of a projection besides the new velocity: the operator (whose weights later stages
/// reuse) and which faces the projection set (the sources of extrapolation).
pub struct Projection {
    /// Statistics.
    pub stats: ProjectionStats,
    /// The assembled operator, holding the face weights.
    pub op: Poisson,
    /// Per axis, 1 where the face was updated from pressure (`velocity::extrapolate` then marks
    /// the faces it fills with their layer number, 2 and up).
    pub valid: [Field<u8>; 3],
}

/// Makes `vel` divergence-free on the liquid (or of divergence `divergence` per second everywhere
/// in it, for volume control, plus what `local` adds per cell of a slot: sources and drains).
/// `pressure` (Pa) is the warm start and receives the new pressure. `weights` are the faces'
/// open fractions; `solid_velocity`, where obstacles move, the solid's velocity on the faces
/// (the closed part of a face carries it: Batty et al.'s ∇·(w u + (1 − w) u_solid) = 0). Over several processes (`halo`) the solve spans them
/// all and the pressure's and velocity's ghost tiles are current on return. Collective.
#[allow(clippy::too_many_arguments)]
pub fn project(
    topology: &Topology,
    phi: &Field<f32>,
    vel: &mut [Field<f32>; 3],
    pressure: &mut Field<f32>,
    weights: [SubField<f32>; 3],
    dt: f64,
    density: f64,
    h: f64,
    divergence: f64,
    local: Option<LocalDivergence>,
    solid_velocity: Option<&[SubField<f32>; 3]>,
    params: &PressureParams,
    halo: &dyn Halo,
) -> Projection {
    let op = Poisson::assemble_on(topology, phi, weights, halo);
    let sources = (divergence, local);
    let b = right_hand_side(topology, &op, vel, h, sources, solid_velocity, halo);
    // Warm start from the last pressure, in solver units P = Δt p / (ρ h), solved in place:
    // the pressure field is the solution vector, so the solve needs no field of its own.
    let to_solver = (dt / (density * h)) as f32;
    let x = pressure;
    x.tiles_mut()
        .par_iter_mut()
        .zip(op.diag.tiles().par_iter())
        .for_each(|(xt, d)| {
            for n in 0..512 {
                xt[n] = if d[n] > 0.0 { xt[n] * to_solver } else { 0.0 };
            }
        });
    let solve = solve_on(topology, &op, &b, x, params, halo);
    let valid = apply_pressure(topology, &op, phi, vel, x);
    let to_pa = (density * h / dt) as f32;
    x.tiles_mut().par_iter_mut().for_each(|xt| {
        for v in xt.iter_mut() {
            *v *= to_pa;
        }
    });
    let working_bytes = op.memory_bytes()
        + b.memory().bytes
        + valid.iter().map(|v| v.memory().bytes).sum::<usize>()
        + solve.scratch_bytes;
    Projection {
        stats: ProjectionStats {
            unknowns: op.unknowns,
            solve,
            working_bytes,
            closed: !op.has_dirichlet,
        },
        op,
        valid,
    }
}

/// The projection's right-hand side: the velocity's divergence (and the moving solids'), plus
/// the sources' divergence (`sources`: uniform, 1/s, and per cell), or without its mean in a
/// closed body of liquid.
fn right_hand_side(
    topology: &Topology,
    op: &Poisson,
    vel: &[Field<f32>; 3],
    h: f64,
    (divergence, local): (f64, Option<LocalDivergence>),
    solid_velocity: Option<&[SubField<f32>; 3]>,
    halo: &dyn Halo,
) -> Field<f32> {
    let mut b = op.divergence_rhs(topology, vel);
    if let Some(us) = solid_velocity {
        op.add_solid_divergence(topology, us, &mut b);
    }
    if let Some(local) = local {
        b.tiles_mut()
            .par_iter_mut()
            .zip(op.diag.tiles().par_iter())
            .enumerate()
            .for_each(|(s, (bt, d))| {
                let mut add = [0.0f32; TILE_VOXELS];
                local(s, &mut add);
                for n in 0..TILE_VOXELS {
                    if d[n] > 0.0 {
                        bt[n] += add[n] * h as f32;
                    }
                }
            });
    }
    if !op.has_dirichlet {
        // A closed body of liquid: its volume cannot change (no controller source), and the
        // right-hand side loses its mean so the singular system has a solution.
        remove_mean(topology, op, &mut b, halo);
    } else if divergence != 0.0 {
        let source = (divergence * h) as f32;
        b.tiles_mut()
            .par_iter_mut()
            .zip(op.diag.tiles().par_iter())
            .for_each(|(bt, d)| {
                for n in 0..512 {
                    if d[n] > 0.0 {
                        bt[n] += source;
                    }
                }
            });
    }
    b
}

/// Per slot, divergence (1/s) to add to its cells on top of the uniform one.
pub type LocalDivergence<'a> = &'a (dyn Fn(usize, &mut [f32; TILE_VOXELS]) + Sync);

/// Subtracts the mean of `b` over the unknowns (summed in slot order, in f64).
fn remove_mean(topology: &Topology, op: &Poisson, b: &mut Field<f32>, halo: &dyn Halo) {
    let parts: Vec<(f64, usize)> = (0..topology.len())
        .into_par_iter()
        .map(|s| {
            if !halo.owns(s) {
                return (0.0, 0);
            }
            let (bt, d) = (b.tile(s), op.diag.tile(s));
            let mut sum = 0.0f64;
            let mut n = 0;
            for i in 0..512 {
                if d[i] > 0.0 {
                    sum += bt[i] as f64;
                    n += 1;
                }
            }
            (sum, n)
        })
        .collect();
    let sums: Vec<f64> = parts.iter().map(|p| p.0).collect();
    let sum = halo.sum(topology, &sums);
    let n = halo.total(parts.iter().map(|p| p.1 as u64).sum());
    if n == 0 {
        return;
    }
    let mean = (sum / n as f64) as f32;
    b.tiles_mut()
        .par_iter_mut()
        .zip(op.diag.tiles().par_iter())
        .for_each(|(bt, d)| {
            for i in 0..512 {
                if d[i] > 0.0 {
                    bt[i] -= mean;
                }
            }
        });
}

/// Runs the configured solver on A x = b.
pub fn solve(
    topology: &Topology,
    op: &Poisson,
    b: &Field<f32>,
    x: &mut Field<f32>,
    params: &PressureParams,
) -> SolveInfo {
    solve_on(topology, op, b, x, params, &WholeGrid)
}

/// [`solve`] over this process's share `halo` of the tiles. Multigrid- and Jacobi-preconditioned
/// CG span the processes; MIC(0) and the direct solver are sequential by nature and run only on
/// one process (a distributed run refuses them before it starts). Collective.
pub fn solve_on(
    topology: &Topology,
    op: &Poisson,
    b: &Field<f32>,
    x: &mut Field<f32>,
    params: &PressureParams,
    halo: &dyn Halo,
) -> SolveInfo {
    assert!(
        !halo.is_distributed() || params.solver.spans_processes(),
        "a distributed run refuses the {:?} solver before it starts",
        params.solver
    );
    let (tol, iters) = (params.tolerance, params.max_iterations);
    let timed = |setup: Instant, iterate: Instant, info: SolveInfo| SolveInfo {
        setup_ms: (iterate - setup).as_secs_f64() * 1e3,
        iterate_ms: iterate.elapsed().as_secs_f64() * 1e3,
        ..info
    };
    let start = Instant::now();
    match params.solver {
        PressureSolver::Jacobi => {
            let info = pcg_refined_on(topology, op, b, x, &Jacobi { op }, tol, iters, halo);
            timed(start, start, info)
        }
        PressureSolver::Mic0 => {
            let pre = Mic0::new(topology, op);
            let built = Instant::now();
            timed(
                start,
                built,
                pcg_refined(topology, op, b, x, &pre, tol, iters),
            )
        }
        PressureSolver::Mgpcg => {
            let pre = Multigrid::new_on(topology, op, MultigridParams::default(), halo);
            let built = Instant::now();
            timed(
                start,
                built,
                pcg_refined_on(topology, op, b, x, &pre, tol, iters, halo),
            )
        }
        PressureSolver::Direct => match Direct::new(topology, op, 0.0) {
            Ok(d) => {
                d.solve(b, x);
                let mut r = Field::new(topology, 0.0f32);
                op.apply(topology, x, &mut r);
                let bn = max_abs(op, b).max(f64::MIN_POSITIVE);
                let mut worst = 0.0f64;
                for s in 0..topology.len() {
                    for n in 0..512 {
                        worst = worst.max((b.tile(s)[n] - r.tile(s)[n]).abs() as f64);
                    }
                }
                SolveInfo {
                    iterations: 1,
                    residual: worst / bn,
                    converged: worst / bn <= tol,
                    scratch_bytes: 0,
                    ..SolveInfo::default()
                }
            }
            // A singular (closed, all-Neumann) system has no Cholesky factor: fall back to CG.
            Err(_) => pcg(topology, op, b, x, &Mic0::new(topology, op), tol, iters),
        },
    }
}

/// u ← u − ∇P on every face next to an unknown, with the ghost-fluid pressure across the surface.
/// Returns the faces it set (the sources of extrapolation).
fn apply_pressure(
    topology: &Topology,
    op: &Poisson,
    phi: &Field<f32>,
    vel: &mut [Field<f32>; 3],
    x: &Field<f32>,
) -> [Field<u8>; 3] {
    let mut valid = [
        Field::new(topology, 0u8),
        Field::new(topology, 0u8),
        Field::new(topology, 0u8),
    ];
    for a in 0..3 {
        let mut below = [0; 3];
        below[a] = -1;
        let (va, ua) = (&mut valid[a], &mut vel[a]);
        va.tiles_mut()
            .par_iter_mut()
            .zip(ua.tiles_mut().par_iter_mut())
            .enumerate()
            .for_each(|(s, (vt, ut))| {
                let touches =
                    op.in_system[s] || topology.neighbor(s, below).is_some_and(|m| op.in_system[m]);
                if !touches {
                    return;
                }
                let w = op.weights[a].tile(s);
                let d = op.diag.neighborhood(topology, s);
                let p = phi.neighborhood(topology, s);
                let xn = x.neighborhood(topology, s);
                for n in 0..512 {
                    if w[n] <= 0.0 {
                        continue;
                    }
                    let l = local_coord(n);
                    let mut lo = l;
                    lo[a] -= 1;
                    let (ui, uj) = (d.at(lo[0], lo[1], lo[2]) > 0.0, d.home()[n] > 0.0);
                    let (pi, pj) = (p.at(lo[0], lo[1], lo[2]), p.home()[n]);
                    let (xi, xj) = (xn.at(lo[0], lo[1], lo[2]), xn.home()[n]);
                    if ui && uj {
                        ut[n] -= xj - xi;
                    } else if ui && pj >= 0.0 {
                        ut[n] += xi / ghost_theta(pi, pj);
                    } else if uj && pi >= 0.0 {
                        ut[n] -= xj / ghost_theta(pj, pi);
                    } else {
                        continue;
                    }
                    vt[n] = 1;
                }
            });
    }
    valid
}

/// Which linear solver the pressure projection uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PressureSolver {
    /// Conjugate gradients preconditioned by a multigrid V-cycle (McAdams et al. 2010).
    Mgpcg,
    /// Conjugate gradients with a diagonal (Jacobi) preconditioner.
    Jacobi,
    /// Conjugate gradients with modified incomplete Cholesky, MIC(0) (Bridson's book).
    Mic0,
    /// A direct sparse Cholesky factorisation (faer); small grids only, the reference answer.
    Direct,
}

impl PressureSolver {
    /// Whether the solver runs over several processes.
    pub fn spans_processes(self) -> bool {
        matches!(self, PressureSolver::Mgpcg | PressureSolver::Jacobi)
    }
}

/// `[pressure]`: the projection's linear solve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PressureParams {
    /// `mgpcg`, `jacobi`, `mic0` or `direct`.
    pub solver: PressureSolver,
    /// Stop when the residual's L∞ norm falls below this fraction of the right-hand side's.
    pub tolerance: f64,
    /// Give up after this many iterations (the step goes on; stats report the residual reached).
    pub max_iterations: u32,
}

impl Default for PressureParams {
    fn default() -> Self {
        PressureParams {
            solver: PressureSolver::Mgpcg,
            tolerance: 1e-3,
            max_iterations: 1000,
        }
    }
}
