//! Benchmarks that write JSON: speed and memory are measured here, never asserted in tests.
//! Each compares ratios within one run, so a noisy shared machine still gives meaningful figures.

pub mod grid;
pub mod memory;
pub mod pressure;

use std::time::Instant;

/// Median wall time in seconds of `runs` calls of `f` (after one warm-up call).
pub fn median_seconds(runs: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..runs.max(1))
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    t[t.len() / 2]
}
