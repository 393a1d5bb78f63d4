//! A simulation: the state, and the step as a readable list of stages. For the particle methods
//! the step is the paper's Algorithm 1; the level-set method runs its grid-only subset.

use super::flows::{self, Acting, Applied, FlowSite, FlowTiles, Flowing};
use super::ledger::Ledger;
use super::params::{Flow, LookAhead, Method, SolverParams};
use super::plan::MethodPlan;
use super::stages::{self, share};
use super::state::FluidGrid;
use super::stats::{FlowStats, RankStats, StepRule, StepStats, Timings};
use crate::grid::{Coord, Deep, Domain, Field, Halo, SubField, Topology, WholeGrid};
use crate::levelset;
use crate::particles::{Particles, ResampleStats};
use crate::pressure::{Poisson, ProjectionStats};
use crate::ranks::{Counted, Decomposition};
use crate::sim::Scene;
use crate::solids::{
    self, face_velocities, face_weights, intact_cells, tile_changed, Changed, Solids,
};
use crate::sources;
use crate::transfer;
use crate::vec3::norm;
use crate::velocity;
use std::time::Instant;

/// Why a scene cannot be simulated as written, found while building its initial state.
#[derive(Debug, Clone, PartialEq)]
pub struct BuildError(pub String);

impl std::fmt::Display for BuildError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Why a run stopped part-way: the state it reached cannot be advanced honestly. The state
/// before the failing step is what was last written.
#[derive(Debug, Clone, PartialEq)]
pub enum StepError {
    /// The time step the rules give is zero or not finite.
    TimeStep {
        /// The step that would have been taken (from 1).
        step: u64,
        /// Simulated time (s).
        time: f64,
        /// The time step (s).
        dt: f64,
        /// What made it so.
        cause: String,
    },
    /// The frame would take more steps than `time.max_steps_per_frame`.
    TooManySteps {
        /// The frame (from 1).
        frame: u32,
        /// The time step the rules give (s).
        dt: f64,
        /// Steps the frame would need.
        needed: f64,
        /// The limit.
        limit: u32,
        /// Which rule set the step (`time.max_dt` or the CFL number at the speed reached).
        cause: String,
    },
    /// A step produced non-finite values.
    NonFinite {
        /// The step (from 1).
        step: u64,
        /// Simulated time at its start (s).
        time: f64,
        /// What went non-finite.
        what: String,
        /// The first stage that left them, where a stage's check found them.
        stage: Option<&'static str>,
    },
}

impl std::error::Error for BuildError {}

impl std::error::Error for StepError {}

impl std::fmt::Display for StepError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StepError::TimeStep { step, time, dt, cause } => write!(
                f,
                "step {step} at t = {time} s: the time step is {dt} s ({cause}); the run stops here"
            ),
            StepError::TooManySteps { frame, dt, needed, limit, cause } => write!(
                f,
                "frame {frame}: the time step {dt:.3e} s ({cause}) would need {} steps for one frame, more than `time.max_steps_per_frame` = {limit}; lower `domain.resolution`, raise `time.max_dt` or `solver.cfl`, or raise the limit",
                needed.ceil()
            ),
            StepError::NonFinite {
                step,
                time,
                what,
                stage,
            } => write!(
                f,
                "step {step} (from t = {time} s) made {what} non-finite{}; the run stops here, and the last frame and checkpoint written are from before it",
                stage.map_or(String::new(), |s| format!(" (first in the {s} stage)"))
            ),
        }
    }
}

/// A running simulation.
#[derive(Clone)]
pub struct Simulation {
    /// The scene it runs.
    pub scene: Scene,
    /// The simulation box.
    pub domain: Domain,
    /// Static obstacles.
    pub solids: Solids,
    /// Grid state.
    pub grid: FluidGrid,
    /// Particles (particle methods only).
    pub particles: Option<Particles>,
    /// Simulated time (s).
    pub time: f64,
    /// Steps taken.
    pub steps: u64,
    /// Output frames completed.
    pub frame: u32,
    /// Liquid volume at the start (m³).
    pub initial_volume: f64,
    /// The last projection's statistics.
    pub last_projection: ProjectionStats,
    /// The last band update of the particles.
    pub last_resample: ResampleStats,
    /// The volume controller's integral of the relative volume error (s).
    pub volume_error_integral: f64,
    /// What sources added less what drains removed since the start (m³): the volume controller
    /// aims at `initial_volume + flowed_volume`.
    pub flowed_volume: f64,
    /// Per source and per drain of the scene, the tiles its shape covers (sorted).
    flow_tiles: FlowTiles,
    /// What the sources and drains did in the last step, and the divergence (1/s) each rate
    /// source or drain asks of its liquid cells in the projection.
    last_flows: Option<(FlowStats, Vec<(Flowing, f32)>)>,
    /// EXNB-FLIP's transition function θ per cell (rasterised particle heat), on the current
    /// topology.
    pub theta: Option<Field<f32>>,
    /// What the method runs.
    pub plan: MethodPlan,
    /// The first stage of the last step that left non-finite values, and in what.
    fault: Option<Fault>,
    /// The rule that set the length of the step about to run (`None`: the caller chose it).
    step_rule: Option<StepRule>,
    /// Per source and per drain of the scene, whether it acted in the last step: the step it
    /// starts, a source's first fill and the liquid standing in a drain are booked.
    pub flows_started: (Vec<bool>, Vec<bool>),
    /// What they asked of the last step's projection, if it could apply it (liquid that
    /// borders air): the liquid moves by it in this step, which books it.
    pub carried_rates: (f64, f64),
    /// Per source of the scene, what its fills put in ahead of its rate (m³; a rate source's
    /// fill is part of its rate, and negative is what it is behind, at most one step's share).
    pub sources_ahead: Vec<f64>,
    /// This rank's share of the tiles in a distributed run (`None` on one process, which holds
    /// every tile).
    pub(super) dist: Option<Decomposition>,
}

/// How far a step carries its liquid, against the CFL number (further where the floor on the
/// step held): the largest liquid cell speed, and how many of the liquid cells are faster than
/// the CFL number allows.
struct Travel {
    /// Cells travelled per m/s over the step.
    cells_per_speed: f64,
    /// The largest liquid cell speed (m/s).
    fastest: f64,
    /// Liquid cells over the CFL number, and all of them.
    over: (u64, u64),
}

impl Travel {
    fn census(grid: &FluidGrid, domain: &Domain, cfl: f64, dt: f64, halo: &dyn Halo) -> Travel {
        let cells_per_speed = dt / domain.h();
        let limit = cfl / cells_per_speed;
        let (fastest, over, liquid) =
            velocity::liquid_speed_census(&grid.topology, &grid.phi, &grid.vel, limit, halo);
        Travel {
            cells_per_speed,
            fastest,
            over: (over, liquid),
        }
    }

    fn over_fraction(&self) -> f64 {
        match self.over {
            (_, 0) => 0.0,
            (n, all) => n as f64 / all as f64,
        }
    }
}

/// What moving the surface (Algorithm 1, steps 1–6) reports to the rest of the step.
struct Moved {
    /// The reinitialisation's sweeps.
    sweeps: u32,
    /// The most substeps a particle took.
    substeps: u32,
    /// How far in cells the fastest liquid may travel in the next step: how many layers the
    /// projection's extrapolation carries the velocity into the air.
    reach_cells: f32,
}

/// How [`Simulation::run_frame_until`] ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameEnd {
    /// The frame is complete.
    Done,
    /// Asked to stop before it was.
    Stopped,
}

/// A stage that left non-finite values, and the quantity that holds them.
type Fault = (&'static str, &'static str);

/// The first stage of a step that left a non-finite value in what it wrote.
#[derive(Default)]
struct FirstFault(Option<Fault>);

