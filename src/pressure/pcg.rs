//! Preconditioned conjugate gradients over the tiles of the system, with f64 reductions summed in
//! slot order (bit-identical whatever the thread count).

use super::operator::Poisson;
use crate::grid::{Field, Halo, Topology, WholeGrid};
use rayon::prelude::*;

/// What a solve did.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct SolveInfo {
    /// Iterations run.
    pub iterations: u32,
    /// Final residual: max |r| / max |b| (the paper's relative L∞ norm).
    pub residual: f64,
    /// Whether the tolerance was reached.
    pub converged: bool,
    /// Bytes the solve held besides its inputs: its vectors and the preconditioner.
    pub scratch_bytes: usize,
    /// Milliseconds building the preconditioner (multigrid hierarchy, incomplete factor).
    pub setup_ms: f64,
    /// Milliseconds iterating (the refinement included).
    pub iterate_ms: f64,
}

/// A symmetric preconditioner z ≈ A⁻¹ r.
pub trait Preconditioner: Sync {
    /// Writes z for the residual r (both zero outside the unknowns).
    fn apply(&self, topology: &Topology, r: &Field<f32>, z: &mut Field<f32>);

    /// Bytes it holds (hierarchy, factors, scratch).
    fn memory_bytes(&self) -> usize {
        0
    }
}

/// Bytes of one `T` field on `topology`.
fn field_bytes<T>(topology: &Topology) -> usize {
    (topology.len() + 1) * std::mem::size_of::<[T; crate::grid::TILE_VOXELS]>()
}

/// Σ a·b over the system tiles, in f64.
pub fn dot(op: &Poisson, a: &Field<f32>, b: &Field<f32>) -> f64 {
    dot_on(op, a, b, &Topology::empty(), &WholeGrid)
}

/// [`dot`] over every process's owned tiles (`topology` orders the sum).
fn dot_on(
    op: &Poisson,
    a: &Field<f32>,
    b: &Field<f32>,
    topology: &Topology,
    halo: &dyn Halo,
) -> f64 {
    let parts: Vec<f64> = (0..a.len())
        .into_par_iter()
        .map(|s| {
            if !op.in_system[s] || !halo.owns(s) {
                return 0.0;
            }
            let (x, y) = (a.tile(s), b.tile(s));
            let mut acc = [0.0f64; 4];
            for n in (0..512).step_by(4) {
                for k in 0..4 {
                    acc[k] += x[n + k] as f64 * y[n + k] as f64;
                }
            }
            acc.iter().sum()
        })
        .collect();
    halo.sum(topology, &parts)
}

/// max |a| over the system tiles.
pub fn max_abs(op: &Poisson, a: &Field<f32>) -> f64 {
    max_abs_on(op, a, &WholeGrid)
}

/// [`max_abs`] over every process's owned tiles.
fn max_abs_on(op: &Poisson, a: &Field<f32>, halo: &dyn Halo) -> f64 {
    let local = (0..a.len())
        .into_par_iter()
        .map(|s| {
            if !op.in_system[s] || !halo.owns(s) {
                return 0.0;
            }
            a.tile(s).iter().fold(0.0f32, |m, v| m.max(v.abs())) as f64
        })
        .reduce(|| 0.0, f64::max);
    halo.max(local)
}

/// A x = 0 has x = 0: no iteration needed.
fn zero_solution(x: &mut Field<f32>) -> SolveInfo {
    x.fill(0.0);
    SolveInfo {
        iterations: 0,
        residual: 0.0,
        converged: true,
        scratch_bytes: 0,
        ..SolveInfo::default()
    }
}

/// Solves A x = b from the initial guess in x.
pub fn pcg(
    topology: &Topology,
    op: &Poisson,
    b: &Field<f32>,
    x: &mut Field<f32>,
    pre: &dyn Preconditioner,
    tolerance: f64,
    max_iterations: u32,
) -> SolveInfo {
    pcg_on(
        topology,
        op,
        b,
        x,
        pre,
        tolerance,
        max_iterations,
        &WholeGrid,
    )
}

