//! Per-step statistics, one JSON object per step in `stats.jsonl`, and the phase timers behind
//! their `timings_ms`.

use serde::ser::{SerializeMap, Serializer};
use serde::Serialize;
use std::time::Instant;

/// Milliseconds per phase, in the order the phases ran.
#[derive(Clone, Debug, Default)]
pub struct Timings {
    phases: Vec<(&'static str, f64)>,
}

impl Timings {
    /// Adds `ms` to a phase (phases that run twice in a step accumulate).
    pub fn add(&mut self, phase: &'static str, ms: f64) {
        match self.phases.iter_mut().find(|(p, _)| *p == phase) {
            Some((_, t)) => *t += ms,
            None => self.phases.push((phase, ms)),
        }
    }

    /// Runs `f`, charging its wall time to `phase`.
    pub fn time<R>(&mut self, phase: &'static str, f: impl FnOnce() -> R) -> R {
        let t = Instant::now();
        let r = f();
        self.add(phase, t.elapsed().as_secs_f64() * 1e3);
        r
    }

    /// Milliseconds charged to a phase, if it ran.
    pub fn get(&self, phase: &str) -> Option<f64> {
        self.phases
            .iter()
            .find(|(p, _)| *p == phase)
            .map(|(_, t)| *t)
    }

    /// The phases and their times in the order they ran.
    pub fn phases(&self) -> &[(&'static str, f64)] {
        &self.phases
    }

    /// Milliseconds of the step spent on its particles ([`PARTICLE_PHASES`]) and on the rest
    /// of it (the total less those, the output and the gather for it).
    pub fn particle_and_grid_ms(&self) -> (f64, f64) {
        let particle: f64 = PARTICLE_PHASES.iter().filter_map(|p| self.get(p)).sum();
        let apart = ["output", "gather"]
            .iter()
            .filter_map(|p| self.get(p))
            .sum::<f64>();
        let total = self.get("total").unwrap_or(0.0);
        (particle, (total - particle - apart).max(0.0))
    }
}

/// The phases whose work goes with the particles rather than the grid's voxels.
pub const PARTICLE_PHASES: [&str; 5] = [
    "advect",
    "position_correct",
    "grid_transfer",
    "surface_reconstruct",
    "reseed",
];

impl Serialize for Timings {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.phases.len()))?;
        for (k, v) in &self.phases {
            m.serialize_entry(k, v)?;
        }
        m.end()
    }
}

/// One line of `stats.jsonl`.
#[derive(Clone, Debug, Default, Serialize)]
pub struct StepStats {
    /// The output frame this step belongs to (1 for the steps leading to the first output frame).
    pub frame: u32,
    /// Step number from the start of the run, from 1.
    pub step: u64,
    /// Simulated time at the end of the step (s).
    pub time: f64,
    /// Time step (s).
    pub dt: f64,
    /// CFL number the step actually ran at (max speed · Δt / h).
    pub cfl: f64,
    /// The method.
    pub method: &'static str,
    /// Active tiles.
    pub active_tiles: usize,
    /// Active voxels (cells of active tiles inside the domain).
    pub active_voxels: u64,
    /// Liquid volume (m³).
    pub liquid_volume: f64,
    /// What sources and drains did (absent from scenes without them).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub flows: Option<FlowStats>,
    /// The step's volume changes by cause (`sim::ledger`).
    pub ledger: crate::sim::ledger::Ledger,
    /// Kinetic energy of the liquid (J, at the scene's density).
    pub kinetic_energy: f64,
    /// Largest liquid speed at cell centres (m/s).
    pub max_speed: f64,
    /// Particles (all kinds).
    pub particles: u64,
    /// Ballistic particles among them.
    pub ballistic_particles: u64,
    /// The step's memory high-water mark: the grid, its fields and the particles, plus what the
    /// projection held on top of them (operator, solver vectors, multigrid hierarchy).
    pub memory_bytes: u64,
    /// Pressure unknowns.
    pub pressure_unknowns: usize,
    /// Iterations of the pressure solve.
    pub cg_iterations: u32,
    /// Relative L∞ residual the pressure solve reached.
    pub cg_residual: f64,
    /// Whether the pressure solve reached its tolerance.
    pub cg_converged: bool,
    /// Reinitialisation sweeps.
    pub reinit_sweeps: u32,
    /// The rule that set the step's length.
    pub limited_by: StepRule,
    /// The largest distance in cells a liquid cell's centre velocity carries it over the step.
    pub max_local_cfl: f64,
    /// Fraction of the liquid cells that travel more than `solver.cfl` cells in the step: liquid
    /// the floor on the step (`time.max_substeps`) let run faster than the CFL number.
    pub over_cfl: f64,
    /// The most RK2 substeps a particle took (0 without particles).
    pub particle_substeps: u32,
    /// Milliseconds per phase, and `total`.
    pub timings_ms: Timings,
    /// A distributed run's ranks: load balance and traffic (absent on one process).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ranks: Option<RankStats>,
}

