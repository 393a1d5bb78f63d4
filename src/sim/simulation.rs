//! A simulation: the state, and the step as a readable list of stages (Algorithm 1 of the paper for
//! the particle methods; its grid-only subset for the level-set method).

use super::domain::Domain;
use super::kinematic;
use super::params::{Flow, Method};
use super::state::FluidGrid;
use super::stats::{StepStats, Timings};
use crate::advect;
use crate::levelset;
use crate::pressure::{self, ProjectionStats};
use crate::scene::Scene;
use crate::solids::{face_weights, Solids};
use crate::velocity;
use std::time::Instant;

/// Why a scene cannot be simulated as asked.
#[derive(Debug, Clone, PartialEq)]
pub struct UnsupportedMethod(pub Method);

impl std::fmt::Display for UnsupportedMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "method `{}` is not built yet; available: levelset",
            self.0.name()
        )
    }
}

/// A running simulation.
pub struct Simulation {
    /// The scene it runs.
    pub scene: Scene,
    /// The simulation box.
    pub domain: Domain,
    /// Static obstacles.
    pub solids: Solids,
    /// Grid state.
    pub grid: FluidGrid,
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
    /// The volume controller's integral of the relative volume error (s).
    pub volume_error_integral: f64,
}

impl Simulation {
    /// Builds the initial state of a scene: the liquid's tiles, its level set and velocity.
    pub fn new(scene: Scene) -> Result<Simulation, UnsupportedMethod> {
        let method = scene.solver.method;
        if method != Method::Levelset {
            return Err(UnsupportedMethod(method));
        }
        let domain = scene.domain.clone();
        let solids = Solids {
            obstacles: scene.obstacles.clone(),
        };
        let band_cells = scene.solver.band_cells(if method.has_particles() {
            scene.particles.band
        } else {
            0
        });
        let band = (band_cells as f64 * domain.h()) as f32;
        let mut grid = FluidGrid::new(band, !solids.is_empty());
        let tiles = levelset::initial_tiles(&scene.liquids, &domain, band);
        grid.set_tiles(tiles, &domain, &solids);
        let topo = &grid.topology;
        let bodies = &scene.liquids;
        let phi_tiles: Vec<_> = (0..topo.len())
            .map(|s| levelset::liquid_sdf_tile(bodies, &domain, topo.coord(s), band))
            .collect();
        for (s, t) in phi_tiles.into_iter().enumerate() {
            *grid.phi.tile_mut(s) = t;
        }
        levelset::initial_velocity(bodies, &domain, &grid.topology, &mut grid.vel);
        if scene.kinematic.flow != Flow::Dynamic {
            kinematic::fill_faces(
                &scene.kinematic,
                &domain,
                &grid.topology,
                &mut grid.vel,
                0.0,
            );
        }
        let mut sim = Simulation {
            initial_volume: 0.0,
            scene,
            domain,
            solids,
            grid,
            time: 0.0,
            steps: 0,
            frame: 0,
            last_projection: ProjectionStats::default(),
            volume_error_integral: 0.0,
        };
        let mut t = Timings::default();
        sim.reinitialize(&mut t);
        sim.update_topology(&mut t);
        sim.initial_volume = sim.liquid_volume();
        Ok(sim)
    }

    /// The method being run.
    pub fn method(&self) -> Method {
        self.scene.solver.method
    }

    /// Band half-width (m).
    pub fn band(&self) -> f32 {
        self.grid.band
    }

    /// Current liquid volume (m³).
    pub fn liquid_volume(&self) -> f64 {
        levelset::liquid_volume(
            &self.grid.topology,
            &self.domain,
            &self.grid.phi,
            self.grid.solid.as_ref(),
        )
    }

    /// Time of the end of the frame in progress.
    pub fn frame_end_time(&self) -> f64 {
        (self.frame + 1) as f64 / self.scene.time.fps
    }

    /// The next time step: the CFL limit (with a look-ahead for gravity, as in Bridson's book),
    /// capped by `time.max_dt`, and shaped so the frame ends exactly on its time.
    pub fn choose_dt(&self) -> f64 {
        let h = self.domain.h();
        let g = self.scene.physics.gravity;
        let g = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
        let look_ahead = if self.is_kinematic() {
            0.0
        } else {
            (5.0 * h * g).sqrt()
        };
        let speed = velocity::max_speed(&self.grid.vel) + look_ahead;
        let mut dt = self.scene.time.max_dt;
        if speed > 0.0 {
            dt = dt.min(self.scene.solver.cfl * h / speed);
        }
        let left = self.frame_end_time() - self.time;
        if left <= dt * (1.0 + 1e-9) {
            left.max(0.0)
        } else if left < 2.0 * dt {
            0.5 * left
        } else {
            dt
        }
    }

