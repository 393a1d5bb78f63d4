//! `stats.jsonl`: one JSON object per time step, each line written whole and flushed, so the file is
//! valid JSON Lines at every moment of a run.

use serde::Serialize;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::Path;

/// An open statistics log.
pub struct StatsLog {
    file: File,
}

impl StatsLog {
    /// Starts a new log (truncating an old one), or appends to it when `append`.
    pub fn open(path: &Path, append: bool) -> std::io::Result<StatsLog> {
        let file = if append {
            OpenOptions::new().create(true).append(true).open(path)?
        } else {
            File::create(path)?
        };
        Ok(StatsLog { file })
    }

    /// Appends one record (a step's statistics).
    pub fn write(&mut self, s: &impl Serialize) -> std::io::Result<()> {
        let mut line = serde_json::to_vec(s).map_err(std::io::Error::other)?;
        line.push(b'\n');
        self.file.write_all(&line)?;
        self.file.flush()
    }
}
