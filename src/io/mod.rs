//! Input and output at the edge of the program: atomic file writes, the statistics log, the
//! binary formats (OpenVDB, PLY) and the byte cursor their readers share.

mod atomic;
pub mod bytes;
pub mod ply;
mod stats_log;
pub mod vdb;

pub use atomic::{remove_stale_temporaries, write_atomic};
pub use stats_log::StatsLog;
