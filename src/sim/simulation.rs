//! A simulation: the state, and the step as a readable list of stages. For the particle methods
//! the step is the paper's Algorithm 1; the level-set method runs its grid-only subset.

use super::domain::Domain;
use super::kinematic;
use super::params::{Flow, Method};
use super::state::FluidGrid;
use super::stats::{StepStats, Timings};
use crate::advect::{self, PositionClamp};
use crate::grid::{Field, Topology};
use crate::levelset;
use crate::particles::{self, Particles, ResampleStats, SeedBand};
use crate::pressure::{self, Poisson, ProjectionStats};
use crate::scene::Scene;
use crate::solids::{face_weights, Solids};
use crate::transfer;
use crate::transition::{self, HeatParams};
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
    },
}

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
            StepError::NonFinite { step, time, what } => write!(
                f,
                "step {step} (from t = {time} s) made {what} non-finite; the run stops here, and the last frame and checkpoint written are from before it"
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
    /// EXNB-FLIP's transition function θ per cell (rasterised particle heat), on the current
    /// topology.
    pub theta: Option<Field<f32>>,
    /// This step's propagated grid heat γ* (EXNB-FLIP), between the transition and reseeding.
    heat_star: Option<Field<f32>>,
}

impl Simulation {
    /// Builds the initial state of a scene: the liquid's tiles, its level set and velocity, and
    /// the particles of a particle method.
    pub fn new(scene: Scene) -> Result<Simulation, BuildError> {
        let method = scene.solver.method;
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
        let bodies = &scene.liquids;
        let phi_tiles: Vec<_> = (0..grid.topology.len())
            .map(|s| levelset::liquid_sdf_tile(bodies, &domain, grid.topology.coord(s), band))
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
        let particles = method.has_particles().then(|| {
            Particles::new(
                &grid.topology,
                method == Method::Exnb,
                scene.particles.per_cell,
            )
        });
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
            last_resample: ResampleStats::default(),
            volume_error_integral: 0.0,
            theta: None,
            heat_star: None,
        };
        let mut t = Timings::default();
        sim.reinitialize(&mut t, levelset::Interface::Redistance);
        sim.update_topology(&mut t);
        if sim.particles.is_some() {
            sim.compute_heat(&mut t);
            sim.reseed(&mut t, 0.0);
            sim.rasterize_theta(&mut t);
            let g = &sim.grid;
            if let Some(p) = &mut sim.particles {
                transfer::grid_to_particles(&g.topology, p, &g.vel);
            }
        }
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
        self.scene.solver.method
    }

    /// The transition function θ of EXNB-FLIP, where the method has one.
    pub fn theta(&self) -> Option<&Field<f32>> {
        self.theta.as_ref()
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

    /// Whether the flow is prescribed (a transport test) rather than simulated.
    pub fn is_kinematic(&self) -> bool {
        self.scene.kinematic.flow != Flow::Dynamic
    }

    /// The next time step: the CFL limit (with a look-ahead for gravity, as in Bridson's book),
    /// capped by `time.max_dt`, and shaped so the frame ends exactly on its time.
    pub fn choose_dt(&self) -> f64 {
        self.shape_dt(self.stable_dt().0)
    }

    /// The longest step the rules allow (the CFL limit with the gravity look-ahead, capped by
    /// `time.max_dt`), and which rule set it.
    fn stable_dt(&self) -> (f64, String) {
        let h = self.domain.h();
        let g = self.scene.physics.gravity;
        let g = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
        let look_ahead = if self.is_kinematic() {
            0.0
        } else {
            (5.0 * h * g).sqrt()
        };
        let speed = velocity::max_speed(&self.grid.vel) + look_ahead;
        let cap = self.scene.time.max_dt;
        if speed > 0.0 && self.scene.solver.cfl * h / speed < cap {
            let dt = self.scene.solver.cfl * h / speed;
            (
                dt,
                format!(
                    "CFL {} at {speed:.3e} m/s in {h:.3e} m cells",
                    self.scene.solver.cfl
                ),
            )
        } else if speed.is_finite() {
            (cap, "`time.max_dt`".into())
        } else {
            (f64::NAN, "the velocity is not finite".into())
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
        if self.is_kinematic() {
            // The midpoint velocity makes the surface's path second order in time.
            self.prescribe_flow(self.time + 0.5 * dt);
        }
        let speed_before = velocity::max_speed(&self.grid.vel);
        // Algorithm 1, steps 1–2: move the particles, then spread them evenly.
        self.advect_particles(dt, &mut t);
        self.correct_positions(&mut t);
        // Step 3: the transition function's grid heat (Algorithm 2, steps 1–2).
        self.compute_heat(&mut t);
        // Step 4: the grid's own advection.
        self.advect_grid(dt, &mut t);
        // Steps 5–6: particles to grid, the surface update, reinitialisation, the overwrite.
        let splats = self.particles_to_grid(&mut t);
        self.update_surface(&mut t);
        let theta = self.theta.take();
        let rule = interface_rule(self.particles.is_some(), theta.as_ref());
        let sweeps = self.reinitialize(&mut t, rule);
        self.theta = theta;
        self.overwrite_velocity(splats, &mut t);
        // Algorithm 2, steps 3–5: seeding where γ* > 0, cooling, heat update.
        self.reseed(&mut t, dt);
        // γ* lives on this step's topology, which is about to change.
        self.heat_star = None;
        self.update_topology(&mut t);
        // Algorithm 2, step 6: θ for the next step's blend.
        self.rasterize_theta(&mut t);
        // Steps 7–9: forces and projection, extrapolation, grid to particles.
        let particle_vel = if self.is_kinematic() {
            None
        } else {
            self.project(dt, &mut t)
        };
        self.grid_to_particles(particle_vel.as_ref(), &mut t);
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

    /// Particles along the grid velocity (RK2), spray along parabolas, then into their buckets.
    fn advect_particles(&mut self, dt: f64, t: &mut Timings) {
        let Some(p) = &mut self.particles else {
            return;
        };
        let g = &self.grid;
        let life = self.scene.particles.ballistic_lifetime as f32;
        t.time("advect", || {
            particles::advect_liquid(&g.topology, &self.domain, p, &g.vel, g.solid.as_ref(), dt);
            particles::advect_spray(&mut p.spray, &self.domain, self.scene.physics.gravity, dt);
            p.migrate(&g.topology, life);
        });
    }

    /// Position correction (section 3.2.2).
    fn correct_positions(&mut self, t: &mut Timings) {
        if !self.scene.particles.position_correction {
            return;
        }
        let Some(p) = &mut self.particles else {
            return;
        };
        let g = &self.grid;
        let life = self.scene.particles.ballistic_lifetime as f32;
        t.time("position_correct", || {
            particles::correct_positions(
                &g.topology,
                &self.domain,
                p,
                &g.vel,
                &g.phi,
                g.solid.as_ref(),
            );
            p.migrate(&g.topology, life);
        });
    }

    /// Grid advection: φ semi-Lagrangian (or MacCormack), velocity MacCormack, the latter only near
    /// the liquid (the rest is extrapolated after the projection).
    fn advect_grid(&mut self, dt: f64, t: &mut Timings) {
        let phase = if self.particles.is_some() {
            "grid_advect"
        } else {
            "advect"
        };
        let g = &mut self.grid;
        let (topo, domain) = (&g.topology, &self.domain);
        let solver = &self.scene.solver;
        let near = 2.0 * domain.h() as f32;
        let (phi, vel) = t.time(phase, || {
            let phi = advect::advect_level_set(
                topo,
                domain,
                &g.phi,
                &g.vel,
                dt,
                solver.levelset_advection,
            );
            let vel = advect::advect_velocity(
                topo,
                domain,
                &g.vel,
                dt,
                solver.velocity_advection,
                &phi,
                near,
            );
            (phi, vel)
        });
        g.phi = phi;
        g.vel = vel;
    }

    /// APIC particle-to-grid splats of the three velocity components.
    fn particles_to_grid(&mut self, t: &mut Timings) -> Option<[transfer::Splat; 3]> {
        let p = self.particles.as_ref()?;
        let topo = &self.grid.topology;
        let mass = 1.0 / self.scene.particles.per_cell as f32;
        Some(t.time("grid_transfer", || {
            [
                transfer::particles_to_grid(topo, p, 0, mass),
                transfer::particles_to_grid(topo, p, 1, mass),
                transfer::particles_to_grid(topo, p, 2, mass),
            ]
        }))
    }

    /// Step 6's surface: the erosion and union of NB-FLIP (blended with θ for EXNB-FLIP).
    fn update_surface(&mut self, t: &mut Timings) {
        let Some(p) = &self.particles else {
            return;
        };
        let g = &mut self.grid;
        let h = self.domain.h() as f32;
        let domain = &self.domain;
        let theta = self.theta.as_ref();
        let offset = self.scene.particles.surface;
        t.time("surface_reconstruct", || {
            let phi_p = levelset::particle_level_set(
                &g.topology,
                domain,
                p,
                &g.phi,
                g.solid.as_ref(),
                g.band,
                offset,
            );
            levelset::unite_eroded(
                &g.topology,
                &mut g.phi,
                &phi_p,
                theta,
                g.solid.as_ref(),
                h,
                g.band,
            );
        });
    }

    /// Step 6's velocity: the mass-weighted overwrite with the particles' momentum.
    fn overwrite_velocity(&mut self, splats: Option<[transfer::Splat; 3]>, t: &mut Timings) {
        let Some(splats) = splats else {
            return;
        };
        let g = &mut self.grid;
        t.time("grid_transfer", || {
            for (a, s) in splats.iter().enumerate() {
                transfer::overwrite(&g.topology, &g.phi, &mut g.vel[a], a, s);
            }
        });
    }

    /// Keeps the band populated: escapes, landings, removals, seeding.
    fn reseed(&mut self, t: &mut Timings, dt: f64) {
        let method = self.method();
        let Some(p) = &mut self.particles else {
            return;
        };
        let g = &self.grid;
        let h = self.domain.h() as f32;
        let params = &self.scene.particles;
        let depth = match method {
            Method::Flip => f32::INFINITY,
            _ => params.band as f32 * h,
        };
        let band = SeedBand {
            depth,
            per_cell: params.per_cell,
            seed: params.seed,
            step: self.steps,
            // After the start the surface layer (√3 cells, mantaflow's choice) is left to
            // advected particles.
            seed_below: if self.steps == 0 { 0.0 } else { 1.732 * h },
            walls: PositionClamp::new(&self.domain),
            snap: match method {
                Method::Exnb => (self.scene.exnb.snap_distance * self.domain.h()) as f32,
                _ => 0.0,
            },
            margin: params.surface.seed_margin() * h,
        };
        let (star, theta) = (self.heat_star.as_ref(), self.theta.as_ref());
        // EXNB-FLIP seeds only where γ* > 0; a cell with no hot particle yet (θ = 0) is joining.
        let filter = |s: usize, n: usize| -> Option<(f32, bool)> {
            match star {
                None => Some((0.0, false)),
                Some(star) => {
                    let g = star.tile(s)[n];
                    (g > 0.0).then(|| (g, theta.is_none_or(|th| th.tile(s)[n] <= 0.0)))
                }
            }
        };
        let mut stats = t.time("reseed", || {
            particles::resample(
                &g.topology,
                p,
                &g.phi,
                &g.vel,
                g.solid.as_ref(),
                band,
                h,
                params.ballistic_lifetime as f32,
                &filter,
            )
        });
        if let Some(star) = star {
            let cool = (self.scene.exnb.cooling * dt) as f32;
            stats.removed += t.time("transition", || {
                transition::cool_and_heat(&g.topology, p, star, cool)
            });
        }
        self.last_resample = stats;
    }

    /// Step 9: the particles take the projected velocity and its gradient (APIC), from `vel` if
    /// given (the projection's linearly continued copy), else from the grid's.
    fn grid_to_particles(&mut self, vel: Option<&[Field<f32>; 3]>, t: &mut Timings) {
        let Some(p) = &mut self.particles else {
            return;
        };
        let g = &self.grid;
        let vel = vel.unwrap_or(&g.vel);
        t.time("grid_transfer", || {
            transfer::grid_to_particles(&g.topology, p, vel)
        });
    }

    /// Where the particles define the surface, reinitialisation during a step must not move it.
    /// Algorithm 2, steps 1–2: γ from the high-passed velocity and level set one cell below the
    /// surface, propagated into the particle band (γ*). EXNB-FLIP only.
    fn compute_heat(&mut self, t: &mut Timings) {
        if self.method() != Method::Exnb {
            return;
        }
        let star = t.time("transition", || self.grid_heat());
        self.heat_star = star;
    }

    /// The propagated grid heat γ* of the current state (EXNB-FLIP), on the current topology.
    pub fn grid_heat(&self) -> Option<Field<f32>> {
        if self.method() != Method::Exnb {
            return None;
        }
        let e = &self.scene.exnb;
        let p = HeatParams {
            sigma: e.sigma as f32,
            amp_velocity: e.amp_velocity as f32,
            amp_geometry: e.amp_geometry as f32,
            threshold_velocity: e.threshold_velocity as f32,
            threshold_geometry: e.threshold_geometry as f32,
        };
        let h = self.domain.h() as f32;
        let band = self.scene.particles.band;
        let iterations = if e.propagation_iterations == 0 {
            band + 1
        } else {
            e.propagation_iterations
        };
        let dtau = e.propagation_dtau as f32;
        let g = &self.grid;
        let gamma = transition::heat(&g.topology, &self.domain, &g.phi, &g.vel, &p);
        Some(transition::propagate(
            &g.topology,
            &self.domain,
            &g.phi,
            gamma,
            // One cell past the band's depth: the deepest cells it reaches are partly inside.
            (band + 1) as f32 * h,
            dtau,
            iterations,
        ))
    }

    /// Algorithm 2, step 6: θ = min(1, hottest particle per cell). EXNB-FLIP only.
    fn rasterize_theta(&mut self, t: &mut Timings) {
        if self.method() != Method::Exnb {
            return;
        }
        let Some(p) = &self.particles else {
            return;
        };
        let topo = &self.grid.topology;
        self.theta = Some(t.time("transition", || transition::rasterize(topo, p)));
    }

    fn reinitialize(&mut self, t: &mut Timings, interface: levelset::Interface) -> u32 {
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
                interface,
            )
        });
        stats.sweeps
    }

    /// Grows and shrinks the active tiles to cover the band; new tiles get their distances from
    /// their neighbours, and particle buckets follow their tiles.
    fn update_topology(&mut self, t: &mut Timings) {
        let start = Instant::now();
        let g = &mut self.grid;
        let life = self.scene.particles.ballistic_lifetime as f32;
        for _round in 0..4 {
            let tiles = levelset::band_tiles(&g.topology, &self.domain, &g.phi, g.band);
            if tiles.as_slice() == g.topology.coords() {
                break;
            }
            let remap = g.set_tiles(tiles, &self.domain, &self.solids);
            if let Some(p) = &mut self.particles {
                p.remap(&remap, life);
            }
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
                levelset::Interface::Redistance,
            );
        }
        t.add("topology", start.elapsed().as_secs_f64() * 1e3);
    }

    /// Gravity, pressure projection, extrapolation and solid conditions. With particles, also
    /// returns the velocity they are to read: the grid's with its first air layer continued
    /// linearly (see `velocity::continue_linearly`).
    fn project(&mut self, dt: f64, t: &mut Timings) -> Option<[Field<f32>; 3]> {
        let divergence = self.volume_controller(dt);
        let g = &mut self.grid;
        let topo = &g.topology;
        let weights = t.time("projection", || {
            velocity::add_gravity(&mut g.vel, self.scene.physics.gravity, dt);
            face_weights(&self.domain, topo, g.solid.as_ref())
        });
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
        let particles = self.particles.is_some();
        let particle_vel = t.time("extrapolate", || {
            velocity::extrapolate(topo, &mut g.vel, &mut proj.valid, layers);
            velocity::enforce_solid(&mut g.vel, &proj.op.weights);
            particles
                .then(|| velocity::continue_linearly(topo, &g.vel, &proj.valid, &proj.op.weights))
        });
        self.last_projection = proj.stats;
        particle_vel
    }

    /// The pressure problem the next step of length `dt` would solve (after advection and
    /// gravity; level-set state only), for benchmarks and solver tests: its topology, operator
    /// and right-hand side.
    pub fn projection_problem(&self, dt: f64) -> (Topology, Poisson, Field<f32>) {
        let mut copy = Simulation {
            scene: self.scene.clone(),
            domain: self.domain.clone(),
            solids: self.solids.clone(),
            grid: self.grid.clone(),
            particles: None,
            time: self.time,
            steps: self.steps,
            frame: self.frame,
            initial_volume: self.initial_volume,
            last_projection: self.last_projection,
            last_resample: self.last_resample,
            volume_error_integral: self.volume_error_integral,
            theta: None,
            heat_star: None,
        };
        let mut t = Timings::default();
        copy.advect_grid(dt, &mut t);
        copy.reinitialize(&mut t, levelset::Interface::Redistance);
        copy.update_topology(&mut t);
        let g = &mut copy.grid;
        velocity::add_gravity(&mut g.vel, self.scene.physics.gravity, dt);
        let w = face_weights(&copy.domain, &g.topology, g.solid.as_ref());
        let op = Poisson::assemble(&g.topology, &g.phi, w);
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
        let (liquid, ballistic, pmem) = match &self.particles {
            Some(p) => (p.liquid_count(), p.ballistic_count(), p.memory_bytes()),
            None => (0, 0, 0),
        };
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
            particles: (liquid + ballistic) as u64,
            ballistic_particles: ballistic as u64,
            memory_bytes: (g.memory_bytes() + pmem) as u64,
            pressure_unknowns: self.last_projection.unknowns,
            cg_iterations: self.last_projection.solve.iterations,
            cg_residual: self.last_projection.solve.residual,
            cg_converged: self.last_projection.solve.converged,
            reinit_sweeps: 0,
            timings_ms: timings,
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
        mut on_step: impl FnMut(&Simulation, &StepStats),
    ) -> Result<(), StepError> {
        let end = self.frame_end_time();
        let frame_length = 1.0 / self.scene.time.fps;
        let limit = self.scene.time.max_steps_per_frame;
        let mut taken = 0u32;
        while self.time < end - 1e-12f64.min(1e-6 * frame_length) {
            let (stable, cause) = self.stable_dt();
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
            let s = self.step(dt);
            if let Some(what) = s.non_finite().or_else(|| self.non_finite_field()) {
                return Err(StepError::NonFinite {
                    step: s.step,
                    time,
                    what: what.into(),
                });
            }
            taken += 1;
            on_step(self, &s);
        }
        self.time = end;
        self.frame += 1;
        Ok(())
    }

    /// The first state field holding a non-finite value, if any: checked after every step (one
    /// read of each field, about 1 % of a step), so that no statistic or file carries one.
    pub fn non_finite_field(&self) -> Option<&'static str> {
        use rayon::prelude::*;
        let finite = |f: &Field<f32>| {
            f.tiles()
                .par_iter()
                .all(|t| t.iter().all(|v| v.is_finite()))
        };
        let g = &self.grid;
        if !finite(&g.phi) {
            return Some("the level set");
        }
        if !g.vel.iter().all(finite) {
            return Some("the velocity");
        }
        if !finite(&g.pressure) {
            return Some("the pressure");
        }
        if !self.theta.as_ref().is_none_or(finite) {
            return Some("the transition function θ");
        }
        if self.particles.as_ref().is_some_and(|p| !p.all_finite()) {
            return Some("the particles");
        }
        None
    }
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