impl FirstFault {
    /// After a stage: `ok` says whether its output `what` is finite. Each stage's outputs are
    /// read once (about 1 % of a step).
    fn check(&mut self, stage: &'static str, what: &'static str, ok: bool) {
        if self.0.is_none() && !ok {
            self.0 = Some((stage, what));
        }
    }
}

/// Whether every process's owned tiles of `f` are finite.
fn finite(f: &Field<f32>, halo: &dyn Halo) -> bool {
    use rayon::prelude::*;
    let local = f
        .tiles()
        .par_iter()
        .enumerate()
        .all(|(s, t)| !halo.owns(s) || t.iter().all(|v| v.is_finite()));
    halo.all(local)
}

fn finite_vel(v: &[Field<f32>; 3], halo: &dyn Halo) -> bool {
    v.iter().all(|f| finite(f, halo))
}

impl Simulation {
    /// Builds the initial state of a scene: the liquid's tiles, its level set and velocity, and
    /// the particles of a particle method.
    pub fn new(scene: Scene) -> Result<Simulation, BuildError> {
        Self::build(scene, None)
    }

    /// The initial state of `scene` as one rank of a distributed run over `comm`: each rank
    /// builds only its own tiles and their ghosts (the whole run's tile list is coordinates only),
    /// and the first reinitialisation and topology update run across the ranks: the state of
    /// [`Simulation::new`], shared out, without the whole grid on any rank. Collective.
    pub fn new_distributed(scene: Scene, comm: Counted) -> Result<Simulation, BuildError> {
        Self::build(scene, Some(comm))
    }

    fn build(scene: Scene, comm: Option<Counted>) -> Result<Simulation, BuildError> {
        let plan = MethodPlan::new(scene.solver.method);
        if comm.is_some() {
            distributable(&scene)?;
        }
        let domain = scene.domain.clone();
        let solids = Solids::new(scene.obstacles.clone(), domain.h());
        let band_cells = scene
            .solver
            .band_cells(plan.particle_band(scene.particles.band));
        let band = (band_cells as f64 * domain.h()) as f32;
        let (mut grid, mut dist) = initial_grid(&scene, &domain, &solids, band, comm);
        let mut particles = plan.has_particles().then(|| {
            let carry = crate::particles::Attributes {
                heat: plan.has_transition(),
                ids: scene.output.particles,
            };
            Particles::new(&grid.topology, carry, scene.particles.per_cell)
        });
        let mut t = Timings::default();
        let redistance = levelset::Interface::Redistance;
        let halo: &dyn Halo = share(dist.as_ref());
        let solver = &scene.solver;
        stages::reinitialize(&mut grid, &domain, solver, 0, redistance, halo, &mut t);
        let life = scene.particles.ballistic_lifetime;
        let p = particles.as_mut();
        let d = dist.as_mut();
        stages::update_topology(&mut grid, p, &domain, &solids, solver, life, d, &[], &mut t);
        let halo: &dyn Halo = share(dist.as_ref());
        let (theta, last_resample) = match &mut particles {
            Some(p) => first_seeds(p, &mut grid, &scene, &domain, plan, halo),
            None => (None, ResampleStats::default()),
        };
        let shape_tiles = |s: &crate::shapes::Shape| sources::shape_tiles(s, &domain, band);
        let flow_tiles = (
            scene
                .sources
                .iter()
                .map(|s| shape_tiles(&s.shape))
                .collect(),
            scene.drains.iter().map(|d| shape_tiles(&d.shape)).collect(),
        );
        let (n_sources, n_drains) = (scene.sources.len(), scene.drains.len());
        let mut sim = Simulation {
            initial_volume: 0.0,
            scene,
            domain,
            solids,
            grid,
            particles,
            time: 0.0,
            steps: 0,
            frame: 0,
            last_projection: ProjectionStats::default(),
            last_resample,
            volume_error_integral: 0.0,
            flowed_volume: 0.0,
            flow_tiles,
            last_flows: None,
            theta,
            plan,
            fault: None,
            step_rule: None,
            flows_started: (vec![false; n_sources], vec![false; n_drains]),
            carried_rates: (0.0, 0.0),
            sources_ahead: vec![0.0; n_sources],
            dist,
        };
        sim.initial_volume = sim.liquid_volume();
        if !sim.scene.liquids.is_empty() && sim.initial_volume <= 0.0 {
            return Err(BuildError(format!(
                "the liquid resolves to nothing at this resolution (cell size {} m): it is \
                 thinner than a cell or lies inside obstacles; raise `domain.resolution` or \
                 thicken the liquid",
                sim.domain.h()
            )));
        }
        Ok(sim)
    }

    /// The method being run.
    pub fn method(&self) -> Method {
        self.plan.method
    }

    /// The transition function θ of EXNB-FLIP, where the method has one.
    pub fn theta(&self) -> Option<&Field<f32>> {
        self.theta.as_ref()
    }

    /// Band half-width (m).
    pub fn band(&self) -> f32 {
        self.grid.band
    }

    /// Current liquid volume (m³), over every rank.
    pub fn liquid_volume(&self) -> f64 {
        let g = &self.grid;
        let moving = self.solids.any_moving();
        let solid = g.solid.as_ref();
        let parts = levelset::liquid_volume_parts(&g.topology, &self.domain, &g.phi, solid, moving);
        self.halo().sum(&g.topology, &parts)
    }

    /// The tiles this process computes and how the rest are kept current.
    pub fn halo(&self) -> &dyn Halo {
        share(self.dist.as_ref())
    }

