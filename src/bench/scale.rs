//! `exnb bench scale`: the paper's dam break at growing resolution, each size in a child process
//! of its own (so peak RSS is that size's), reduced per phase to time, time per active voxel and
//! the ratio to a **floor**: the bytes the phase must at least read and write, over the copy
//! bandwidth this process measures after its run. The table every speed and memory figure is
//! quoted from.

use super::BenchError;
use crate::pressure::MultigridParams;
use crate::sim::stats::StepStats;
use crate::sim::{Scene, Simulation};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The scene: the paper's dam break with cylinders (`scenes/dam_break.toml`).
const DAM_BREAK: &str = include_str!("../../scenes/dam_break.toml");

/// Bytes per active voxel a grid phase must read and write at the least (f32 fields, each read
/// once and written once), and whether the phase is a grid phase (else a particle phase, whose
/// floor is per particle). Without particles, `advect` is the grid's advection.
fn floor_bytes(phase: &str, with_particles: bool) -> Option<(f64, bool)> {
    Some(match phase {
        // φ, u, v, w read; the same written.
        "grid_advect" => (32.0, true),
        "advect" if !with_particles => (32.0, true),
        // φ read and written.
        "reinit" => (8.0, true),
        // φ and u, v, w read; u, v, w written.
        "extrapolate" => (28.0, true),
        // Every field (φ, u, v, w, p) read and written onto the new tiles, φ read to find them.
        "topology" => (44.0, true),
        // φ, u, v, w read; p, u, v, w written.
        "projection" => (32.0, true),
        // φ, u, v, w read; the heat written.
        "transition" => (20.0, true),
        // A liquid particle (position, velocity, affine matrix, heat: 64 B) read and written.
        "advect" | "position_correct" | "grid_transfer" | "surface_reconstruct" | "reseed" => {
            (128.0, false)
        }
        _ => return None,
    })
}

/// Bytes per unknown one MGPCG iteration must move at the least, counting the passes the
/// iteration makes, each reading and writing its fields once:
/// - CG itself: the operator (p, the diagonal and three face weights read, A·p written: 24 B),
///   two dot products (16 B), three vector updates (36 B) and the residual's norm (4 B): 80 B;
/// - the V-cycle on the finest level: `smooth` red-black sweeps before and after the coarse
///   correction, each two colour passes that read x, b, the diagonal and three weights and
///   write x (28 B a pass), the residual computed inside the restriction (x, b, the diagonal and
///   three weights read, an eighth written: 24.5 B) and prolongation (an eighth read, x read and
///   written: 8.5 B); every coarser level an eighth of the one above with twice the sweeps
///   (the sweeps × 4/3 over the levels, the rest × 8/7). Boundary-only sweeps are left out
///   (they cover a fraction of the tiles), and the face weights are counted whole although
///   tiles without walls or obstacles hold none.
fn cg_iteration_bytes(smooth: u32) -> f64 {
    let sweeps = 2.0 * smooth as f64 * 2.0 * 28.0;
    80.0 + sweeps * 4.0 / 3.0 + (24.5 + 8.5) * 8.0 / 7.0
}

/// One phase of one size.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PhaseRow {
    /// The phase as `stats.jsonl` names it.
    pub phase: String,
    /// Mean seconds per step (steps after the first).
    pub seconds: f64,
    /// Share of the step.
    pub share: f64,
    /// Nanoseconds per active voxel.
    pub ns_per_active_voxel: f64,
    /// Seconds the floor allows (bytes it must move / copy bandwidth).
    pub floor_seconds: f64,
    /// seconds / floor_seconds.
    pub over_floor: f64,
    /// Whether the phase works on the grid (else on particles).
    pub grid_phase: bool,
}

