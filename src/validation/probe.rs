//! Reading the liquid's surface off the level set along grid lines, the way an experiment reads a
//! water line off a ruler: crossings of φ = 0 between neighbouring cell centres, interpolated
//! linearly. These run after a step, a few hundred voxel lookups each, never inside the solver.

use crate::sim::Simulation;

fn phi(sim: &Simulation, c: [i32; 3]) -> f64 {
    sim.grid.phi.get(&sim.grid.topology, c) as f64
}

/// World coordinate along `axis` of the last liquid-to-air crossing on the line of cells through
/// `cell` (its `axis` component ignored), scanning from the domain's far end: the end itself when
/// the line's last cell is liquid, `None` when the line holds no surface.
fn last_crossing(sim: &Simulation, mut cell: [i32; 3], axis: usize) -> Option<f64> {
    let h = sim.domain.h();
    let n = sim.domain.cells[axis];
    cell[axis] = n - 1;
    let mut ahead = phi(sim, cell);
    if ahead < 0.0 {
        return Some(sim.domain.transform.origin[axis] + n as f64 * h);
    }
    for i in (0..n - 1).rev() {
        cell[axis] = i;
        let here = phi(sim, cell);
        if here < 0.0 && ahead >= 0.0 {
            let x = sim.domain.transform.voxel_center(cell)[axis];
            return Some(x + h * here / (here - ahead));
        }
        ahead = here;
    }
    None
}

/// World y of the highest liquid-to-air crossing in the column of cells (i, ·, k).
pub fn surface_height(sim: &Simulation, i: i32, k: i32) -> Option<f64> {
    last_crossing(sim, [i, 0, k], 1)
}

/// World x of the farthest liquid-to-air crossing along the row of cells (·, j, k).
pub fn front_position(sim: &Simulation, j: i32, k: i32) -> Option<f64> {
    last_crossing(sim, [0, j, k], 0)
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