    /// The whole run's state, for what reads all of it at once (meshes, particle files, a frame
    /// assembled without parts): this simulation itself on one process; on rank 0 of a
    /// distributed run, every rank's owned tiles gathered; `None` on the other ranks. Collective.
    pub fn gathered(&self) -> Option<std::borrow::Cow<'_, Simulation>> {
        let Some(d) = &self.dist else {
            return Some(std::borrow::Cow::Borrowed(self));
        };
        let particles = self
            .particles
            .as_ref()
            .map(|p| gather_particles(d, &self.grid.topology, p));
        let gathered = self
            .grid
            .gather(d, &self.domain, &self.solids, self.theta.as_ref());
        let (grid, theta) = gathered?;
        let particles = particles.map(|parts| {
            let p = self.particles.as_ref().expect("gathered from particles");
            let mut whole = Particles::new(
                &grid.topology,
                p.attributes(),
                self.scene.particles.per_cell,
            );
            whole.spray = p.spray.clone();
            whole.next_id = p.next_id;
            for (t, b) in parts.expect("rank 0 gathers") {
                let s = grid
                    .topology
                    .slot(t)
                    .expect("an owned tile is one of the run's");
                whole.buckets[s] = b;
            }
            whole
        });
        Some(std::borrow::Cow::Owned(Simulation {
            scene: self.scene.clone(),
            domain: self.domain.clone(),
            solids: self.solids.clone(),
            grid,
            particles,
            time: self.time,
            steps: self.steps,
            frame: self.frame,
            initial_volume: self.initial_volume,
            last_projection: self.last_projection,
            last_resample: self.last_resample,
            volume_error_integral: self.volume_error_integral,
            flowed_volume: self.flowed_volume,
            flow_tiles: self.flow_tiles.clone(),
            last_flows: self.last_flows.clone(),
            theta,
            plan: self.plan,
            fault: None,
            step_rule: None,
            flows_started: self.flows_started.clone(),
            carried_rates: self.carried_rates,
            sources_ahead: self.sources_ahead.clone(),
            dist: None,
        }))
    }

    /// Every rank's `mine` on rank 0, in rank order (`Some` of this process's own on one
    /// process); `None` on the other ranks. Collective.
    pub fn gather_to_root(&self, mine: &[u8]) -> Option<Vec<Vec<u8>>> {
        match &self.dist {
            None => Some(vec![mine.to_vec()]),
            Some(d) => d.comm().gather(mine),
        }
    }

    /// Time of the end of the frame in progress.
    pub fn frame_end_time(&self) -> f64 {
        (self.frame + 1) as f64 / self.scene.time.fps
    }

    /// Whether the flow is prescribed (a transport test) rather than simulated.
    pub fn is_kinematic(&self) -> bool {
        self.scene.kinematic.flow != Flow::Dynamic
    }

    /// The next time step: the CFL limit (looking ahead to gravity as `time.look_ahead` says),
    /// capped by `time.max_dt`, and shaped so the frame ends exactly on its time.
    pub fn choose_dt(&self) -> f64 {
        self.shape_dt(self.stable_dt().0)
    }

    /// The longest step the rules allow (the CFL limit with `time.look_ahead`, capped by
    /// `time.max_dt`), and which rule set it. NaN when the velocity is not finite.
    fn stable_dt(&self) -> (f64, String, StepRule) {
        let h = self.domain.h();
        let g = if self.is_kinematic() {
            0.0
        } else {
            norm(self.scene.physics.gravity)
        };
        // A source acting now sets its velocity in its shape at the start of the step. The
        // grid's speed stays NaN if it is (f64::max would drop it).
        let fastest_source = self
            .scene
            .sources
            .iter()
            .filter(|s| sources::acts(s.start, s.end, self.time))
            .map(|s| norm(s.velocity))
            .fold(0.0, f64::max);
        let grid_speed = velocity::max_speed_on(&self.grid.vel, self.halo());
        let speed = if grid_speed.is_nan() {
            grid_speed
        } else {
            grid_speed.max(fastest_source)
        };
        let cfl = self.scene.solver.cfl;
        let mut cap = self.scene.time.max_dt;
        let mut capped_by = "`time.max_dt`".to_string();
        let mut cap_rule = StepRule::MaxDt;
        // A moving obstacle passes at most one cell per step, so a thin wall never steps over
        // liquid (and the level set extended into what it uncovers stays within reach).
        if self.solids.any_moving() {
            let look = cap.min(1.0 / self.scene.time.fps);
            let fastest = (0..4)
                .map(|i| {
                    let a = self.time + look * i as f64 / 4.0;
                    self.solids.max_speed(a, a + look / 4.0, &self.domain)
                })
                .fold(0.0, f64::max);
            if fastest > 0.0 && h / fastest < cap {
                cap = h / fastest;
                capped_by = format!("a moving obstacle at {fastest:.3e} m/s (one cell per step)");
                cap_rule = StepRule::Obstacle;
            }
        }
        let dt = match self.scene.time.look_ahead {
            LookAhead::Bridson => cfl * h / (speed + (5.0 * h * g).sqrt()),
            LookAhead::Gravity => cfl_step(cfl * h, speed, g),
        };
        let floor = self.step_floor();
        if speed.is_finite() && dt < floor && floor < cap {
            (
                floor,
                format!(
                    "the floor `time.max_substeps` = {} (CFL {cfl} at {speed:.3e} m/s asked for {dt:.3e} s)",
                    self.scene.time.max_substeps
                ),
                StepRule::Floor,
            )
        } else if dt < cap && dt >= floor {
            (
                dt,
                format!(
                    "CFL {cfl} at {speed:.3e} m/s (with {:?} look-ahead) in {h:.3e} m cells",
                    self.scene.time.look_ahead
                ),
                StepRule::Cfl,
            )
        } else if speed.is_finite() {
            (cap, capped_by, cap_rule)
        } else {
            (f64::NAN, "the velocity is not finite".into(), StepRule::Cfl)
        }
    }

    /// The shortest step the CFL rule may ask for: a frame over `time.max_substeps` (0 when
    /// there is no floor).
    fn step_floor(&self) -> f64 {
        match self.scene.time.max_substeps {
            0 => 0.0,
            n => 1.0 / (self.scene.time.fps * n as f64),
        }
    }

    /// `dt` shortened so that the frame ends exactly on its time.
    fn shape_dt(&self, dt: f64) -> f64 {
        let left = self.frame_end_time() - self.time;
        if left <= dt * (1.0 + 1e-9) {
            left.max(0.0)
        } else if left < 2.0 * dt {
            0.5 * left
        } else {
            dt
        }
    }

    /// Advances by one step of length `dt` and returns its statistics.
    ///
    /// A step of zero length (or a non-finite one) changes nothing: the projection would divide by
    /// it, and a caller at a frame boundary may ask for one.
    pub fn step(&mut self, dt: f64) -> StepStats {
        let start = Instant::now();
        let mut t = Timings::default();
        if !(dt > 0.0 && dt.is_finite()) {
            t.add("total", start.elapsed().as_secs_f64() * 1e3);
            return self.stats(0.0, 0.0, t);
        }
        let (mut book, asked) = self.book_flows(dt, &mut t);
        let Simulation {
            scene,
            domain,
            grid,
            dist,
            ..
        } = self;
        let mut fault = FirstFault::default();
        let kinematic = scene.kinematic.flow != Flow::Dynamic;
        if kinematic {
            // The midpoint velocity makes the surface's path second order in time.
            stages::prescribe_flow(grid, &scene.kinematic, domain, self.time + 0.5 * dt);
        }
        let halo: &dyn Halo = share(dist.as_ref());
        book.boundaries = -stages::open_face_outflow(grid, domain, dt, halo);
        let speed_before = velocity::max_speed_on(&grid.vel, halo);
        let travel = Travel::census(grid, domain, scene.solver.cfl, dt, halo);
        let long_traces = self.reach_ghosts(speed_before * dt);
        self.flowed_volume += book.boundaries;
        let intact = self.move_solids(dt, &mut t);
        let (destroyed, fills_room) = match intact {
            Some(_) => t.time("solids", || self.book_crushed()),
            None => (0.0, false),
        };
        book.obstacles = -destroyed;
        let moved = self.move_surface(dt, long_traces, intact, &mut fault, &mut t);
        if !kinematic {
            let reach = moved.reach_cells;
            book.controller = self.project(dt, reach, fills_room, &mut fault, &mut t);
            // The rate flows' divergence moves the liquid only where it borders air: then it is
            // booked in the next step, whose advection moves it.
            if self.last_projection.closed {
                book.controller = 0.0;
            } else {
                self.carried_rates = asked;
            }
        } else if let Some(p) = self.particles.as_mut() {
            stages::grid_to_particles(p, &self.grid, None, &mut t);
            let ok = p.all_finite_on(share(self.dist.as_ref()));
            fault.check("grid-to-particle transfer", "the particles", ok);
        }
        if let Some(p) = self.particles.as_mut() {
            p.assign_ids(&self.grid.topology, share(self.dist.as_ref()));
        }
        self.fault = fault.0;
        self.time += dt;
        self.steps += 1;
        t.add("total", start.elapsed().as_secs_f64() * 1e3);
        self.step_stats(dt, book, &travel, speed_before, &moved, t)
    }

    /// The statistics of the step just taken, with its closed volume book.
    fn step_stats(
        &mut self,
        dt: f64,
        mut book: Ledger,
        travel: &Travel,
        speed_before: f64,
        moved: &Moved,
        t: Timings,
    ) -> StepStats {
        let mut stats = self.stats(dt, speed_before * travel.cells_per_speed, t);
        book.net = self.flowed_volume;
        book.close(stats.liquid_volume);
        stats.ledger = book;
        stats.reinit_sweeps = moved.sweeps;
        stats.limited_by = self.step_rule.take().unwrap_or(StepRule::Given);
        stats.max_local_cfl = travel.fastest * travel.cells_per_speed;
        stats.over_cfl = travel.over_fraction();
        stats.particle_substeps = moved.substeps;
        stats
    }

    /// Over several processes, widens the ghost ring to what the step's back-traces reach
    /// (`travel`: the fastest liquid's path in metres) and, where they reach past a tile,
    /// refreshes every ghost of φ and the velocity. Returns whether traces are that long.
    /// Collective.
    fn reach_ghosts(&mut self, travel: f64) -> bool {
        let ring = ring_for_reach(travel / self.domain.h());
        let Simulation {
            scene,
            domain,
            solids,
            grid,
            particles,
            theta,
            dist,
            ..
        } = self;
        let Some(d) = dist else {
            return false;
        };
        if ring > d.ring() {
            let tiles = d.global_tiles().to_vec();
            let life = scene.particles.ballistic_lifetime as f32;
            let p = particles.as_mut();
            stages::relocate(grid, p, d, tiles, ring, domain, solids, life);
            // θ lives on the tiles: rasterised again from the same particles.
            if let (Some(th), Some(p)) = (theta.as_mut(), particles.as_ref()) {
                *th = crate::transition::rasterize(&grid.topology, p, &*d);
            }
        }
        let long_traces = ring > 1;
        if long_traces {
            let h: &dyn Halo = &*d;
            h.refresh_all(&mut grid.phi);
            for v in &mut grid.vel {
                h.refresh_all(v);
            }
        }
        long_traces
    }

    /// The step's book opened (the volume it starts from) and the sources and drains applied:
    /// what they book now, with what the rate flows asked of the last step's projection, which
    /// moves the liquid in this step's advection (so the book and the controller's target move
    /// with the liquid). Returns the book and what the rate flows ask of this step's projection.
    fn book_flows(&mut self, dt: f64, t: &mut Timings) -> (Ledger, (f64, f64)) {
        let mut book = Ledger {
            start: self.liquid_volume(),
            ..Ledger::default()
        };
        let asked = self.apply_flows(dt, t);
        let (added, taken) = std::mem::take(&mut self.carried_rates);
        self.flowed_volume += added - taken;
        if let Some((f, _)) = self.last_flows.as_mut() {
            f.added += added;
            f.removed += taken;
            f.net = self.flowed_volume;
            book.sources = f.added;
            book.drains = -f.removed;
        }
        (book, asked)
    }

    /// The tiles of the acting sources `src` join the topology where missing, before the
    /// sources fill them. Collective.
    fn admit_source_tiles(&mut self, src: &[usize], t: &mut Timings) {
        let mut extra: Vec<Coord> = src
            .iter()
            .flat_map(|&i| self.flow_tiles.0[i].iter().copied())
            .collect();
        extra.sort_unstable();
        extra.dedup();
        let now = match &self.dist {
            Some(d) => d.global_tiles(),
            None => self.grid.topology.coords(),
        };
        if extra.iter().any(|c| now.binary_search(c).is_err()) {
            let Simulation {
                scene,
                domain,
                solids,
                grid,
                particles,
                theta,
                dist,
                ..
            } = self;
            let life = scene.particles.ballistic_lifetime;
            let p = particles.as_mut();
            let d = dist.as_mut();
            stages::update_topology(grid, p, domain, solids, &scene.solver, life, d, &extra, t);
            if let (Some(th), Some(p)) = (theta.as_mut(), particles.as_ref()) {
                *th = crate::transition::rasterize(&grid.topology, p, share(dist.as_ref()));
            }
        }
    }

    /// The sources and drains acting at the start of a step of length `dt` ([`act_source`],
    /// [`act_drain`]), a source's tiles joining the topology first if missing. What they book
    /// moves the volume controller's target; returns what the rate sources and drains ask of
    /// the projection (added, taken; m³), booked once it has applied it. Collective.
    fn apply_flows(&mut self, dt: f64, t: &mut Timings) -> (f64, f64) {
        if self.scene.sources.is_empty() && self.scene.drains.is_empty() {
            return (0.0, 0.0);
        }
        let start = Instant::now();
        let time = self.time;
        let acting = |s: f64, e: f64| sources::acts(s, e, time);
        let src: Vec<usize> = (0..self.scene.sources.len())
            .filter(|&i| acting(self.scene.sources[i].start, self.scene.sources[i].end))
            .collect();
        self.admit_source_tiles(&src, t);
        // Whether each source and drain acted in the last step (its contents are then not new).
        let started = std::mem::take(&mut self.flows_started);
        let Simulation {
            scene,
            domain,
            grid,
            particles,
            dist,
            flow_tiles,
            steps,
            sources_ahead,
            ..
        } = self;
        let halo: &dyn Halo = share(dist.as_ref());
        let site = FlowSite { domain, halo, dt };
        let acts = Acting {
            sources: &src,
            started: &started,
            steps: *steps,
            time,
        };
        let Applied {
            mut stats,
            divergence,
            rates,
        } = flows::apply(
            &site,
            grid,
            particles.as_mut(),
            scene,
            flow_tiles,
            &acts,
            sources_ahead,
        );
        self.flowed_volume += stats.added - stats.removed;
        stats.net = self.flowed_volume;
        self.last_flows = Some((stats, divergence));
        let sc = &self.scene;
        self.flows_started = (
            sc.sources.iter().map(|s| acting(s.start, s.end)).collect(),
            sc.drains.iter().map(|d| acting(d.start, d.end)).collect(),
        );
        t.add("flows", start.elapsed().as_secs_f64() * 1e3);
        rates
    }

    /// Moving obstacles to the end of a step of length `dt`: the solid field evaluated again on
    /// the tiles near their paths. Returns, when something moved, which cells' level set came
    /// through the step intact (outside the solid at both ends of it); the rest are covered or
    /// uncovered, and the surface update extends the liquid's level set into them.
    fn move_solids(&mut self, dt: f64, t: &mut Timings) -> Option<Field<u8>> {
        if !self.solids.any_moving() {
            return None;
        }
        let start = Instant::now();
        let (t0, t1) = (self.time, self.time + dt);
        self.solids.time = t1;
        let changed = self.solids.changed(t0, t1);
        if matches!(changed, Changed::Nowhere) {
            return None;
        }
        let (solids, domain, g) = (&self.solids, &self.domain, &mut self.grid);
        let topo = &g.topology;
        if let Some(field) = &mut g.solid {
            use rayon::prelude::*;
            field
                .tiles_mut()
                .par_iter_mut()
                .enumerate()
                .for_each(|(s, tile)| {
                    let c = topo.coord(s);
                    if tile_changed(domain, &changed, c) {
                        *tile = solids.node_tile(domain, c);
                    }
                });
        }
        let intact = intact_cells(domain, topo, solids, t0, t1);
        t.add("solids", start.elapsed().as_secs_f64() * 1e3);
        Some(intact)
    }

    /// Books what moving obstacles destroyed of liquid that no longer fits beside them
    /// (incompressible, it has nowhere to go): the volume aimed at follows the room left
    /// ([`solids::capacity`]). Returns the volume destroyed (m³) and whether the liquid now fills
    /// its room, when the controller can correct nothing.
    fn book_crushed(&mut self) -> (f64, bool) {
        let g = &self.grid;
        let Some(solid) = g.solid.as_ref() else {
            return (0.0, false);
        };
        let global = match &self.dist {
            Some(d) => d.global_tiles(),
            None => g.topology.coords(),
        };
        let (domain, halo) = (&self.domain, self.halo());
        let aim = self.initial_volume + self.flowed_volume;
        let topo = &g.topology;
        let room = solids::capacity(domain, topo, &self.solids, solid, global, aim, halo);
        let Some(room) = room else {
            return (0.0, false);
        };
        let destroyed = (aim - room).max(0.0);
        self.flowed_volume -= destroyed;
        (destroyed, aim >= room * (1.0 - FULL_ROOM))
    }

    /// Algorithm 1, steps 1–6, with Algorithm 2: the particles and the grid advected, the
    /// surface rebuilt from both, the topology updated and θ rasterised for the next step.
    /// `long_traces`: back-traces reach further than a tile, so the advection refreshes every
    /// ghost. `intact`: where obstacles moved, the cells whose level set survived the step (see
    /// [`Simulation::move_solids`]).
    fn move_surface(
        &mut self,
        dt: f64,
        long_traces: bool,
        intact: Option<Field<u8>>,
        fault: &mut FirstFault,
        t: &mut Timings,
    ) -> Moved {
        // Algorithm 1, steps 1–3.
        let substeps = self.move_particles(dt, fault, t);
        // Steps 3–4: the transition function's grid heat γ*, then the grid's own advection.
        let heat = self.advect_grid_state(dt, long_traces, fault, t);
        // Steps 5–6.
        let sweeps = self.rebuild_surface(intact, fault, t);
        self.reseed_particles(heat.as_ref(), dt, fault, t);
        drop(heat);
        // The next step's bounds, for how far its liquid can reach.
        let next = (self.step_floor(), self.scene.time.max_dt);
        let Simulation {
            scene,
            domain,
            solids,
            grid,
            particles,
            theta,
            plan,
            dist,
            ..
        } = self;
        let (pp, solver) = (&scene.particles, &scene.solver);
        let p = particles.as_mut();
        let d = dist.as_mut();
        let reach_cells = stages::follow_the_band(grid, p, domain, solids, solver, pp, next, d, t);
        let halo: &dyn Halo = share(dist.as_ref());
        fault.check("topology update", "the level set", finite(&grid.phi, halo));
        // θ of the state the step ends in (what a frame writes; the next step's blend takes it
        // again from its advected particles).
        if let (true, Some(p)) = (plan.has_transition(), particles.as_ref()) {
            let th = stages::rasterize_theta(p, grid, halo, t);
            fault.check("transition", "the transition function θ", finite(&th, halo));
            *theta = Some(th);
        }
        Moved {
            sweeps,
            substeps,
            reach_cells,
        }
    }

    /// Algorithm 1, steps 1–2: the particles moved, then spread evenly; step 3 (Algorithm 2,
    /// step 6): θ from the particles where they now are, so the blend follows them (the last
    /// step's θ trails by a step's travel, and a thin sheet falling half a cell a step leaves it
    /// behind). Returns the most substeps a particle took (0 without particles).
    fn move_particles(&mut self, dt: f64, fault: &mut FirstFault, t: &mut Timings) -> u32 {
        let Simulation {
            scene,
            domain,
            grid,
            particles,
            theta,
            plan,
            dist,
            ..
        } = self;
        let Some(p) = particles.as_mut() else {
            return 0;
        };
        let (pp, halo) = (&scene.particles, share(dist.as_ref()));
        let gravity = scene.physics.gravity;
        let substeps = stages::advect_particles(p, grid, domain, gravity, pp, dt, halo, t);
        fault.check("particle advection", "the particles", p.all_finite_on(halo));
        stages::correct_positions(p, grid, domain, pp, halo, t);
        let ok = p.all_finite_on(halo);
        fault.check("position correction", "the particles", ok);
        if plan.has_transition() {
            *theta = Some(stages::rasterize_theta(p, grid, halo, t));
        }
        substeps
    }

    /// Algorithm 1, step 3: the transition function's grid heat γ* (Algorithm 2, steps 1–2),
    /// returned for the reseeding; step 4: the grid's own advection. `long_traces`: every ghost
    /// was refreshed for back-traces past a tile.
    fn advect_grid_state(
        &mut self,
        dt: f64,
        long_traces: bool,
        fault: &mut FirstFault,
        t: &mut Timings,
    ) -> Option<SubField<f32>> {
        let Simulation {
            scene,
            domain,
            grid,
            theta,
            plan,
            dist,
            ..
        } = self;
        let halo: &dyn Halo = share(dist.as_ref());
        let heat = plan.has_transition().then(|| {
            t.time("transition", || {
                // Long back-traces refreshed every ghost already.
                if !long_traces {
                    stages::share_for_heat(grid, halo);
                }
                stages::grid_heat(grid, domain, &scene.exnb, scene.particles.band, halo)
            })
        });
        let phase = if plan.has_particles() {
            "grid_advect"
        } else {
            "advect"
        };
        let deep = Deep(halo);
        let reach: &dyn Halo = if long_traces { &deep } else { halo };
        let cold = theta.as_ref().map(|th| (th, scene.exnb.cold_advection));
        stages::advect_grid(grid, domain, &scene.solver, cold, dt, phase, reach, t);
        fault.check("grid advection", "the level set", finite(&grid.phi, halo));
        let vel_ok = finite_vel(&grid.vel, halo);
        fault.check("grid advection", "the velocity", vel_ok);
        heat
    }

    /// Algorithm 1, steps 5–6: particles to grid, the surface update, reinitialisation and the
    /// velocity overwrite. `intact`: where obstacles moved, the cells whose level set survived
    /// the step. Returns the reinitialisation's sweeps.
    fn rebuild_surface(
        &mut self,
        intact: Option<Field<u8>>,
        fault: &mut FirstFault,
        t: &mut Timings,
    ) -> u32 {
        let Simulation {
            scene,
            domain,
            grid,
            particles,
            theta,
            plan,
            dist,
            ..
        } = self;
        let (pp, halo) = (&scene.particles, share(dist.as_ref()));
        let splats = particles
            .as_mut()
            .map(|p| stages::particles_to_grid(p, grid, pp.per_cell, halo, t));
        if let Some(p) = particles.as_mut() {
            stages::update_surface(grid, p, theta.as_ref(), domain, pp, halo, t);
            let ok = finite(&grid.phi, halo);
            fault.check("surface reconstruction", "the level set", ok);
        }
        if let Some(mut ok) = intact {
            // Covered and uncovered cells take the level set of the liquid beside them: a cell a
            // moving wall uncovers would otherwise keep what advection brought out of the solid.
            let layers = (grid.band / domain.h() as f32).ceil() as u32 + 2;
            t.time("solids", || {
                crate::grid::extend(&grid.topology, &mut grid.phi, &mut ok, layers, halo)
            });
        }
        let rule = interface_rule(plan.has_particles(), theta.as_ref());
        let solver = &scene.solver;
        let sweeps = stages::reinitialize(grid, domain, solver, self.steps, rule, halo, t);
        fault.check("reinitialisation", "the level set", finite(&grid.phi, halo));
        if let Some(splats) = &splats {
            stages::overwrite_velocity(grid, splats, halo, t);
            let ok = finite_vel(&grid.vel, halo);
            fault.check("particle-to-grid transfer", "the velocity", ok);
        }
        sweeps
    }

    /// Algorithm 2, steps 3–5: seeding where γ* (`heat`, on this step's topology, which is about
    /// to change) > 0, cooling, heat update.
    fn reseed_particles(
        &mut self,
        heat: Option<&SubField<f32>>,
        dt: f64,
        fault: &mut FirstFault,
        t: &mut Timings,
    ) {
        let Simulation {
            scene,
            domain,
            grid,
            particles,
            theta,
            plan,
            dist,
            ..
        } = self;
        let Some(p) = particles.as_mut() else {
            return;
        };
        let halo: &dyn Halo = share(dist.as_ref());
        let r = stages::Reseeding {
            plan: *plan,
            params: &scene.particles,
            exnb: &scene.exnb,
            heat,
            theta: theta.as_ref(),
            steps: self.steps,
            start: false,
        };
        self.last_resample = stages::reseed(p, grid, domain, &r, dt, halo, t);
        fault.check("reseeding", "the particles", p.all_finite_on(halo));
    }

    /// Algorithm 1, steps 7–9: the volume controller's divergence, forces and projection,
    /// extrapolation, and the grid's velocity back to the particles. Returns the volume the
    /// controller's divergence asks for over the step (m³). `reach_cells`: how far the fastest
    /// liquid may travel in the next step (see [`Moved`]). `fills_room`: the liquid fills all
    /// the room moving obstacles leave it (the controller rests).
    fn project(
        &mut self,
        dt: f64,
        reach_cells: f32,
        fills_room: bool,
        fault: &mut FirstFault,
        t: &mut Timings,
    ) -> f64 {
        let volume = self.liquid_volume();
        let Simulation {
            scene,
            domain,
            solids,
            grid,
            particles,
            plan,
            dist,
            flow_tiles,
            last_flows,
            ..
        } = self;
        let (t0, t1) = (self.time, self.time + dt);
        let solid_velocity = solids.any_moving().then(|| {
            t.time("solids", || {
                face_velocities(domain, &grid.topology, solids, t0, t1)
            })
        });
        let halo: &dyn Halo = share(dist.as_ref());
        // Rate sources' divergence, on the slots of their tiles in the topology of now.
        let rated = flows::rated_flows(scene, flow_tiles, last_flows, &grid.topology, halo);
        let local = |s: usize, out: &mut [f32; crate::grid::TILE_VOXELS]| {
            for (origins, shape, div) in &rated {
                if let Some(o) = origins[s] {
                    sources::add_divergence(domain, shape, o, *div, out);
                }
            }
        };
        // Liquid that fills the room the obstacles leave it can be corrected by nothing.
        let divergence = if fills_room {
            self.volume_error_integral = 0.0;
            0.0
        } else {
            volume_controller(
                &scene.solver,
                volume,
                self.initial_volume + self.flowed_volume,
                &mut self.volume_error_integral,
                dt,
            )
        };
        let pr = stages::Projection {
            domain,
            gravity: scene.physics.gravity,
            density: scene.physics.density,
            params: &scene.pressure,
            divergence,
            local: (!rated.is_empty()).then_some(&local as _),
            solid_velocity: solid_velocity.as_ref(),
            particles: plan.has_particles(),
            reach_cells,
        };
        let (stats, particle_vel) = stages::project(grid, &pr, dt, halo, t);
        let vel_ok = finite_vel(&grid.vel, halo);
        fault.check("pressure projection", "the velocity", vel_ok);
        let pressure_ok = finite(&grid.pressure, halo);
        fault.check("pressure projection", "the pressure", pressure_ok);
        // The solve's share of `projection`, as sub-phases.
        t.add("cg_setup", stats.solve.setup_ms);
        t.add("cg_iterate", stats.solve.iterate_ms);
        self.last_projection = stats;
        if let Some(p) = particles.as_mut() {
            stages::grid_to_particles(p, grid, particle_vel.as_ref(), t);
            fault.check(
                "grid-to-particle transfer",
                "the particles",
                p.all_finite_on(halo),
            );
        }
        divergence * volume * dt
    }

    /// The propagated grid heat γ* of the current state (EXNB-FLIP), on the current topology: a
    /// whole state's (one process, or a gathered one).
    pub fn grid_heat(&self) -> Option<Field<f32>> {
        debug_assert!(
            self.dist.is_none(),
            "the heat of a rank's share needs its ghosts"
        );
        self.plan.has_transition().then(|| {
            stages::grid_heat(
                &self.grid,
                &self.domain,
                &self.scene.exnb,
                self.scene.particles.band,
                &WholeGrid,
            )
            .to_field(&self.grid.topology)
        })
    }

    /// The pressure problem the next step of length `dt` would solve (after advection and
    /// gravity; level-set state only), for benchmarks and solver tests: its topology, operator
    /// and right-hand side.
    pub fn projection_problem(&self, dt: f64) -> (Topology, Poisson, Field<f32>) {
        let mut g = self.grid.clone();
        let (domain, solver) = (&self.domain, &self.scene.solver);
        let mut t = Timings::default();
        let whole = &WholeGrid;
        stages::advect_grid(&mut g, domain, solver, None, dt, "advect", whole, &mut t);
        let redistance = levelset::Interface::Redistance;
        stages::reinitialize(
            &mut g, domain, solver, self.steps, redistance, whole, &mut t,
        );
        let life = self.scene.particles.ballistic_lifetime;
        let solids = &self.solids;
        stages::update_topology(
            &mut g,
            None,
            domain,
            solids,
            solver,
            life,
            None,
            &[],
            &mut t,
        );
        velocity::add_gravity(&mut g.vel, self.scene.physics.gravity, dt);
        let w = face_weights(domain, &g.topology, g.solid.as_ref());
        let op = Poisson::assemble(&g.topology, &g.phi, w);
        let b = op.divergence_rhs(&g.topology, &g.vel);
        (g.topology, op, b)
    }

    fn stats(&self, dt: f64, cfl: f64, timings: Timings) -> StepStats {
        let g = &self.grid;
        let halo = self.halo();
        let (liquid, ballistic, pmem) = match &self.particles {
            // Every process holds the whole spray.
            Some(p) => (
                p.liquid_count_on(halo) as usize,
                p.ballistic_count(),
                p.memory_bytes(),
            ),
            None => (0, 0, 0),
        };
        let owned = |s: &usize| halo.owns(*s);
        let tiles = (0..g.topology.len()).filter(owned).count() as u64;
        let voxels: u64 = (0..g.topology.len())
            .filter(owned)
            .map(|s| g.topology.active_mask(s).count() as u64)
            .sum();
        let energy = velocity::kinetic_energy_parts(
            &g.topology,
            &self.domain,
            &g.phi,
            &g.vel,
            self.scene.physics.density,
        );
        let max_speed = velocity::max_liquid_speed_on(&g.topology, &g.phi, &g.vel, halo);
        let memory = g.memory_bytes() + pmem + self.last_projection.working_bytes;
        StepStats {
            frame: self.frame + 1,
            step: self.steps,
            time: self.time,
            dt,
            cfl,
            method: self.method().name(),
            active_tiles: halo.total(tiles) as usize,
            active_voxels: halo.total(voxels),
            liquid_volume: self.liquid_volume(),
            flows: self.last_flows.as_ref().map(|f| f.0),
            ledger: Ledger::default(),
            kinetic_energy: halo.sum(&g.topology, &energy),
            max_speed,
            particles: (liquid + ballistic) as u64,
            ballistic_particles: ballistic as u64,
            // The state, plus what the projection held on top of it: the step's high-water mark on
            // the grid (tests/memory.rs checks it against the heap's).
            // Over every rank (ghost tiles included) in a distributed run.
            memory_bytes: halo.total(memory as u64),
            pressure_unknowns: self.last_projection.unknowns,
            cg_iterations: self.last_projection.solve.iterations,
            cg_residual: self.last_projection.solve.residual,
            cg_converged: self.last_projection.solve.converged,
            reinit_sweeps: 0,
            limited_by: StepRule::Given,
            max_local_cfl: 0.0,
            over_cfl: 0.0,
            particle_substeps: 0,
            timings_ms: timings,
            ranks: self
                .dist
                .as_ref()
                .map(|d| rank_stats(d, &g.topology, voxels, self.particles.as_ref())),
        }
    }

    /// Simulates up to the end of the current frame, calling `on_step` after every step. A step
    /// that cannot be taken, or that produces non-finite values, stops the frame with an error
    /// (its statistics are not reported).
    pub fn run_frame(&mut self, mut on_step: impl FnMut(&StepStats)) -> Result<(), StepError> {
        self.run_frame_observed(|_, s| on_step(s))
    }

    /// As [`Simulation::run_frame`], with the state after each step for observers that probe it.
    pub fn run_frame_observed(
        &mut self,
        on_step: impl FnMut(&Simulation, &StepStats),
    ) -> Result<(), StepError> {
        self.run_frame_stoppable(on_step, || false).map(|_| ())
    }

    /// As [`Simulation::run_frame`], asking `stop` before each step whether to end here: then the
    /// state is that of the last step taken (inside the frame, or at its start), which a
    /// checkpoint can hold and a resumed run continues from as if it had not stopped.
    pub fn run_frame_until(
        &mut self,
        mut on_step: impl FnMut(&StepStats),
        stop: impl FnMut() -> bool,
    ) -> Result<FrameEnd, StepError> {
        self.run_frame_stoppable(|_, s| on_step(s), stop)
    }

    fn run_frame_stoppable(
        &mut self,
        mut on_step: impl FnMut(&Simulation, &StepStats),
        mut stop: impl FnMut() -> bool,
    ) -> Result<FrameEnd, StepError> {
        let end = self.frame_end_time();
        let frame_length = 1.0 / self.scene.time.fps;
        let limit = self.scene.time.max_steps_per_frame;
        let mut taken = 0u32;
        while self.time < end - 1e-12f64.min(1e-6 * frame_length) {
            if stop() {
                return Ok(FrameEnd::Stopped);
            }
            let (stable, cause, rule) = self.stable_dt();
            let dt = self.shape_dt(stable);
            if !(dt.is_finite() && dt > 0.0) {
                return Err(StepError::TimeStep {
                    step: self.steps + 1,
                    time: self.time,
                    dt,
                    cause,
                });
            }
            let needed = frame_length / stable;
            if needed > limit as f64 || taken >= limit {
                return Err(StepError::TooManySteps {
                    frame: self.frame + 1,
                    dt: stable,
                    needed: needed.max(taken as f64 + 1.0),
                    limit,
                    cause,
                });
            }
            let time = self.time;
            self.step_rule = Some(if dt < stable * (1.0 - 1e-9) {
                StepRule::FrameEnd
            } else {
                rule
            });
            let s = self.step(dt);
            let fault = self.fault.take();
            if let Some(what) = fault.map(|f| f.1).or_else(|| s.non_finite()) {
                return Err(StepError::NonFinite {
                    step: s.step,
                    time,
                    what: what.into(),
                    stage: fault.map(|f| f.0),
                });
            }
            taken += 1;
            on_step(self, &s);
        }
        self.time = end;
        self.frame += 1;
        Ok(FrameEnd::Done)
    }

    /// The first state field holding a non-finite value, if any (the step itself checks each
    /// stage's outputs as it goes; this reads the whole state, for callers that inspect one).
    pub fn non_finite_field(&self) -> Option<&'static str> {
        let g = &self.grid;
        let halo = self.halo();
        if !finite(&g.phi, halo) {
            return Some("the level set");
        }
        if !finite_vel(&g.vel, halo) {
            return Some("the velocity");
        }
        if !finite(&g.pressure, halo) {
            return Some("the pressure");
        }
        if !self.theta.as_ref().is_none_or(|t| finite(t, halo)) {
            return Some("the transition function θ");
        }
        if self
            .particles
            .as_ref()
            .is_some_and(|p| !p.all_finite_on(halo))
        {
            return Some("the particles");
        }
        None
    }
}