    /// Whether the flow is prescribed (a transport test) rather than simulated.
    pub fn is_kinematic(&self) -> bool {
        self.scene.kinematic.flow != Flow::Dynamic
    }

    /// Advances by one step of length `dt` and returns its statistics.
    pub fn step(&mut self, dt: f64) -> StepStats {
        let start = Instant::now();
        let mut t = Timings::default();
        if self.is_kinematic() {
            // The midpoint velocity makes the surface's path second order in time.
            self.prescribe_flow(self.time + 0.5 * dt);
        }
        let speed_before = velocity::max_speed(&self.grid.vel);
        self.advect(dt, &mut t);
        let sweeps = self.reinitialize(&mut t);
        self.update_topology(&mut t);
        if !self.is_kinematic() {
            self.project(dt, &mut t);
        }
        self.time += dt;
        self.steps += 1;
        t.add("total", start.elapsed().as_secs_f64() * 1e3);
        let mut stats = self.stats(dt, speed_before * dt / self.domain.h(), t);
        stats.reinit_sweeps = sweeps;
        stats
    }

    /// Sets the velocity to the prescribed flow at time `t`.
    fn prescribe_flow(&mut self, t: f64) {
        let g = &mut self.grid;
        kinematic::fill_faces(
            &self.scene.kinematic,
            &self.domain,
            &g.topology,
            &mut g.vel,
            t,
        );
    }

    /// Grid advection: φ semi-Lagrangian, velocity MacCormack (only near the liquid; the rest is
    /// extrapolated after the projection).
    fn advect(&mut self, dt: f64, t: &mut Timings) {
        let g = &mut self.grid;
        let (topo, domain) = (&g.topology, &self.domain);
        let solver = &self.scene.solver;
        let phi = t.time("levelset", || {
            advect::advect_level_set(topo, domain, &g.phi, &g.vel, dt, solver.levelset_advection)
        });
        let near = 2.0 * domain.h() as f32;
        let vel = t.time("advect", || {
            advect::advect_velocity(
                topo,
                domain,
                &g.vel,
                dt,
                solver.velocity_advection,
                &phi,
                near,
            )
        });
        g.phi = phi;
        g.vel = vel;
    }

    fn reinitialize(&mut self, t: &mut Timings) -> u32 {
        let every = self.scene.solver.reinit_every as u64;
        if self.steps > 0 && (every == 0 || !self.steps.is_multiple_of(every)) {
            return 0;
        }
        let g = &mut self.grid;
        let stats = t.time("reinit", || {
            levelset::reinitialize(
                &g.topology,
                &self.domain,
                &mut g.phi,
                g.band,
                None,
                self.scene.solver.reinit_sweeps,
            )
        });
        stats.sweeps
    }

    /// Grows and shrinks the active tiles to cover the band; new tiles get their distances from
    /// their neighbours.
    fn update_topology(&mut self, t: &mut Timings) {
        let start = Instant::now();
        let g = &mut self.grid;
        for _round in 0..4 {
            let tiles = levelset::band_tiles(&g.topology, &self.domain, &g.phi, g.band);
            if tiles.as_slice() == g.topology.coords() {
                break;
            }
            let remap = g.set_tiles(tiles, &self.domain, &self.solids);
            let fresh: Vec<usize> = remap.new_slots().collect();
            if fresh.is_empty() {
                break;
            }
            levelset::reinitialize(
                &g.topology,
                &self.domain,
                &mut g.phi,
                g.band,
                Some(&fresh),
                self.scene.solver.reinit_sweeps,
            );
        }
        t.add("topology", start.elapsed().as_secs_f64() * 1e3);
    }

