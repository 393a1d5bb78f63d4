//! The paper's dam break with cylinders at its default resolution stays finite and sane for two
//! simulated seconds.

mod common;

use common::*;
use exnb::sim::Simulation;

#[test]
fn dam_break_runs_two_seconds_without_nan_or_inf() {
    let mut sim =
        Simulation::new(repo_scene("dam_break.toml", &["solver.method=levelset"])).unwrap();
    assert_eq!(sim.domain.cells, [128, 64, 32]);
    let v0 = sim.initial_volume;
    // Column 0.202 × 0.302 × 0.25 plus the pool over the rest of the floor (0.798 × 0.095 × 0.25),
    // less the cylinders' feet.
    let expect = 0.202 * 0.302 * 0.25 + 0.798 * 0.095 * 0.25;
    assert!(
        (v0 / expect - 1.0).abs() < 0.01,
        "initial volume {v0} vs {expect}"
    );
    let stats = run_until(&mut sim, 2.0);
    assert!(all_finite(&sim), "a field went non-finite");
    for s in &stats {
        assert!(s.kinetic_energy.is_finite() && s.liquid_volume.is_finite());
        assert!(
            s.max_speed < 10.0,
            "speed {} at t = {}",
            s.max_speed,
            s.time
        );
        // The level set's volume on the paper's dam break at its default resolution, with the
        // controller on (the default): within 3 % like every method (tests/validation.rs).
        let err = s.liquid_volume / v0 - 1.0;
        assert!(err.abs() < 0.03, "volume error {err:+.4} at t = {}", s.time);
    }
    // The surge reached the far wall region: something moved fast at some point.
    assert!(stats.iter().any(|s| s.max_speed > 1.5));
}