/// Every rank's owned buckets (tile, particles) on rank 0, `None` on the others. Collective.
fn gather_particles(
    d: &Decomposition,
    local: &Topology,
    p: &Particles,
) -> Option<Vec<(crate::grid::Coord, crate::particles::Bucket)>> {
    let halo: &dyn Halo = d;
    let mut mine = Vec::new();
    for (s, b) in p.buckets.iter().enumerate() {
        if halo.owns(s) {
            for v in local.coord(s) {
                mine.extend_from_slice(&v.to_le_bytes());
            }
            let at = mine.len();
            mine.extend_from_slice(&[0; 8]);
            b.encode(p.attributes(), &mut mine);
            let n = (mine.len() - at - 8) as u64;
            mine[at..at + 8].copy_from_slice(&n.to_le_bytes());
        }
    }
    let parts = d.comm().gather(&mine)?;
    let mut out = Vec::new();
    for part in &parts {
        let mut at = 0;
        while at < part.len() {
            let v =
                |k: usize| i32::from_le_bytes(part[at + 4 * k..at + 4 * k + 4].try_into().unwrap());
            let t = [v(0), v(1), v(2)];
            let n = u64::from_le_bytes(part[at + 12..at + 20].try_into().unwrap()) as usize;
            let origin = crate::grid::tile_origin(t);
            let b = crate::particles::Bucket::decode(
                &part[at + 20..at + 20 + n],
                p.attributes(),
                origin,
            );
            out.push((t, b));
            at += 20 + n;
        }
    }
    Some(out)
}