/// [`pcg`] over this process's share `halo` of the tiles: reductions over every process, the
/// preconditioned residual's layers facing the owned tiles refreshed before it spreads, so x and
/// the search direction stay current there, all A's stencil reads (the rest of the ghosts goes
/// stale; the callers refresh x whole when the solve is done). Collective.
#[allow(clippy::too_many_arguments)]
fn pcg_on(
    topology: &Topology,
    op: &Poisson,
    b: &Field<f32>,
    x: &mut Field<f32>,
    pre: &dyn Preconditioner,
    tolerance: f64,
    max_iterations: u32,
    halo: &dyn Halo,
) -> SolveInfo {
    let max_abs = |a: &Field<f32>| max_abs_on(op, a, halo);
    let dot = |a: &Field<f32>, b: &Field<f32>| dot_on(op, a, b, topology, halo);
    let bnorm = max_abs(b);
    if bnorm == 0.0 {
        return zero_solution(x);
    }
    // r now; z and p once iterating (q = A p lives in z's storage: z is spent once p has taken it
    // and is not needed again until the next preconditioner application); and the
    // preconditioner's own.
    let scratch = field_bytes::<f32>(topology);
    let mut r = Field::new(topology, 0.0f32);
    halo.refresh(x);
    op.apply(topology, x, &mut r);
    subtract_from(&mut r, b);
    let mut residual = max_abs(&r) / bnorm;
    if residual <= tolerance {
        return SolveInfo {
            iterations: 0,
            residual,
            converged: true,
            scratch_bytes: scratch,
            ..SolveInfo::default()
        };
    }
    let mut z = Field::new(topology, 0.0f32);
    pre.apply(topology, &r, &mut z);
    // The search direction is made of z and read only by A's 7-point stencil.
    halo.refresh_faces(&mut z);
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    let mut it = 0;
    while it < max_iterations {
        it += 1;
        let q = &mut z;
        op.apply(topology, &p, q);
        let q = &*q;
        let pq = dot(&p, q);
        if pq <= 0.0 || !pq.is_finite() {
            break;
        }
        let alpha = (rz / pq) as f32;
        step_along(op, x, &mut r, (&p, q), alpha);
        residual = max_abs(&r) / bnorm;
        if residual <= tolerance {
            return SolveInfo {
                iterations: it,
                residual,
                converged: true,
                scratch_bytes: 3 * scratch + pre.memory_bytes(),
                ..SolveInfo::default()
            };
        }
        pre.apply(topology, &r, &mut z);
        halo.refresh_faces(&mut z);
        let rz_new = dot(&r, &z);
        let beta = (rz_new / rz) as f32;
        rz = rz_new;
        next_direction(op, &mut p, &z, beta);
    }
    SolveInfo {
        iterations: it,
        residual,
        converged: residual <= tolerance,
        scratch_bytes: 3 * scratch + pre.memory_bytes(),
        ..SolveInfo::default()
    }
}

/// r = b − r (r holding A x).
fn subtract_from(r: &mut Field<f32>, b: &Field<f32>) {
    r.tiles_mut()
        .par_iter_mut()
        .zip(b.tiles().par_iter())
        .for_each(|(rt, bt)| {
            for n in 0..512 {
                rt[n] = bt[n] - rt[n];
            }
        });
}

/// x += α p and r −= α q on the system's tiles (`pq`: the direction p and q = A p).
fn step_along(
    op: &Poisson,
    x: &mut Field<f32>,
    r: &mut Field<f32>,
    (p, q): (&Field<f32>, &Field<f32>),
    alpha: f32,
) {
    x.tiles_mut()
        .par_iter_mut()
        .zip(r.tiles_mut().par_iter_mut())
        .zip(p.tiles().par_iter().zip(q.tiles().par_iter()))
        .enumerate()
        .for_each(|(s, ((xt, rt), (pt, qt)))| {
            if op.in_system[s] {
                for n in 0..512 {
                    xt[n] += alpha * pt[n];
                    rt[n] -= alpha * qt[n];
                }
            }
        });
}

