//! Level-set transport alone: a sphere carried once around by a rigid rotation. The volume lost in
//! one turn is the numerical diffusion of the advection scheme; it must shrink as the grid is
//! refined. Bounds (measured here: semi-Lagrangian 52 % at 64³, 24 % at 128³; MacCormack 14 % at
//! 32³, 6.2 % at 64³).

mod common;

use common::*;
use exnb::sim::Simulation;

const ROTATION: &str = r#"
    name = "rotation"
    [domain]
    max = [1.0, 1.0, 1.0]
    resolution = 32
    [kinematic]
    flow = "rotation"
    period = 1.0
    [time]
    fps = 10.0
    max_dt = 1.0
    [[liquid]]
    shape = "sphere"
    center = [0.5, 0.75, 0.5]
    radius = 0.15
"#;

/// Fraction of the volume lost over one full turn, and the centroid's distance from its start.
fn one_turn(resolution: u32, scheme: &str) -> f64 {
    let res = format!("domain.resolution={resolution}");
    let sch = format!("solver.levelset_advection=\"{scheme}\"");
    let mut sim =
        Simulation::new(scene(ROTATION, &[&res, &sch, "solver.method=levelset"])).unwrap();
    let v0 = sim.initial_volume;
    let exact = 4.0 / 3.0 * std::f64::consts::PI * 0.15f64.powi(3);
    assert!(
        (v0 / exact - 1.0).abs() < 0.03,
        "initial volume {v0} vs {exact}"
    );
    run_until(&mut sim, 1.0);
    assert!((sim.time - 1.0).abs() < 1e-9);
    1.0 - sim.liquid_volume() / v0
}

#[test]
fn semi_lagrangian_loss_bounded_and_shrinking_with_resolution() {
    let coarse = one_turn(64, "semi-lagrangian");
    let fine = one_turn(128, "semi-lagrangian");
    assert!(coarse > 0.0 && coarse < 0.60, "64³: lost {coarse:.3}");
    assert!(fine < 0.30, "128³: lost {fine:.3}");
    assert!(
        fine < 0.6 * coarse,
        "no convergence: {coarse:.3} then {fine:.3}"
    );
}

#[test]
fn maccormack_loss_bounded_and_shrinking_with_resolution() {
    let coarse = one_turn(32, "maccormack");
    let fine = one_turn(64, "maccormack");
    assert!(coarse < 0.20, "32³: lost {coarse:.3}");
    assert!(fine < 0.10, "64³: lost {fine:.3}");
    assert!(
        fine < 0.6 * coarse,
        "no convergence: {coarse:.3} then {fine:.3}"
    );
}