/// Whether `scene` can run over several ranks, and if not, why (naming the key and the fix).
fn distributable(scene: &Scene) -> Result<(), BuildError> {
    let solver = scene.pressure.solver;
    if scene.kinematic.flow == Flow::Dynamic && !solver.spans_processes() {
        return Err(BuildError(format!(
            "`pressure.solver = \"{}\"` runs on one process only; use \"mgpcg\" or \
             \"jacobi\" over several MPI ranks, or run without mpirun",
            serde_json::to_value(solver)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default()
        )));
    }
    Ok(())
}

/// The run's `tiles` shared out among the ranks of `comm` by active voxels, with the ghost ring
/// `scene` needs.
pub(super) fn decompose(
    comm: Counted,
    tiles: Vec<crate::grid::Coord>,
    scene: &Scene,
) -> Decomposition {
    let domain = &scene.domain;
    let weight = |t| domain.cell_mask(t).count() as u64;
    Decomposition::new(comm, tiles, weight, ghost_ring(scene))
}

/// A distributed run's ghost ring in tiles: the scene's CFL reach, and two tiles for the
/// projection's multigrid (which reads two tiles around a rank's own) and EXNB-FLIP's heat (whose
/// blurs do).
fn ghost_ring(scene: &Scene) -> i32 {
    let two = scene.kinematic.flow == Flow::Dynamic || scene.solver.method == Method::Exnb;
    let least = if two { 2 } else { 1 };
    ring_for_reach(scene.solver.cfl).max(least)
}