/// p = z + β p on the system's tiles.
fn next_direction(op: &Poisson, p: &mut Field<f32>, z: &Field<f32>, beta: f32) {
    p.tiles_mut()
        .par_iter_mut()
        .zip(z.tiles().par_iter())
        .enumerate()
        .for_each(|(s, (pt, zt))| {
            if op.in_system[s] {
                for n in 0..512 {
                    pt[n] = zt[n] + beta * pt[n];
                }
            }
        });
}

/// The true residual r = b − A x of a solution (f32 or f64), accumulated in f64: returns max |r| and
/// writes r (rounded to f32) for the next correction.
pub fn residual_f64<T: Copy + Send + Sync + Into<f64>>(
    topology: &Topology,
    op: &Poisson,
    b: &Field<f32>,
    x: &Field<T>,
    r: &mut Field<f32>,
) -> f64 {
    residual_f64_on(topology, op, b, x, r, &WholeGrid)
}

/// [`residual_f64`] on this process's owned tiles (zero elsewhere), the maximum over every
/// process's. x's ghosts must be current. Collective.
fn residual_f64_on<T: Copy + Send + Sync + Into<f64>>(
    topology: &Topology,
    op: &Poisson,
    b: &Field<f32>,
    x: &Field<T>,
    r: &mut Field<f32>,
    halo: &dyn Halo,
) -> f64 {
    let local = r
        .tiles_mut()
        .par_iter_mut()
        .enumerate()
        .map(|(s, rt)| {
            *rt = [0.0; 512];
            if !op.in_system[s] || !halo.owns(s) {
                return 0.0;
            }
            let xn = x.neighborhood(topology, s);
            let w = [
                op.weights[0].neighborhood(topology, s),
                op.weights[1].neighborhood(topology, s),
                op.weights[2].neighborhood(topology, s),
            ];
            let (d, bt) = (op.diag.tile(s), b.tile(s));
            let mut worst = 0.0f64;
            for n in 0..512 {
                if d[n] <= 0.0 {
                    continue;
                }
                let l = crate::grid::local_coord(n);
                let mut ax = d[n] as f64 * xn.home()[n].into();
                for a in 0..3 {
                    let mut lo = l;
                    lo[a] -= 1;
                    let mut hi = l;
                    hi[a] += 1;
                    let (xl, xh): (f64, f64) = (
                        xn.at(lo[0], lo[1], lo[2]).into(),
                        xn.at(hi[0], hi[1], hi[2]).into(),
                    );
                    ax -= w[a].home()[n] as f64 * xl + w[a].at(hi[0], hi[1], hi[2]) as f64 * xh;
                }
                let v = bt[n] as f64 - ax;
                rt[n] = v as f32;
                worst = worst.max(v.abs());
            }
            worst
        })
        .reduce(|| 0.0, f64::max);
    halo.max(local)
}

/// Solves A x = b to `tolerance` even below what f32 vectors can hold: PCG in f32 when the
/// tolerance allows (checked against the true residual at the end), otherwise iterative
/// refinement around an f64 solution, each correction an f32 PCG solve. The reported residual is
/// always the true one of the returned solution, computed in f64.
pub fn pcg_refined(
    topology: &Topology,
    op: &Poisson,
    b: &Field<f32>,
    x: &mut Field<f32>,
    pre: &dyn Preconditioner,
    tolerance: f64,
    max_iterations: u32,
) -> SolveInfo {
    pcg_refined_on(
        topology,
        op,
        b,
        x,
        pre,
        tolerance,
        max_iterations,
        &WholeGrid,
    )
}

