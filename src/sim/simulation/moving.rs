//! Moving obstacles' stage: the solid field carried to the end of the step, and what an
//! obstacle closing over liquid destroyed.

use super::Instant;
use super::Simulation;
use super::FULL_ROOM;
use crate::grid::Field;
use crate::sim::stats::Timings;
use crate::solids;
use crate::solids::intact_cells;
use crate::solids::tile_changed;
use crate::solids::Changed;

impl Simulation {
    /// Moving obstacles to the end of a step of length `dt`: the solid field evaluated again on
    /// the tiles near their paths. Returns, when something moved, which cells' level set came
    /// through the step intact (outside the solid at both ends of it); the rest are covered or
    /// uncovered, and the surface update extends the liquid's level set into them.
    pub(super) fn move_solids(&mut self, dt: f64, t: &mut Timings) -> Option<Field<u8>> {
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
    pub(super) fn book_crushed(&mut self) -> (f64, bool) {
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
}