/// [`LookAhead::Gravity`]'s step: the longest over which the fastest liquid, accelerated by
/// gravity `g` for the whole step, travels at most `reach` (the CFL number's cells), the
/// positive root of (speed + g·dt)·dt = reach. From rest it is √(reach/g), the step in which
/// gravity alone reaches the CFL number (Bridson's look-ahead gives the same at CFL 5); at speed
/// the margin shrinks to what gravity adds within the step. Infinite when nothing moves or
/// accelerates, NaN when the speed is not finite.
fn cfl_step(reach: f64, speed: f64, g: f64) -> f64 {
    if !speed.is_finite() {
        return f64::NAN;
    }
    // 2r / (u + √(u² + 4gr)): the root without cancellation when g·r ≪ u².
    2.0 * reach / (speed + (speed * speed + 4.0 * g * reach).sqrt())
}

/// The ghost ring, in tiles, that holds back-traces of `reach` cells and the stencils around them.
fn ring_for_reach(reach: f64) -> i32 {
    if !reach.is_finite() {
        return 1;
    }
    (((reach.ceil() as i64 + 3 + 7) / 8).clamp(1, 64)) as i32
}

/// Every rank's traffic so far, the balance and the ring (`owned`: this rank's owned active
/// voxels). Collective.
fn rank_stats(
    d: &Decomposition,
    local: &Topology,
    owned: u64,
    particles: Option<&Particles>,
) -> RankStats {
    let mine = d.comm().traffic();
    let halo: &dyn Halo = d;
    let ghosts = (0..local.len()).filter(|&s| !halo.owns(s)).count() as u64;
    let mut b = Vec::with_capacity(40);
    b.extend_from_slice(&mine.bytes_sent.to_le_bytes());
    b.extend_from_slice(&mine.wait_s.to_le_bytes());
    b.extend_from_slice(&owned.to_le_bytes());
    b.extend_from_slice(&ghosts.to_le_bytes());
    b.extend_from_slice(&(d.peers() as u64).to_le_bytes());
    let (mut mine_p, mut sent) = (0u64, 0u64);
    if let Some(p) = particles {
        let owned = p.buckets.iter().enumerate().filter(|(s, _)| halo.owns(*s));
        mine_p = owned.map(|(_, b)| b.len() as u64).sum();
        sent = p.sent;
    }
    b.extend_from_slice(&mine_p.to_le_bytes());
    b.extend_from_slice(&sent.to_le_bytes());
    let all = d.comm().all_gather(&b);
    let word = |r: &Vec<u8>, i: usize| -> [u8; 8] { r[8 * i..8 * i + 8].try_into().unwrap() };
    RankStats {
        ranks: all.len(),
        ring: d.ring(),
        imbalance: d.imbalance(),
        rebalances: d.rebalances(),
        bytes_sent: all.iter().map(|r| u64::from_le_bytes(word(r, 0))).collect(),
        wait_s: all.iter().map(|r| f64::from_le_bytes(word(r, 1))).collect(),
        collectives: mine.calls,
        exchanges: mine.exchanges,
        peers: all.iter().map(|r| u64::from_le_bytes(word(r, 4))).collect(),
        gathered_bytes: mine.gathered_bytes,
        owned_voxels: all.iter().map(|r| u64::from_le_bytes(word(r, 2))).collect(),
        ghost_tiles: all.iter().map(|r| u64::from_le_bytes(word(r, 3))).collect(),
        owned_particles: all.iter().map(|r| u64::from_le_bytes(word(r, 5))).collect(),
        particles_sent: all.iter().map(|r| u64::from_le_bytes(word(r, 6))).collect(),
    }
}

