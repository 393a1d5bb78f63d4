//! A pool at rest must stay at rest: the projection balances gravity exactly (ghost-fluid free
//! surface at a fractional height), and reinitialisation must not move the surface.

mod common;

use common::*;
use exnb::sim::Simulation;

#[test]
fn a_pool_at_rest_stays_at_rest_for_two_seconds() {
    let mut sim =
        Simulation::new(repo_scene("still_pool.toml", &["solver.method=levelset"])).unwrap();
    let v0 = sim.initial_volume;
    // 0.5 × 0.1 × 0.5 m of water; the surface sits 0.4 cells above a cell centre.
    assert!((v0 - 0.025).abs() < 1e-6, "initial volume {v0}");
    let stats = run_until(&mut sim, 2.0);
    assert!(stats.len() >= 200);
    let worst = stats.iter().map(|s| s.max_speed).fold(0.0, f64::max);
    assert!(worst < 1e-3, "spurious speed {worst} m/s");
    let drift = stats
        .iter()
        .map(|s| (s.liquid_volume / v0 - 1.0).abs())
        .fold(0.0, f64::max);
    assert!(drift < 1e-3, "volume drift {:.3e}", drift);
    assert!(stats.iter().all(|s| s.cg_converged));
}
