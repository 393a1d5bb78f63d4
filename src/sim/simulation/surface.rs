//! Algorithm 1, steps 1–6, with Algorithm 2: the particles and the grid advected, the surface
//! rebuilt from both, the particles reseeded.

use super::finite;
use super::finite_vel;
use super::FirstFault;
use super::Simulation;
use crate::grid::Deep;
use crate::grid::Field;
use crate::grid::Halo;
use crate::grid::SubField;
use crate::levelset;
use crate::sim::stages;
use crate::sim::stages::share;
use crate::sim::stats::Timings;

impl Simulation {
    /// Algorithm 1, steps 1–6, with Algorithm 2: the particles and the grid advected, the
    /// surface rebuilt from both, the topology updated and θ rasterised for the next step.
    /// `long_traces`: back-traces reach further than a tile, so the advection refreshes every
    /// ghost. `intact`: where obstacles moved, the cells whose level set survived the step (see
    /// the obstacles stage, `sim::obstacles::move_to`).
    pub(super) fn move_surface(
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

/// What moving the surface (Algorithm 1, steps 1–6) reports to the rest of the step.
pub(super) struct Moved {
    /// The reinitialisation's sweeps.
    pub(super) sweeps: u32,
    /// The most substeps a particle took.
    pub(super) substeps: u32,
    /// How far in cells the fastest liquid may travel in the next step: how many layers the
    /// projection's extrapolation carries the velocity into the air.
    pub(super) reach_cells: f32,
}