/// What set a step's length.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StepRule {
    /// The CFL number with its look-ahead.
    #[default]
    Cfl,
    /// The floor, `time.max_substeps` steps per frame, over the CFL number.
    Floor,
    /// `time.max_dt`.
    MaxDt,
    /// A moving obstacle's one cell per step.
    Obstacle,
    /// Shortened so that the frame ends on its time.
    FrameEnd,
    /// Given by the caller of `Simulation::step`.
    Given,
}

/// The liquid sources added and drains removed in a step, and since the start (m³). The volume
/// controller's target is the starting volume plus `net`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct FlowStats {
    /// Volume the sources added in the step.
    pub added: f64,
    /// Volume the drains removed in the step.
    pub removed: f64,
    /// Everything added less everything removed since the start.
    pub net: f64,
}

/// What the ranks of a distributed run did up to a step.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RankStats {
    /// Number of ranks.
    pub ranks: usize,
    /// Ghost ring width in tiles.
    pub ring: i32,
    /// Heaviest rank's active voxels over the mean.
    pub imbalance: f64,
    /// Times the partition was recomputed.
    pub rebalances: u64,
    /// Per rank: bytes sent to other ranks since the run started.
    pub bytes_sent: Vec<u64>,
    /// Per rank: seconds spent inside collectives since the run started.
    pub wait_s: Vec<f64>,
    /// Collective calls since the run started (every rank makes the same).
    pub collectives: u64,
    /// Of those, halo exchanges (each with the neighbouring ranks only).
    pub exchanges: u64,
    /// Per rank: the ranks it exchanges ghost tiles with.
    pub peers: Vec<u64>,
    /// Bytes rank 0 received by all-gathers since the run started (reductions in tile order and
    /// unions of tiles: they grow with the whole run, not with a rank's share).
    pub gathered_bytes: u64,
    /// Per rank: active voxels it owns.
    pub owned_voxels: Vec<u64>,
    /// Per rank: ghost tiles it holds.
    pub ghost_tiles: Vec<u64>,
    /// Per rank: liquid particles it owns (they add up to the run's).
    pub owned_particles: Vec<u64>,
    /// Per rank: particles it sent to another rank (migration) since this process started (a
    /// resumed run counts from its resume).
    pub particles_sent: Vec<u64>,
    /// Per rank: the bytes of its state (owned and ghost tiles, its particles, the spray) and of
    /// the projection's working set, as `memory_bytes` counts them (which sums these).
    pub memory_bytes: Vec<u64>,
    /// Per rank: ballistic particles it holds (those over its tiles; they add up to the run's).
    pub owned_spray: Vec<u64>,
    /// What a liquid particle weighed in this step's balance, in active voxels: measured, the
    /// ranks' particle phases per particle over their other phases per active voxel, followed
    /// from step to step (1 until a step with particles has been measured).
    pub particle_weight: f64,
    /// This step's own measure of it (0 without particles).
    #[serde(skip)]
    pub measured_particle_weight: f64,
}

impl StepStats {
    /// The first measure that is not finite, if any (a step that produced one is not reported).
    pub fn non_finite(&self) -> Option<&'static str> {
        [
            ("the time step", self.dt),
            ("the CFL number", self.cfl),
            ("the liquid volume", self.liquid_volume),
            ("the kinetic energy", self.kinetic_energy),
            ("the liquid speed", self.max_speed),
            ("the pressure residual", self.cg_residual),
        ]
        .into_iter()
        .find(|(_, v)| !v.is_finite())
        .map(|(what, _)| what)
    }
}
