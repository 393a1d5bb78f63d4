//! Moving obstacles' stage: the solid field carried to the end of a step, and what an obstacle
//! closing over liquid destroyed. It reads and writes only what it is given; the books are
//! [`super::Simulation`]'s.

use super::state::FluidGrid;
use super::stats::Timings;
use crate::grid::{Coord, Domain, Field, Halo};
use crate::solids::{self, intact_cells, tile_changed, Changed, Solids};
use std::time::Instant;

/// Within this fraction the liquid fills the room the obstacles leave it (the volume controller
/// then rests: it can correct nothing).
pub(super) const FULL_ROOM: f64 = 1e-3;

/// Moving obstacles carried from `t0` to `t1`: the solid field of `grid` evaluated again on the
/// tiles near their paths. Returns, when something moved, which cells' level set came through
/// the step intact (outside the solid at both ends of it); the rest are covered or uncovered,
/// and the surface update extends the liquid's level set into them.
pub(super) fn move_to(
    solids: &mut Solids,
    grid: &mut FluidGrid,
    domain: &Domain,
    (t0, t1): (f64, f64),
    t: &mut Timings,
) -> Option<Field<u8>> {
    if !solids.any_moving() {
        return None;
    }
    let start = Instant::now();
    solids.time = t1;
    let changed = solids.changed(t0, t1);
    if matches!(changed, Changed::Nowhere) {
        return None;
    }
    let solids = &*solids;
    let topo = &grid.topology;
    if let Some(field) = &mut grid.solid {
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

/// What moving obstacles destroyed of liquid that no longer fits beside them (incompressible, it
/// has nowhere to go), given the volume aimed at (`aim`, m³) and every active tile of the run
/// (`global`, sorted): the excess of the aim over the room left ([`solids::capacity`]), and
/// whether the liquid now fills its room. Collective.
pub(super) fn crushed(
    solids: &Solids,
    grid: &FluidGrid,
    domain: &Domain,
    global: &[Coord],
    aim: f64,
    halo: &dyn Halo,
) -> (f64, bool) {
    let Some(solid) = grid.solid.as_ref() else {
        return (0.0, false);
    };
    let topo = &grid.topology;
    let Some(room) = solids::capacity(domain, topo, solids, solid, global, aim, halo) else {
        return (0.0, false);
    };
    ((aim - room).max(0.0), aim >= room * (1.0 - FULL_ROOM))
}