    /// Gravity, pressure projection, extrapolation and solid conditions.
    fn project(&mut self, dt: f64, t: &mut Timings) {
        let divergence = self.volume_controller(dt);
        let g = &mut self.grid;
        let topo = &g.topology;
        let weights = t.time("projection", || {
            velocity::add_gravity(&mut g.vel, self.scene.physics.gravity, dt);
            face_weights(&self.domain, topo, g.solid.as_ref())
        });
        let g = &mut self.grid;
        let topo = &g.topology;
        let mut proj = t.time("projection", || {
            pressure::project(
                topo,
                &g.phi,
                &mut g.vel,
                &mut g.pressure,
                weights,
                dt,
                self.scene.physics.density,
                self.domain.h(),
                divergence,
                &self.scene.pressure,
            )
        });
        let layers = (g.band / self.domain.h() as f32).ceil() as u32 + 1;
        t.time("extrapolate", || {
            velocity::extrapolate(topo, &mut g.vel, &mut proj.valid, layers);
            velocity::enforce_solid(&mut g.vel, &proj.op.weights);
        });
        self.last_projection = proj.stats;
    }

    /// The pressure problem the next step of length `dt` would solve (after advection and
    /// gravity), for benchmarks and solver tests: the operator and its right-hand side.
    pub fn projection_problem(
        &self,
        dt: f64,
    ) -> (
        crate::grid::Topology,
        crate::pressure::Poisson,
        crate::grid::Field<f32>,
    ) {
        let mut copy = Simulation {
            scene: self.scene.clone(),
            domain: self.domain.clone(),
            solids: self.solids.clone(),
            grid: self.grid.clone(),
            time: self.time,
            steps: self.steps,
            frame: self.frame,
            initial_volume: self.initial_volume,
            last_projection: self.last_projection,
            volume_error_integral: self.volume_error_integral,
        };
        let mut t = Timings::default();
        copy.advect(dt, &mut t);
        copy.reinitialize(&mut t);
        copy.update_topology(&mut t);
        let g = &mut copy.grid;
        velocity::add_gravity(&mut g.vel, self.scene.physics.gravity, dt);
        let w = face_weights(&copy.domain, &g.topology, g.solid.as_ref());
        let op = crate::pressure::Poisson::assemble(&g.topology, &g.phi, w);
        let b = op.divergence_rhs(&g.topology, &g.vel);
        (copy.grid.topology, op, b)
    }

    /// The divergence (1/s) the volume controller asks of the liquid this step: proportional and
    /// integral in the relative volume error, as Kim et al. 2007 (zero when the controller is off).
    fn volume_controller(&mut self, dt: f64) -> f64 {
        if !self.scene.solver.volume_correction || self.initial_volume <= 0.0 {
            return 0.0;
        }
        let error = self.liquid_volume() / self.initial_volume - 1.0;
        self.volume_error_integral += error * dt;
        let kp = 1.0 / self.scene.solver.volume_correction_time;
        let ki = kp * kp / 16.0;
        -(kp * error + ki * self.volume_error_integral)
    }

    fn stats(&self, dt: f64, cfl: f64, timings: Timings) -> StepStats {
        let g = &self.grid;
        StepStats {
            frame: self.frame + 1,
            step: self.steps,
            time: self.time,
            dt,
            cfl,
            method: self.method().name(),
            active_tiles: g.topology.len(),
            active_voxels: g.topology.active_voxels(),
            liquid_volume: self.liquid_volume(),
            kinetic_energy: velocity::kinetic_energy(
                &g.topology,
                &self.domain,
                &g.phi,
                &g.vel,
                self.scene.physics.density,
            ),
            max_speed: velocity::max_liquid_speed(&g.topology, &g.phi, &g.vel),
            particles: 0,
            ballistic_particles: 0,
            memory_bytes: g.memory_bytes() as u64,
            pressure_unknowns: self.last_projection.unknowns,
            cg_iterations: self.last_projection.solve.iterations,
            cg_residual: self.last_projection.solve.residual,
            cg_converged: self.last_projection.solve.converged,
            reinit_sweeps: 0,
            timings_ms: timings,
        }
    }

    /// Simulates up to the end of the current frame, calling `on_step` after every step.
    pub fn run_frame(&mut self, mut on_step: impl FnMut(&StepStats)) {
        let end = self.frame_end_time();
        while self.time < end - 1e-12 {
            let dt = self.choose_dt();
            if dt <= 0.0 {
                break;
            }
            let s = self.step(dt);
            on_step(&s);
        }
        self.time = end;
        self.frame += 1;
    }
}
