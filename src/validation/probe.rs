//! Reading the liquid's surface off the level set along grid lines, the way an experiment reads a
//! water line off a ruler: crossings of φ = 0 between neighbouring cell centres, interpolated
//! linearly. These run after a step, a few hundred voxel lookups each, never inside the solver.

use crate::sim::Simulation;

fn phi(sim: &Simulation, c: [i32; 3]) -> f64 {
    sim.grid.phi.get(&sim.grid.topology, c) as f64
}

/// World y of the highest liquid-to-air crossing in the column of cells (i, ·, k), or `None` when
/// the column holds no surface.
pub fn surface_height(sim: &Simulation, i: i32, k: i32) -> Option<f64> {
    let h = sim.domain.h();
    let ny = sim.domain.cells[1];
    let mut above = phi(sim, [i, ny - 1, k]);
    for j in (0..ny - 1).rev() {
        let here = phi(sim, [i, j, k]);
        if here < 0.0 && above >= 0.0 {
            let y = sim.domain.transform.voxel_center([i, j, k])[1];
            return Some(y + h * here / (here - above));
        }
        above = here;
    }
    None
}

/// World x of the farthest liquid-to-air crossing along the row of cells (·, j, k), or `None`
/// when the row holds no liquid.
pub fn front_position(sim: &Simulation, j: i32, k: i32) -> Option<f64> {
    let h = sim.domain.h();
    let nx = sim.domain.cells[0];
    let mut ahead = phi(sim, [nx - 1, j, k]);
    if ahead < 0.0 {
        return Some(sim.domain.transform.origin[0] + nx as f64 * h);
    }
    for i in (0..nx - 1).rev() {
        let here = phi(sim, [i, j, k]);
        if here < 0.0 && ahead >= 0.0 {
            let x = sim.domain.transform.voxel_center([i, j, k])[0];
            return Some(x + h * here / (here - ahead));
        }
        ahead = here;
    }
    None
}

/// The mean over the domain's z cells of `f(k)`, skipping `None`s; `None` if all are.
pub fn mean_over_z(sim: &Simulation, f: impl Fn(i32) -> Option<f64>) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0);
    for k in 0..sim.domain.cells[2] {
        if let Some(v) = f(k) {
            sum += v;
            n += 1;
        }
    }
    (n > 0).then(|| sum / n as f64)
}
