//! Validation cases: scenes with an outside reference (linear wave theory, Martin & Moyce's
//! experiment, exact transport, hydrostatic rest), each run to its end and reduced to error
//! measures beside what the run cost. The tests assert on these measures; `exnb validate` prints
//! them as JSON for the speed–accuracy study (`tools/study.py`).

mod collapse;
pub mod probe;
mod sloshing;
mod still;
mod transport;

use crate::scene::SceneError;
use crate::sim::stats::StepStats;
use crate::sim::Scene;
use crate::sim::Simulation;
use crate::sim::{BuildError, StepError};
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;

/// The cases, by the name `exnb validate` takes.
pub const CASES: [&str; 5] = [
    "sloshing",
    "dam_collapse",
    "zalesak",
    "enright",
    "still_obstacles",
];

/// Why a validation case gives no result.
#[derive(Debug, thiserror::Error)]
pub enum CaseError {
    /// No case of that name.
    #[error("unknown validation case `{0}`: expected one of {cases}", cases = CASES.join(", "))]
    UnknownCase(String),
    /// The case's scene, with the overrides given, is not valid.
    #[error("{0}")]
    Scene(#[from] SceneError),
    /// The scene does not build.
    #[error("{0}")]
    Build(#[from] BuildError),
    /// The run stopped part-way.
    #[error("{0}")]
    Step(#[from] StepError),
    /// The overrides changed the scene into one the case cannot measure.
    #[error("{0}")]
    NotMeasurable(String),
}

/// One validation run: its error measures and its cost.
#[derive(Clone, Debug, Serialize)]
pub struct CaseResult {
    /// Case name.
    pub case: String,
    /// Method.
    pub method: String,
    /// Cells along the longest axis.
    pub resolution: i64,
    /// Cells per axis.
    pub cells: [i32; 3],
    /// What the headline error measures.
    pub error_name: String,
    /// The headline error (smaller is better).
    pub error: f64,
    /// Every measure of the case, by name.
    pub measures: BTreeMap<String, f64>,
    /// The outside reference the error is measured against.
    pub reference: String,
    /// Time steps taken.
    pub steps: u64,
    /// Simulated seconds.
    pub simulated_s: f64,
    /// Wall-clock seconds of the run (setup included).
    pub wall_s: f64,
    /// Wall-clock seconds per simulated second.
    pub wall_per_simulated_s: f64,
    /// Mean particle count over the steps.
    pub mean_particles: f64,
    /// Largest particle count.
    pub max_particles: u64,
    /// Largest grid and particle bytes by the solver's own accounting.
    pub peak_state_bytes: u64,
    /// Peak resident set of the process (bytes; 0 where unavailable). Meaningful when the case is
    /// the only thing the process ran, as under `exnb validate`.
    pub peak_rss_bytes: u64,
    /// The scene overrides the run was given.
    pub overrides: Vec<String>,
}

/// The embedded scene file of a case.
pub fn scene_text(case: &str) -> Option<&'static str> {
    Some(match case {
        "sloshing" => include_str!("../../scenes/validation/sloshing.toml"),
        "dam_collapse" => include_str!("../../scenes/validation/dam_collapse.toml"),
        "zalesak" => include_str!("../../scenes/validation/zalesak.toml"),
        "enright" => include_str!("../../scenes/validation/enright.toml"),
        "still_obstacles" => include_str!("../../scenes/validation/still_obstacles.toml"),
        _ => return None,
    })
}

/// The scene of a case with overrides applied (`solver.method=…`, `domain.resolution=…`, …).
pub fn scene(case: &str, overrides: &[String]) -> Result<Scene, CaseError> {
    let text = scene_text(case).ok_or_else(|| CaseError::UnknownCase(case.to_string()))?;
    let source = format!("scenes/validation/{case}.toml");
    Ok(Scene::parse(text, &source, overrides)?)
}

/// Runs a case to its end. `progress` is told the fraction done after every frame.
pub fn run(
    case: &str,
    overrides: &[String],
    progress: &mut dyn FnMut(f64),
) -> Result<CaseResult, CaseError> {
    let scene = scene(case, overrides)?;
    let start = Instant::now();
    let mut run = Run::new(scene, progress)?;
    let (error_name, reference, measures) = match case {
        "sloshing" => sloshing::measure(&mut run)?,
        "dam_collapse" => collapse::measure(&mut run)?,
        "zalesak" | "enright" => transport::measure(&mut run)?,
        "still_obstacles" => still::measure(&mut run)?,
        _ => unreachable!("scene() refused unknown cases"),
    };
    let wall_s = start.elapsed().as_secs_f64();
    let error = *measures.get(error_name).ok_or_else(|| {
        CaseError::NotMeasurable(format!("case {case} did not measure {error_name}"))
    })?;
    let sim = &run.sim;
    Ok(CaseResult {
        case: case.to_string(),
        method: sim.method().name().to_string(),
        // The longest axis has exactly `domain.resolution` cells.
        resolution: sim.domain.cells.iter().copied().max().unwrap_or(0) as i64,
        cells: sim.domain.cells,
        error_name: error_name.to_string(),
        error,
        measures,
        reference: reference.to_string(),
        steps: sim.steps,
        simulated_s: sim.time,
        wall_s,
        wall_per_simulated_s: wall_s / sim.time.max(1e-12),
        mean_particles: run.tally.particle_sum as f64 / run.tally.steps.max(1) as f64,
        max_particles: run.tally.max_particles,
        peak_state_bytes: run.tally.peak_bytes,
        peak_rss_bytes: crate::bench::memory::peak_rss(),
        overrides: overrides.to_vec(),
    })
}

/// What every case reports of the steps it ran.
pub(crate) struct Tally {
    steps: u64,
    particle_sum: u64,
    max_particles: u64,
    peak_bytes: u64,
    /// Largest speed any step reported (m/s).
    pub max_speed: f64,
    /// Whether every pressure solve converged.
    pub all_converged: bool,
}

impl Tally {
    fn add(&mut self, s: &StepStats) {
        self.steps += 1;
        self.particle_sum += s.particles;
        self.max_particles = self.max_particles.max(s.particles);
        self.peak_bytes = self.peak_bytes.max(s.memory_bytes);
        self.max_speed = self.max_speed.max(s.max_speed);
        self.all_converged &= s.cg_converged;
    }
}

/// A simulation being run for a case, with the cost figures every case reports.
pub(crate) struct Run<'p> {
    pub sim: Simulation,
    progress: &'p mut dyn FnMut(f64),
    pub tally: Tally,
}

impl<'p> Run<'p> {
    fn new(scene: Scene, progress: &'p mut dyn FnMut(f64)) -> Result<Self, CaseError> {
        let sim = Simulation::new(scene)?;
        Ok(Run {
            sim,
            progress,
            tally: Tally {
                steps: 0,
                particle_sum: 0,
                max_particles: 0,
                peak_bytes: 0,
                max_speed: 0.0,
                all_converged: true,
            },
        })
    }