/// [`pcg_refined`] over this process's share `halo` of the tiles; x's ghosts are current on
/// return. Collective.
#[allow(clippy::too_many_arguments)]
pub fn pcg_refined_on(
    topology: &Topology,
    op: &Poisson,
    b: &Field<f32>,
    x: &mut Field<f32>,
    pre: &dyn Preconditioner,
    tolerance: f64,
    max_iterations: u32,
    halo: &dyn Halo,
) -> SolveInfo {
    let pcg = |b: &Field<f32>, x: &mut Field<f32>, tol: f64, iters: u32| {
        pcg_on(topology, op, b, x, pre, tol, iters, halo)
    };
    let bnorm = max_abs_on(op, b, halo);
    if bnorm == 0.0 {
        return zero_solution(x);
    }
    // What one f32 solve can reach, relative to its right-hand side.
    const F32_FLOOR: f64 = 2e-6;
    let mut done = 0;
    if tolerance >= F32_FLOOR {
        // Within f32's reach: one solve, confirmed by its true residual; refined only if the
        // recursive residual was optimistic.
        let info = pcg(b, x, tolerance, max_iterations);
        halo.refresh(x);
        let mut r = Field::new(topology, 0.0f32);
        let residual = residual_f64_on(topology, op, b, x, &mut r, halo) / bnorm;
        if residual <= tolerance || !info.converged || info.iterations >= max_iterations {
            return SolveInfo {
                residual,
                converged: residual <= tolerance,
                scratch_bytes: info.scratch_bytes + field_bytes::<f32>(topology),
                ..info
            };
        }
        done = info.iterations;
    }
    let mut x64 = Field::new(topology, 0.0f64);
    widen_into(&mut x64, x);
    let mut r = Field::new(topology, 0.0f32);
    let mut d = Field::new(topology, 0.0f32);
    let mut iterations = done;
    halo.refresh(&mut x64);
    let mut residual = residual_f64_on(topology, op, b, &x64, &mut r, halo) / bnorm;
    for _round in 0..8 {
        if residual <= tolerance || iterations >= max_iterations {
            break;
        }
        // Solve A d = r far enough that this round gains what f32 allows.
        let inner = (tolerance / residual).clamp(F32_FLOOR, 0.5);
        d.fill(0.0);
        let info = pcg(&r, &mut d, inner, max_iterations - iterations);
        halo.refresh(&mut d);
        iterations += info.iterations.max(1);
        add_widened(&mut x64, &d);
        let next = residual_f64_on(topology, op, b, &x64, &mut r, halo) / bnorm;
        let stalled = next > 0.9 * residual;
        residual = next;
        if stalled {
            break;
        }
    }
    narrow_into(x, &x64);
    SolveInfo {
        iterations,
        residual,
        converged: residual <= tolerance,
        // x in f64; r and d; the inner solves' r, z (sharing q) and p.
        scratch_bytes: field_bytes::<f64>(topology)
            + 5 * field_bytes::<f32>(topology)
            + pre.memory_bytes(),
        ..SolveInfo::default()
    }
}

/// a = b, widened to f64.
fn widen_into(a: &mut Field<f64>, b: &Field<f32>) {
    a.tiles_mut()
        .par_iter_mut()
        .zip(b.tiles().par_iter())
        .for_each(|(at, bt)| {
            for n in 0..512 {
                at[n] = bt[n] as f64;
            }
        });
}

/// a += b, b widened to f64.
fn add_widened(a: &mut Field<f64>, b: &Field<f32>) {
    a.tiles_mut()
        .par_iter_mut()
        .zip(b.tiles().par_iter())
        .for_each(|(at, bt)| {
            for n in 0..512 {
                at[n] += bt[n] as f64;
            }
        });
}

/// a = b, rounded to f32.
fn narrow_into(a: &mut Field<f32>, b: &Field<f64>) {
    a.tiles_mut()
        .par_iter_mut()
        .zip(b.tiles().par_iter())
        .for_each(|(at, bt)| {
            for n in 0..512 {
                at[n] = bt[n] as f32;
            }
        });
}