/// One resolution.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ScaleCase {
    /// Cells along x (the longest axis).
    pub resolution: u32,
    /// Cells per axis.
    pub cells: [i32; 3],
    /// The method.
    pub method: String,
    /// Worker threads.
    pub threads: usize,
    /// Steps run, and steps averaged (all after the first).
    pub steps: u64,
    /// Simulated seconds.
    pub simulated_s: f64,
    /// Mean active voxels over the averaged steps.
    pub active_voxels: f64,
    /// Mean particles over the averaged steps.
    pub particles: f64,
    /// Mean seconds per step.
    pub step_s: f64,
    /// step_s per active voxel, in nanoseconds.
    pub ns_per_active_voxel: f64,
    /// Mean effective CFL number (max |u|·dt/h) of the averaged steps, and the scene's.
    pub effective_cfl: f64,
    /// `solver.cfl`.
    pub cfl: f64,
    /// Steps taken over the steps the CFL number alone would need for the same simulated time
    /// ([`ideal_steps`]): 1 when every step travels the CFL number of cells (or is `time.max_dt`).
    pub steps_over_ideal: f64,
    /// Mean CG iterations per step.
    pub cg_iterations: f64,
    /// Seconds per CG iteration: the time iterating over the iterations (the preconditioner's
    /// build and the operator's assembly are not iterations).
    pub cg_iteration_s: f64,
    /// Mean seconds per step building the preconditioner (the multigrid hierarchy).
    pub cg_setup_s: f64,
    /// cg_iteration_s over what an iteration must move at the copy bandwidth.
    pub cg_iteration_over_floor: f64,
    /// The largest `memory_bytes` any step reported.
    pub memory_bytes: u64,
    /// The heap's high-water mark within a step, measured by the counting allocator (the largest
    /// over the steps; zero where exnb's allocator is not installed).
    pub heap_peak_bytes: u64,
    /// heap_peak_bytes / memory_bytes.
    pub heap_over_memory: f64,
    /// Peak resident set of the process that ran it.
    pub peak_rss_bytes: u64,
    /// peak_rss_bytes / memory_bytes.
    pub rss_over_memory: f64,
    /// Resident set before the scene was built: the program itself (binary, libraries, thread
    /// stacks), which no scene's `memory_bytes` includes.
    pub baseline_rss_bytes: u64,
    /// (peak_rss_bytes − baseline_rss_bytes) / memory_bytes: what the run added to the process.
    pub rss_growth_over_memory: f64,
    /// Peak RSS per active voxel (bytes).
    pub rss_per_active_voxel: f64,
    /// Copy bandwidth measured after the run (bytes read + written per second).
    pub copy_bandwidth: f64,
    /// Per phase, in the order the step runs them.
    pub phases: Vec<PhaseRow>,
}

/// Copy bandwidth in bytes (read + written) per second: the median of several parallel copies of
/// a buffer far larger than the caches.
pub fn copy_bandwidth() -> f64 {
    let n = 32 << 20; // 128 MB of f32
    let src: Vec<f32> = (0..n).into_par_iter().map(|i| i as f32).collect();
    let mut dst = vec![0.0f32; n];
    let chunk = 1 << 16;
    let seconds = super::median_seconds(5, || {
        dst.par_chunks_mut(chunk)
            .zip(src.par_chunks(chunk))
            .for_each(|(d, s)| d.copy_from_slice(s));
        std::hint::black_box(&dst);
    });
    2.0 * 4.0 * n as f64 / seconds
}

/// The dam break at `resolution` cells along x with `method`.
pub fn scene(resolution: u32, method: &str) -> Result<Scene, BenchError> {
    let over = [
        format!("domain.resolution={resolution}"),
        format!("solver.method={method}"),
    ];
    Ok(Scene::parse(DAM_BREAK, "scenes/dam_break.toml", &over)?)
}

/// What one run measured, before it is reduced to a [`ScaleCase`].
struct Measured {
    cells: [i32; 3],
    log: Vec<StepStats>,
    simulated_s: f64,
    heap_peak_bytes: u64,
    peak_rss_bytes: u64,
    baseline_rss_bytes: u64,
    copy_bandwidth: f64,
}

/// Runs one size in this process, for one frame or `steps` steps (whichever ends first).
pub fn run_case(
    resolution: u32,
    method: &str,
    steps: Option<u64>,
) -> Result<ScaleCase, BenchError> {
    // rayon's pool starts on first use: start it before the baseline, its threads are the
    // program's.
    rayon::current_num_threads();
    let baseline_rss_bytes = super::memory::current_rss();
    let scene = scene(resolution, method)?;
    let (cfl, max_dt) = (scene.solver.cfl, scene.time.max_dt);
    let mut sim = Simulation::new(scene)?;
    let with_particles = sim.plan.has_particles();
    let mut log: Vec<StepStats> = Vec::new();
    let mut heap_peak = 0usize;
    let frame_end = sim.frame_end_time();
    while sim.time < frame_end - 1e-9 && steps.is_none_or(|n| (log.len() as u64) < n) {
        let dt = sim.choose_dt();
        crate::heap::reset_peak();
        let s = sim.step(dt);
        heap_peak = heap_peak.max(crate::heap::peak_bytes());
        if let Some(what) = s.non_finite() {
            return Err(BenchError::Child {
                case: format!("{resolution}"),
                message: format!("{what} went non-finite at step {}", s.step),
            });
        }
        log.push(s);
    }
    let (cells, simulated_s) = (sim.domain.cells, sim.time);
    drop(sim);
    // Peak RSS before the bandwidth test's buffers exist.
    let peak_rss_bytes = super::memory::peak_rss();
    let m = Measured {
        cells,
        log,
        simulated_s,
        heap_peak_bytes: heap_peak as u64,
        peak_rss_bytes,
        baseline_rss_bytes,
        copy_bandwidth: copy_bandwidth(),
    };
    Ok(reduce(
        resolution,
        method,
        (cfl, max_dt),
        with_particles,
        &m,
    ))
}

/// How many steps of the plain CFL limit (`cfl` cells at the step's own largest speed, capped
/// at `max_dt`) would cover the time `log`'s steps covered: per step, its length over that
/// limit's. Steps shortened by gravity's look-ahead or by a frame's end count as fractions.
pub fn ideal_steps(log: &[StepStats], cfl: f64, max_dt: f64) -> f64 {
    log.iter().map(|s| (s.cfl / cfl).max(s.dt / max_dt)).sum()
}

