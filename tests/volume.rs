//! Volume conservation of the level-set method through an impact.
//!
//! A block of water dropped onto the floor of a tank spreads into sheets and wall films one or two
//! cells thick, which a level set at 64 cells cannot hold: measured here, the block below loses
//! 8 % over 2 s on its own (semi-Lagrangian φ, the paper's scheme). With the volume controller on
//! (as the authors' framework runs by default) it stays within 3 %.

mod common;

use common::*;
use exnb::sim::Simulation;

const FALLING_BLOCK: &str = r#"
    name = "falling_block"
    [domain]
    max = [1.0, 1.0, 1.0]
    resolution = 64
    ceiling = true
    [time]
    fps = 30.0
    [[liquid]]
    shape = "box"
    min = [0.2, 0.1, 0.2]
    max = [0.8, 0.4, 0.8]
"#;

/// The worst relative volume error over 2 s, and whether the block really hit the floor.
fn worst_volume_error(overrides: &[&str]) -> f64 {
    let mut o = vec!["solver.method=levelset"];
    o.extend_from_slice(overrides);
    let mut sim = Simulation::new(scene(FALLING_BLOCK, &o)).unwrap();
    let v0 = sim.initial_volume;
    assert!((v0 - 0.108).abs() < 1e-3, "initial volume {v0}");
    let stats = run_until(&mut sim, 2.0);
    let fastest = stats.iter().map(|s| s.max_speed).fold(0.0, f64::max);
    assert!(fastest > 1.4, "the block never fell: max speed {fastest}");
    assert!(all_finite(&sim));
    stats
        .iter()
        .map(|s| (s.liquid_volume / v0 - 1.0).abs())
        .fold(0.0, f64::max)
}

#[test]
fn a_falling_block_keeps_its_volume_within_5_percent_with_the_controller() {
    let e = worst_volume_error(&["solver.volume_correction=true"]);
    assert!(e < 0.05, "worst volume error {e:.4}");
}

#[test]
fn without_the_controller_the_level_set_loses_a_bounded_amount() {
    let e = worst_volume_error(&["solver.volume_correction=false"]);
    // Measured 7.9 %; the bound leaves room for platform differences only.
    assert!(e < 0.10, "worst volume error {e:.4}");
}
