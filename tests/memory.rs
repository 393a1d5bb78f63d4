//! `memory_bytes` in the statistics is the step's high-water mark: the heap, counted by exnb's
//! allocator installed in this test program, never holds much more or much less than it says
//! during a step. One test function, so no other test allocates while it measures.

mod common;

use common::*;
use exnb::heap;
use exnb::sim::Simulation;

#[global_allocator]
static HEAP: heap::Counting = heap::Counting;

/// The heap's high-water mark within each step (above what was live before the simulation was
/// built) over the step's reported `memory_bytes`, for the dam break at 128 cells.
fn peak_over_reported(method: &str) -> Vec<f64> {
    let base = heap::live_bytes();
    let scene = repo_scene("dam_break.toml", &[&format!("solver.method={method}")]);
    let mut sim = Simulation::new(scene).unwrap();
    let mut ratios = Vec::new();
    for _ in 0..4 {
        let dt = sim.choose_dt();
        heap::reset_peak();
        let s = sim.step(dt);
        let measured = heap::peak_bytes().saturating_sub(base) as f64;
        ratios.push(measured / s.memory_bytes as f64);
    }
    ratios
}

#[test]
fn reported_memory_is_the_step_high_water_mark() {
    // The grid methods: the projection's working set is the step's largest transient.
    for method in ["levelset", "nbflip", "exnb"] {
        let r = peak_over_reported(method);
        assert!(
            r.iter().all(|&x| (0.9..=1.1).contains(&x)),
            "{method}: heap peak / memory_bytes per step {r:?}"
        );
    }
    // Full-domain FLIP also moves half a million particles through migration buffers that the
    // figure does not count (about 25 B a particle, more the more of them change tiles in a
    // step): bounded, not matched (measured 1.29–1.33).
    let r = peak_over_reported("flip");
    assert!(
        r.iter().all(|&x| (0.9..=1.4).contains(&x)),
        "flip: heap peak / memory_bytes per step {r:?}"
    );
}
