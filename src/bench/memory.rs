//! Memory: what a scene costs, by the grid's own accounting (bytes per active voxel, bytes per
//! particle) and by the process's peak resident set, beside what a dense grid of the same
//! resolution would need. Each case runs in its own process (`exnb bench memory --case NAME`),
//! so the peak resident set is that case's alone.

use super::BenchError;
use crate::sim::Scene;
use crate::sim::Simulation;
use serde::{Deserialize, Serialize};

/// One measured case.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MemoryCase {
    /// Case name.
    pub case: String,
    /// Method.
    pub method: String,
    /// Cells per axis.
    pub cells: [i32; 3],
    /// Frames simulated.
    pub frames: u32,
    /// Largest number of active voxels over the run.
    pub active_voxels: u64,
    /// Largest particle count.
    pub particles: u64,
    /// Largest grid bytes (topology and every field) over the run.
    pub grid_bytes: u64,
    /// Largest particle bytes.
    pub particle_bytes: u64,
    /// Grid bytes per active voxel, at the step with the most grid bytes.
    pub bytes_per_active_voxel: f64,
    /// Particle bytes per particle, at the step with the most particles.
    pub bytes_per_particle: f64,
    /// Peak resident set of the process (bytes), from /proc (0 where unavailable).
    pub peak_rss_bytes: u64,
    /// What the same channels would take on a dense grid of the domain (bytes).
    pub dense_bytes: f64,
}

/// The cases: the paper scenes at their defaults, and one small drop in huge domains.
pub const CASES: [&str; 7] = [
    "dam_break-levelset",
    "dam_break-exnb",
    "drop_pool-levelset",
    "drop_pool-exnb",
    "obstacle_course-exnb",
    "drop2048-exnb",
    "drop4096-exnb",
];

fn drop_scene(edge: u32) -> String {
    // A 16-voxel-radius drop, falling, in an edge³ domain of 1 mm cells.
    let size = edge as f64 * 1e-3;
    format!(
        "name = \"drop{edge}\"\n[domain]\nmax = [{size}, {size}, {size}]\nresolution = {edge}\n\
         [[liquid]]\nshape = \"sphere\"\ncenter = [{c}, {c}, {c}]\nradius = 0.016\n",
        c = size / 2.0
    )
}

fn scene_for(case: &str) -> Result<(Scene, u32), BenchError> {
    let (name, method) = case
        .split_once('-')
        .ok_or_else(|| BenchError::UnknownCase(format!("{case} (a case is SCENE-METHOD)")))?;
    let over = vec![format!("solver.method={method}")];
    let (scene, frames) = if let Some(edge) = name
        .strip_prefix("drop")
        .and_then(|e| e.parse::<u32>().ok())
    {
        (Scene::parse(&drop_scene(edge), case, &over)?, 3)
    } else {
        let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("scenes")
            .join(format!("{name}.toml"));
        (Scene::load(&path, &over)?, 10)
    };
    Ok((scene, frames))
}

/// Peak resident set of this process, in bytes.
pub fn peak_rss() -> u64 {
    proc_status_bytes("VmHWM:")
}

/// Resident set of this process now, in bytes.
pub fn current_rss() -> u64 {
    proc_status_bytes("VmRSS:")
}

/// A size field of `/proc/self/status` (0 where there is none).
fn proc_status_bytes(key: &str) -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(key))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

/// Runs one case in this process.
pub fn run_case(case: &str) -> Result<MemoryCase, BenchError> {
    let (scene, frames) = scene_for(case)?;
    let method = scene.solver.method.name().to_string();
    let mut sim = Simulation::new(scene)?;
    let mut best = MemoryCase {
        case: case.into(),
        method,
        cells: sim.domain.cells,
        frames,
        active_voxels: 0,
        particles: 0,
        grid_bytes: 0,
        particle_bytes: 0,
        bytes_per_active_voxel: 0.0,
        bytes_per_particle: 0.0,
        peak_rss_bytes: 0,
        dense_bytes: 0.0,
    };
    let measure = |sim: &Simulation, b: &mut MemoryCase| {
        let grid = sim.grid.memory_bytes() as u64;
        let voxels = sim.grid.topology.active_voxels();
        b.active_voxels = b.active_voxels.max(voxels);
        if grid > b.grid_bytes && voxels > 0 {
            b.grid_bytes = grid;
            b.bytes_per_active_voxel = grid as f64 / voxels as f64;
        }
        if let Some(p) = &sim.particles {
            let n = (p.liquid_count() + p.ballistic_count()) as u64;
            let bytes = p.memory_bytes() as u64;
            b.particle_bytes = b.particle_bytes.max(bytes);
            if n > b.particles {
                b.particles = n;
                b.bytes_per_particle = bytes as f64 / n as f64;
            }
        }
    };
    measure(&sim, &mut best);
    for _ in 0..frames {
        sim.run_frame(|_| {})?;
        measure(&sim, &mut best);
    }
    let channels = 5.0 + sim.grid.solid.is_some() as u8 as f64 + sim.theta.is_some() as u8 as f64;
    let c = sim.domain.cells;
    best.dense_bytes = channels * 4.0 * c[0] as f64 * c[1] as f64 * c[2] as f64;
    best.peak_rss_bytes = peak_rss();
    Ok(best)
}

/// Runs every case, each in a child process of `exe` (this program).
pub fn run_all(exe: &std::path::Path) -> Vec<Result<MemoryCase, BenchError>> {
    CASES
        .iter()
        .map(|case| {
            let child = |message: String| BenchError::Child {
                case: case.to_string(),
                message,
            };
            let out = std::process::Command::new(exe)
                .args(["bench", "memory", "--case", case])
                .output()
                .map_err(|e| child(e.to_string()))?;
            if !out.status.success() {
                return Err(child(String::from_utf8_lossy(&out.stderr).into_owned()));
            }
            serde_json::from_slice(&out.stdout).map_err(|e| child(e.to_string()))
        })
        .collect()
}
