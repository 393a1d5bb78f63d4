//! A simulation: the state, and the step as a readable list of stages. For the particle methods
//! the step is the paper's Algorithm 1; the level-set method runs its grid-only subset.

use super::flows::{FlowTiles, Flowing};
use super::obstacles;
use super::params::{Flow, Method};
use super::plan::MethodPlan;
use super::stages::{self, share};
use super::state::FluidGrid;
use super::stats::{FlowStats, StepRule, StepStats, Timings};
use crate::grid::{Domain, Field, Halo, WholeGrid};
use crate::levelset;
use crate::particles::{Particles, ResampleStats};
use crate::pressure::ProjectionStats;
use crate::ranks::Decomposition;
use crate::sim::Scene;
use crate::solids::Solids;
use crate::velocity;
use std::time::Instant;

mod across_ranks;
mod build;
mod errors;
mod flowing;
mod projection;
mod report;
mod surface;
mod timestep;

use across_ranks::{rank_stats, ring_for_reach};
pub(super) use build::{decompose, decompose_as};
pub use errors::{BuildError, StepError};
use surface::Moved;
use timestep::Travel;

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
    /// Per source of the scene, what it emitted ahead of its rate (m³). The shrunk stamp never
    /// runs ahead, so this is what a step that could emit nothing left owing (negative, at most
    /// one step's share), emitted by the next fill.
    pub sources_ahead: Vec<f64>,
    /// This rank's share of the tiles in a distributed run (`None` on one process, which holds
    /// every tile).
    pub(super) dist: Option<Decomposition>,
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
    /// Books what moving obstacles destroyed ([`obstacles::crushed`]): the volume aimed at
    /// follows the room left them. Returns it (m³) and whether the liquid fills its room, when
    /// the controller can correct nothing. Collective.
    fn book_crushed(&mut self) -> (f64, bool) {
        let global = match &self.dist {
            Some(d) => d.global_tiles(),
            None => self.grid.topology.coords(),
        };
        let aim = self.initial_volume + self.flowed_volume;
        let (solids, grid, domain) = (&self.solids, &self.grid, &self.domain);
        let (destroyed, full) = obstacles::crushed(solids, grid, domain, global, aim, self.halo());
        self.flowed_volume -= destroyed;
        (destroyed, full)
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

    /// Time of the end of the frame in progress.
    pub fn frame_end_time(&self) -> f64 {
        (self.frame + 1) as f64 / self.scene.time.fps
    }

    /// Whether the flow is prescribed (a transport test) rather than simulated.
    pub fn is_kinematic(&self) -> bool {
        self.scene.kinematic.flow != Flow::Dynamic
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
        let span = (self.time, self.time + dt);
        let intact =
            obstacles::move_to(&mut self.solids, &mut self.grid, &self.domain, span, &mut t);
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