/// The grid of the first frame: the liquid's tiles (over several processes, this rank's share of
/// them), its level set and velocity, the prescribed flow of a kinematic scene.
fn initial_grid(
    scene: &Scene,
    domain: &Domain,
    solids: &Solids,
    band: f32,
    comm: Option<Counted>,
) -> (FluidGrid, Option<Decomposition>) {
    let mut grid = FluidGrid::new(band, !solids.is_empty());
    let tiles = levelset::initial_tiles(&scene.liquids, domain, band);
    let mut dist = None;
    match comm {
        None => {
            grid.set_tiles(tiles, domain, solids);
        }
        Some(comm) => {
            let mut d = decompose(comm, tiles, scene);
            grid.set_tiles(d.local_tiles(), domain, solids);
            d.plan(&grid.topology);
            dist = Some(d);
        }
    }
    let bodies = &scene.liquids;
    let phi_tiles: Vec<_> = (0..grid.topology.len())
        .map(|s| levelset::liquid_sdf_tile(bodies, domain, grid.topology.coord(s), band))
        .collect();
    for (s, t) in phi_tiles.into_iter().enumerate() {
        *grid.phi.tile_mut(s) = t;
    }
    levelset::initial_velocity(bodies, domain, &grid.topology, &mut grid.vel);
    if scene.kinematic.flow != Flow::Dynamic {
        stages::prescribe_flow(&mut grid, &scene.kinematic, domain, 0.0);
    }
    (grid, dist)
}