fn reduce(
    resolution: u32,
    method: &str,
    (cfl, max_dt): (f64, f64),
    with_particles: bool,
    m: &Measured,
) -> ScaleCase {
    let (log, copy) = (&m.log[..], m.copy_bandwidth);
    let avg = if log.len() > 1 { &log[1..] } else { log };
    let n = avg.len().max(1) as f64;
    let mean = |f: &dyn Fn(&StepStats) -> f64| avg.iter().map(f).sum::<f64>() / n;
    let voxels = mean(&|s| s.active_voxels as f64);
    let particles = mean(&|s| s.particles as f64);
    let step_s = mean(&|s| s.timings_ms.get("total").unwrap_or(0.0)) * 1e-3;
    let mut phases = Vec::new();
    if let Some(first) = avg.first() {
        for (phase, _) in first.timings_ms.phases() {
            let Some((bytes, grid_phase)) = floor_bytes(phase, with_particles) else {
                continue;
            };
            let seconds = mean(&|s| s.timings_ms.get(phase).unwrap_or(0.0)) * 1e-3;
            let items = if grid_phase { voxels } else { particles };
            let floor_seconds = bytes * items / copy;
            phases.push(PhaseRow {
                phase: phase.to_string(),
                seconds,
                share: seconds / step_s.max(1e-30),
                ns_per_active_voxel: seconds * 1e9 / voxels.max(1.0),
                floor_seconds,
                over_floor: seconds / floor_seconds.max(1e-30),
                grid_phase,
            });
        }
    }
    let cg_iterations = mean(&|s| s.cg_iterations as f64);
    let unknowns = mean(&|s| s.pressure_unknowns as f64);
    let sub = |s: &StepStats, k: &str| s.timings_ms.get(k).unwrap_or(0.0) * 1e-3;
    let cg_iteration_s = mean(&|s| sub(s, "cg_iterate")) / cg_iterations.max(1.0);
    let cg_floor_s = cg_iteration_bytes(MultigridParams::default().smooth) * unknowns / copy;
    let memory_bytes = log.iter().map(|s| s.memory_bytes).max().unwrap_or(0);
    let per_memory = |b: u64| b as f64 / memory_bytes.max(1) as f64;
    ScaleCase {
        resolution,
        cells: m.cells,
        method: method.to_string(),
        threads: rayon::current_num_threads(),
        steps: log.len() as u64,
        simulated_s: m.simulated_s,
        active_voxels: voxels,
        particles,
        step_s,
        ns_per_active_voxel: step_s * 1e9 / voxels.max(1.0),
        effective_cfl: mean(&|s| s.cfl),
        cfl,
        steps_over_ideal: log.len() as f64 / ideal_steps(log, cfl, max_dt).max(1e-30),
        cg_iterations,
        cg_iteration_s,
        cg_setup_s: mean(&|s| sub(s, "cg_setup")),
        cg_iteration_over_floor: cg_iteration_s / cg_floor_s.max(1e-30),
        memory_bytes,
        heap_peak_bytes: m.heap_peak_bytes,
        heap_over_memory: per_memory(m.heap_peak_bytes),
        peak_rss_bytes: m.peak_rss_bytes,
        rss_over_memory: per_memory(m.peak_rss_bytes),
        baseline_rss_bytes: m.baseline_rss_bytes,
        rss_growth_over_memory: per_memory(m.peak_rss_bytes.saturating_sub(m.baseline_rss_bytes)),
        rss_per_active_voxel: m.peak_rss_bytes as f64 / voxels.max(1.0),
        copy_bandwidth: copy,
        phases,
    }
}

/// Runs every size, each in a child process of `exe` (this program), for one frame or at most
/// `steps` steps.
pub fn run_all(
    exe: &std::path::Path,
    sizes: &[u32],
    method: &str,
    steps: Option<u64>,
    threads: Option<usize>,
) -> Vec<Result<ScaleCase, BenchError>> {
    sizes
        .iter()
        .map(|&r| {
            let child = |message: String| BenchError::Child {
                case: format!("{r}"),
                message,
            };
            let mut cmd = std::process::Command::new(exe);
            cmd.args([
                "bench",
                "scale",
                "--case",
                &r.to_string(),
                "--method",
                method,
            ]);
            if let Some(n) = steps {
                cmd.args(["--steps", &n.to_string()]);
            }
            if let Some(t) = threads {
                cmd.args(["--threads", &t.to_string()]);
            }
            eprintln!("bench scale: {r} ({method})");
            let out = cmd.output().map_err(|e| child(e.to_string()))?;
            if !out.status.success() {
                return Err(child(String::from_utf8_lossy(&out.stderr).into_owned()));
            }
            serde_json::from_slice(&out.stdout).map_err(|e| child(e.to_string()))
        })
        .collect()
}
