//! The pressure solvers side by side on the same problems: a box of liquid and a dam-break frame.

use crate::grid::{tile_origin, Field, Topology};
use crate::pressure::{
    max_abs, pcg_refined, Direct, Jacobi, Mic0, Multigrid, MultigridParams, Poisson, SolveInfo,
};
use crate::sim::Scene;
use crate::sim::Simulation;
use serde::Serialize;
use std::time::Instant;

/// One solver on one problem.
#[derive(Debug, Serialize)]
pub struct SolverRun {
    /// `mgpcg`, `mic0`, `jacobi` or `direct`.
    pub solver: &'static str,
    /// Iterations to the tolerance.
    pub iterations: u32,
    /// Seconds for the whole solve (set-up included).
    pub seconds: f64,
    /// Seconds per iteration.
    pub seconds_per_iteration: f64,
    /// Final relative L∞ residual.
    pub residual: f64,
    /// Whether it reached the tolerance.
    pub converged: bool,
    /// Multigrid levels (MGPCG only).
    pub levels: usize,
}

/// One problem.
#[derive(Debug, Serialize)]
pub struct Problem {
    /// `box` or `dam_break`.
    pub name: String,
    /// Cells per axis of the domain.
    pub cells: [i32; 3],
    /// Pressure unknowns.
    pub unknowns: usize,
    /// Tolerance (relative L∞ residual).
    pub tolerance: f64,
    /// Each solver.
    pub runs: Vec<SolverRun>,
}

/// A deterministic rhs in [-1, 1] on the unknowns.
fn noise_rhs(topo: &Topology, op: &Poisson) -> Field<f32> {
    let mut b = Field::new(topo, 0.0f32);
    for s in 0..topo.len() {
        let o = tile_origin(topo.coord(s));
        let d = op.diag.tile(s);
        for (n, v) in b.tile_mut(s).iter_mut().enumerate() {
            if d[n] > 0.0 {
                let c = crate::grid::voxel_coord(o, n);
                let mut h = (c[0] as u32).wrapping_mul(73856093)
                    ^ (c[1] as u32).wrapping_mul(19349663)
                    ^ (c[2] as u32).wrapping_mul(83492791);
                h ^= h >> 13;
                h = h.wrapping_mul(0x5bd1e995);
                *v = (h >> 8) as f32 / (1u32 << 23) as f32 - 1.0;
            }
        }
    }
    b
}

/// Runs every solver named in `solvers` on (topo, op, b).
pub fn compare(
    topo: &Topology,
    op: &Poisson,
    b: &Field<f32>,
    tolerance: f64,
    solvers: &[&'static str],
) -> Vec<SolverRun> {
    let mut runs = Vec::new();
    for &name in solvers {
        let mut x = Field::new(topo, 0.0f32);
        let mut levels = 0;
        let start = Instant::now();
        let info: SolveInfo = match name {
            "mgpcg" => {
                let mg = Multigrid::new(topo, op, MultigridParams::default());
                levels = mg.levels();
                pcg_refined(topo, op, b, &mut x, &mg, tolerance, 500)
            }
            "mic0" => pcg_refined(topo, op, b, &mut x, &Mic0::new(topo, op), tolerance, 5000),
            "jacobi" => pcg_refined(topo, op, b, &mut x, &Jacobi { op }, tolerance, 20000),
            "direct" => match Direct::new(topo, op, 0.0) {
                Ok(d) => {
                    d.solve(b, &mut x);
                    let mut r = Field::new(topo, 0.0f32);
                    op.apply(topo, &x, &mut r);
                    for s in 0..topo.len() {
                        for n in 0..512 {
                            r.tile_mut(s)[n] = b.tile(s)[n] - r.tile(s)[n];
                        }
                    }
                    let res = max_abs(op, &r) / max_abs(op, b);
                    SolveInfo {
                        iterations: 1,
                        residual: res,
                        converged: res <= tolerance,
                        scratch_bytes: 0,
                        ..SolveInfo::default()
                    }
                }
                Err(_) => continue,
            },
            _ => continue,
        };
        let seconds = start.elapsed().as_secs_f64();
        runs.push(SolverRun {
            solver: name,
            iterations: info.iterations,
            seconds,
            seconds_per_iteration: seconds / info.iterations.max(1) as f64,
            residual: info.residual,
            converged: info.converged,
            levels,
        });
    }
    runs
}

/// A box of liquid, `n` cells a side, filled to 90 % of its height under an open top, with a noise
/// right-hand side (harder than any physical one).
pub fn box_problem(n: i64) -> (Simulation, Topology, Poisson, Field<f32>) {
    let toml = "name = \"box\"\n[domain]\nmax = [1.0, 1.0, 1.0]\n\
                [[liquid]]\nshape = \"box\"\nmin = [-1.0, -1.0, -1.0]\nmax = [2.0, 0.9, 2.0]\n";
    let scene = Scene::parse(toml, "<bench box>", &[format!("domain.resolution={n}")])
        .expect("the bench scene is valid");
    let sim = Simulation::new(scene).expect("levelset is built");
    let (topo, op, _) = sim.projection_problem(1.0 / 120.0);
    let b = noise_rhs(&topo, &op);
    (sim, topo, op, b)
}

/// The dam break at `resolution`, run to `time`, and the projection problem of its next step.
pub fn dam_problem(resolution: i64, time: f64) -> (Simulation, Topology, Poisson, Field<f32>) {
    let scene = Scene::default_scene(&[format!("domain.resolution={resolution}")])
        .expect("the embedded scene is valid");
    let mut sim = Simulation::new(scene).expect("levelset is built");
    while sim.time < time {
        sim.run_frame(|_| {}).expect("the dam break runs");
    }
    let dt = sim.choose_dt();
    let (topo, op, b) = sim.projection_problem(dt);
    (sim, topo, op, b)
}

/// `exnb bench pressure`: every solver on boxes and dam-break frames at the given sizes.
pub fn run(sizes: &[i64], tolerance: f64, with_slow: bool) -> Vec<Problem> {
    let mut out = Vec::new();
    for &n in sizes {
        let solvers: Vec<&'static str> = if with_slow || n <= 64 {
            vec!["mgpcg", "mic0", "jacobi", "direct"]
        } else {
            vec!["mgpcg", "mic0"]
        };
        let solvers: Vec<&'static str> = solvers
            .into_iter()
            .filter(|s| *s != "direct" || n <= 48)
            .collect();
        for (name, (sim, topo, op, b)) in
            [("box", box_problem(n)), ("dam_break", dam_problem(n, 0.3))]
        {
            let runs = compare(&topo, &op, &b, tolerance, &solvers);
            out.push(Problem {
                name: name.into(),
                cells: sim.domain.cells,
                unknowns: op.unknowns,
                tolerance,
                runs,
            });
            eprintln!("bench pressure: {name} {n} done");
        }
    }
    out
}