    /// Simulates whole frames until `t_end`, calling `observe` after every step.
    pub fn until(
        &mut self,
        t_end: f64,
        mut observe: impl FnMut(&Simulation),
    ) -> Result<(), CaseError> {
        let frames = (t_end * self.sim.scene.time.fps - 1e-9).ceil().max(0.0) as u32;
        let first = self.sim.frame;
        let tally = &mut self.tally;
        while self.sim.frame < frames {
            self.sim.run_frame_observed(|sim, s| {
                observe(sim);
                tally.add(s);
            })?;
            let done = (self.sim.frame - first) as f64 / (frames - first).max(1) as f64;
            (self.progress)(done);
        }
        Ok(())
    }
}

/// Linear interpolation of a series `(t, v)` sorted by `t`, at `t` (clamped to its ends).
pub(crate) fn interpolate(series: &[(f64, f64)], t: f64) -> Option<f64> {
    let first = series.first()?;
    if t <= first.0 {
        return Some(first.1);
    }
    let i = series.partition_point(|e| e.0 < t);
    let Some(&(t1, v1)) = series.get(i) else {
        return series.last().map(|e| e.1);
    };
    let (t0, v0) = series[i - 1];
    Some(if t1 > t0 {
        v0 + (v1 - v0) * (t - t0) / (t1 - t0)
    } else {
        v1
    })
}
