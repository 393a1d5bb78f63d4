//! Benchmarks that write JSON: speed and memory are measured here, never asserted in tests.
//! Each compares ratios within one run, so a noisy shared machine still gives meaningful figures.

pub mod grid;
pub mod memory;
pub mod pressure;
pub mod scale;

use std::time::Instant;

/// Why a benchmark case gives no figures.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// The case's name is not one the benchmark knows.
    #[error("unknown case `{0}`")]
    UnknownCase(String),
    /// Its scene is not valid.
    #[error("{0}")]
    Scene(#[from] crate::scene::SceneError),
    /// Its scene does not build.
    #[error("{0}")]
    Build(#[from] crate::sim::BuildError),
    /// The run stopped part-way.
    #[error("{0}")]
    Step(#[from] crate::sim::StepError),
    /// A case run in a child process failed.
    #[error("{case}: {message}")]
    Child {
        /// The case.
        case: String,
        /// What the child said, or why it could not be run.
        message: String,
    },
}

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
