//! A step's statistics: what it measured, and its closed volume book.

use super::rank_stats;
use super::Moved;
use super::Simulation;
use super::Travel;
use crate::sim::ledger::Ledger;
use crate::sim::stats::StepRule;
use crate::sim::stats::StepStats;
use crate::sim::stats::Timings;
use crate::velocity;

impl Simulation {
    /// The statistics of the step just taken, with its closed volume book.
    pub(super) fn step_stats(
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
        // The balance follows the work: the next rebalance weighs particles by what they cost.
        if let (Some(d), Some(r)) = (self.dist.as_mut(), stats.ranks.as_ref()) {
            d.weigh_particles(r.measured_particle_weight);
        }
        stats
    }

    pub(super) fn stats(&self, dt: f64, cfl: f64, timings: Timings) -> StepStats {
        let g = &self.grid;
        let halo = self.halo();
        let (liquid, ballistic, pmem) = match &self.particles {
            // Each process holds the spray over its tiles.
            Some(p) => (
                p.liquid_count_on(halo) as usize,
                halo.total(p.ballistic_count() as u64) as usize,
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
            ranks: self.dist.as_ref().map(|d| {
                let mine = (voxels, memory as u64);
                rank_stats(d, &g.topology, mine, self.particles.as_ref(), &timings)
            }),
            timings_ms: timings,
        }
    }
}