/// The first particles (seeded where the method wants them), their velocity from the grid and
/// their ids; θ from them (EXNB-FLIP). Returns θ and the seeding's statistics.
fn first_seeds(
    p: &mut Particles,
    grid: &mut FluidGrid,
    scene: &Scene,
    domain: &Domain,
    plan: MethodPlan,
    halo: &dyn Halo,
) -> (Option<Field<f32>>, ResampleStats) {
    let mut t = Timings::default();
    let heat = plan.has_transition().then(|| {
        stages::share_for_heat(grid, halo);
        stages::grid_heat(grid, domain, &scene.exnb, scene.particles.band, halo)
    });
    let r = stages::Reseeding {
        plan,
        params: &scene.particles,
        exnb: &scene.exnb,
        heat: heat.as_ref(),
        theta: None,
        steps: 0,
        start: true,
    };
    let resampled = stages::reseed(p, grid, domain, &r, 0.0, halo, &mut t);
    let theta = plan
        .has_transition()
        .then(|| stages::rasterize_theta(p, grid, halo, &mut t));
    transfer::grid_to_particles(&grid.topology, p, &grid.vel);
    p.assign_ids(&grid.topology, halo);
    (theta, resampled)
}

/// Where the particles define the surface, reinitialisation during a step must not move it: all
/// of it for NB-FLIP and FLIP, where θ > 0 for EXNB-FLIP.
fn interface_rule(particles: bool, theta: Option<&Field<f32>>) -> levelset::Interface<'_> {
    match (particles, theta) {
        (true, Some(theta)) => levelset::Interface::KeepWhere(theta),
        (true, None) => levelset::Interface::Keep,
        _ => levelset::Interface::Redistance,
    }
}

/// The divergence (1/s) the volume controller asks of the liquid this step: proportional and
/// integral in the relative volume error, as Kim et al. 2007 (zero when the controller is off).
/// Its time constant is at least two steps: a step never removes more than half the error, so a
/// step longer than the time constant does not overshoot. Errors within [`VOLUME_DEADBAND`] are
/// left alone: a still pool's reinitialisation drifts by a few parts in a million, and a
/// controller fast enough for splashes would stir it into currents of 0.4 mm/s for nothing a
/// render shows.
fn volume_controller(
    solver: &SolverParams,
    volume: f64,
    initial: f64,
    integral: &mut f64,
    dt: f64,
) -> f64 {
    if !solver.volume_correction || initial <= 0.0 {
        return 0.0;
    }
    let raw = volume / initial - 1.0;
    let error = raw.signum() * (raw.abs() - VOLUME_DEADBAND).max(0.0);
    *integral += error * dt;
    let kp = 1.0 / solver.volume_correction_time.max(2.0 * dt);
    let ki = kp * kp / 16.0;
    -(kp * error + ki * *integral)
}

/// The share of its room below which liquid is taken to fill it (0.1 %).
const FULL_ROOM: f64 = 1e-3;

/// The relative volume error the controller ignores (0.01 %).
const VOLUME_DEADBAND: f64 = 1e-4;

#[cfg(test)]
mod tests {
    use super::cfl_step;

    #[test]
    fn the_cfl_step_travels_the_cfl_number_with_gravity_over_the_step() {
        let (reach, g) = (5.0 / 128.0, 9.81);
        // From rest, gravity alone covers the reach: g·dt² = reach.
        let rest = cfl_step(reach, 0.0, g);
        assert!((rest - (reach / g).sqrt()).abs() < 1e-12 * rest);
        // Bridson's look-ahead gives the same step from rest at CFL 5.
        let h = 1.0 / 128.0;
        assert!((rest - 5.0 * h / (5.0 * h * g).sqrt()).abs() < 1e-12);
        for u in [0.1, 1.0, 3.0, 30.0, 3e4] {
            let dt = cfl_step(reach, u, g);
            let travel = (u + g * dt) * dt;
            assert!((travel - reach).abs() < 1e-9 * reach, "{u}: {travel}");
            // Closer to the CFL number than the look-ahead √(5hg), and never past it.
            assert!(
                u * dt <= reach && dt > 5.0 * h / (u + (5.0 * h * g).sqrt()),
                "{u}"
            );
        }
        // Without gravity the plain CFL limit; nothing moving: no limit; non-finite: no step.
        assert!((cfl_step(reach, 2.0, 0.0) - reach / 2.0).abs() < 1e-15);
        assert_eq!(cfl_step(reach, 0.0, 0.0), f64::INFINITY);
        assert!(cfl_step(reach, f64::NAN, g).is_nan());
        assert!(cfl_step(reach, f64::INFINITY, g).is_nan());
    }
}
