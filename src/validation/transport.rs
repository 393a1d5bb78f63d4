//! Surface transport alone (Zalesak's slotted sphere, Enright's deformation): the flow is
//! prescribed and returns every point to its start at the end of the cycle, so the exact answer is
//! the initial shape. Measured: the volume lost and the symmetric difference between the final and
//! the initial liquid, cell by cell, both as fractions of the initial volume.

use super::CaseError;
use super::Run;
use crate::grid::{Coord, TILE_VOXELS};
use crate::levelset;
use hashbrown::HashMap;
use std::collections::BTreeMap;

pub(super) fn measure(
    run: &mut Run,
) -> Result<(&'static str, &'static str, BTreeMap<String, f64>), CaseError> {
    let sim = &run.sim;
    if !sim.is_kinematic() {
        return Err(CaseError::NotMeasurable(
            "a transport case needs a `[kinematic]` flow".into(),
        ));
    }
    let cycle = sim.scene.kinematic.period;
    // The exact answer: the initial bodies' inside, on the tiles that hold them.
    let bodies = &sim.scene.liquids;
    let band = sim.band();
    let exact: HashMap<Coord, [bool; TILE_VOXELS]> =
        levelset::initial_tiles(bodies, &sim.domain, band)
            .into_iter()
            .map(|t| {
                let phi = levelset::liquid_sdf_tile(bodies, &sim.domain, t, band);
                (t, phi.map(|v| v < 0.0))
            })
            .collect();
    let exact_cells: u64 = exact
        .values()
        .map(|m| m.iter().filter(|&&b| b).count() as u64)
        .sum();
    run.until(cycle, |_| {})?;

    let sim = &run.sim;
    let topo = &sim.grid.topology;
    let mut differ = 0u64;
    let mut seen = 0u64;
    for (slot, &t) in topo.coords().iter().enumerate() {
        let phi = sim.grid.phi.tile(slot);
        let want = exact.get(&t);
        for (n, &v) in phi.iter().enumerate() {
            let inside = v < 0.0;
            let should = want.is_some_and(|m| m[n]);
            differ += (inside != should) as u64;
            seen += should as u64;
        }
    }
    // Exact liquid on tiles the run no longer has is lost liquid.
    differ += exact_cells - seen;
    let v0 = sim.initial_volume;
    let h3 = sim.domain.h().powi(3);
    let mut m = BTreeMap::new();
    m.insert("volume_loss".into(), 1.0 - sim.liquid_volume() / v0);
    m.insert("shape_error".into(), differ as f64 * h3 / v0);
    m.insert("cycle_s".into(), cycle);
    Ok((
        "shape_error",
        "exact transport: the prescribed flow returns the initial shape (Enright et al. 2002)",
        m,
    ))
}
