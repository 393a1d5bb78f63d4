//! Input and output at the edge of the program: atomic file writes, the statistics log, the
//! binary formats (OpenVDB, PLY) and the byte cursor their readers share.

mod atomic;
pub mod bytes;
mod error;
pub mod parts;
pub mod ply;
mod stats_log;
pub mod vdb;

pub use atomic::{
    read_regular, remove_stale_temporaries, temporary_path, write_atomic, DirectoryLock,
};
pub use error::FormatError;
pub(crate) use error::{corrupt, unsupported};
pub use stats_log::StatsLog;
