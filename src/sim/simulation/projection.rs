//! The pressure projection of a step, with the volume controller's divergence and the rate
//! flows' sources and sinks, and the problem it solves (for the solver benchmarks).

use super::finite;
use super::finite_vel;
use super::FirstFault;
use super::Simulation;
use crate::grid::Field;
use crate::grid::Halo;
use crate::grid::Topology;
use crate::grid::WholeGrid;
use crate::levelset;
use crate::pressure::Poisson;
use crate::sim::flows;
use crate::sim::params::SolverParams;
use crate::sim::stages;
use crate::sim::stages::share;
use crate::sim::stats::Timings;
use crate::solids::face_velocities;
use crate::solids::face_weights;
use crate::sources;
use crate::velocity;

impl Simulation {
    /// Algorithm 1, steps 7–9: the volume controller's divergence, forces and projection,
    /// extrapolation, and the grid's velocity back to the particles. Returns the volume the
    /// controller's divergence asks for over the step (m³). `reach_cells`: how far the fastest
    /// liquid may travel in the next step (see [`Moved`]). `fills_room`: the liquid fills all
    /// the room moving obstacles leave it (the controller rests).
    pub(super) fn project(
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
}

/// The divergence (1/s) the volume controller asks of the liquid this step: proportional and
/// integral in the relative volume error, as Kim et al. 2007 (zero when the controller is off).
/// Its time constant is at least two steps: a step never removes more than half the error, so a
/// step longer than the time constant does not overshoot. The integral gain kp²/16 takes out a
/// steady drift slowly (a tenth is left after 100 steps at the two-step floor) and never
/// overshoots it. A faster integral holds a collapse's volume closer but re-inflates the film
/// the level set loses of a thin sheet: with kp²/4 a falling one-cell sheet sits 3.3 cells above
/// free fall instead of 1.2 (`tests/extremes.rs`; docs/limits.md). Errors within
/// [`VOLUME_DEADBAND`] are left alone: a still pool's reinitialisation drifts by a few parts in a
/// million, and a controller fast enough for splashes would stir it into currents of 0.4 mm/s
/// for nothing a render shows.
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

/// The relative volume error the controller ignores (0.01 %).
const VOLUME_DEADBAND: f64 = 1e-4;

#[cfg(test)]
mod tests {
    use super::*;

    /// The loop of the controller and a liquid that drifts by `drift` (relative volume) every
    /// step: the next error is this one plus the controller's divergence over the step plus the
    /// drift. Returns the error after each of `steps` steps.
    fn drifting(dt: f64, drift: f64, steps: usize) -> Vec<f64> {
        let solver = SolverParams::default();
        let (mut e, mut integral) = (0.0, 0.0);
        (0..steps)
            .map(|_| {
                let div = volume_controller(&solver, 1.0 + e, 1.0, &mut integral, dt);
                e += div * dt + drift;
                e
            })
            .collect()
    }

    /// A steady drift is taken out, not only held: under the proportional part alone the error
    /// would settle at drift / (kp·dt) (twice the drift per step at the two-step floor). Within
    /// 100 steps at the floor (1/60 s steps) it is under a tenth of that, within 400 steps of a
    /// fifth of the time constant under a twentieth (kp²/32 leaves 0.26 and 0.10), and it never
    /// crosses zero: no overshoot (kp²/3 overshoots with short steps).
    #[test]
    fn a_steady_drift_is_taken_out_without_overshoot() {
        let tau = SolverParams::default().volume_correction_time;
        let drift = 1e-3;
        for (dt, steps, within) in [(1.0 / 60.0, 100, 0.1), (tau / 5.0, 399, 0.05)] {
            let held = drift / (dt / tau.max(2.0 * dt));
            let e = drifting(dt, drift, 400);
            assert!(
                e[steps] < within * held,
                "dt {dt}: error {} after {steps} steps, the proportional part alone holds {held}",
                e[steps]
            );
            let least = e.iter().copied().fold(f64::INFINITY, f64::min);
            assert!(least > 0.0, "dt {dt}: overshoot to {least}");
        }
    }
}
