//! Input and output at the edge of the program: atomic file writes and the statistics log.

mod atomic;
pub mod ply;
mod stats_log;
pub mod vdb;

pub use atomic::write_atomic;
pub use stats_log::StatsLog;
