//! Files appear whole or not at all: written to a temporary name beside the target, synced, then
//! renamed over it.

use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = temporary_path(path);
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path).inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })
}

/// What marks a temporary file as exnb's own: `.NAME.exnb-PID.tmp`.
const TAG: &str = "exnb-";

/// Where `path` is written before it is renamed into place: `.NAME.exnb-PID.tmp` beside it
/// (what [`remove_stale_temporaries`] recognises).
pub fn temporary_path(path: &Path) -> std::path::PathBuf {
    let dir = path.parent().unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    dir.join(format!(".{name}.{TAG}{}.tmp", std::process::id()))
}

/// Removes the temporary files that a killed run's [`write_atomic`] left in `dir`
/// (`.NAME.exnb-PID.tmp` of a process that is no longer running, and nothing else: a file of
/// another program's that only looks like a temporary is left alone); returns how many.
pub fn remove_stale_temporaries(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let own = std::process::id();
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let pid = name
            .strip_prefix('.')
            .and_then(|n| n.strip_suffix(".tmp"))
            .and_then(|n| n.rsplit_once('.'))
            .and_then(|(_, tagged)| tagged.strip_prefix(TAG))
            .and_then(|pid| pid.parse::<u32>().ok());
        let Some(pid) = pid else { continue };
        let running = pid == own || Path::new(&format!("/proc/{pid}")).exists();
        if !running && std::fs::remove_file(e.path()).is_ok() {
            removed += 1;
        }
    }
    removed
}

/// Reads `path` whole, if it is a regular file of at most `limit` bytes: a FIFO, a device such as
/// `/dev/zero` or a directory is refused instead of blocking or reading without end, and the read
/// stops at the size the file had when it was opened (plus one byte, to see that it grew).
pub fn read_regular(path: &Path, limit: u64) -> std::io::Result<Vec<u8>> {
    use std::io::{Error, ErrorKind, Read};
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        let what = if meta.is_dir() {
            "a directory"
        } else {
            "not a regular file (a pipe, socket or device)"
        };
        return Err(Error::new(ErrorKind::InvalidInput, format!("it is {what}")));
    }
    if meta.len() > limit {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!("it is {} bytes, more than the {limit} allowed", meta.len()),
        ));
    }
    let f = std::fs::File::open(path)?;
    let mut data = Vec::with_capacity(meta.len() as usize);
    f.take(meta.len() + 1).read_to_end(&mut data)?;
    if data.len() as u64 > meta.len() {
        return Err(Error::new(
            ErrorKind::InvalidData,
            "it grew while it was read (another program is writing it)",
        ));
    }
    Ok(data)
}

/// An output directory's lock: one run writes into a directory at a time. The lock file holds
/// the holder's process id and host, so a refused run can name it; the lock itself is the
/// operating system's (`flock`), released when the holder exits however it ends.
pub struct DirectoryLock {
    _file: std::fs::File,
}

impl DirectoryLock {
    /// The lock file's name in the directory.
    pub const NAME: &'static str = ".exnb.lock";

    /// Takes the lock of `dir` (which must exist), or says who holds it.
    pub fn take(dir: &Path) -> Result<DirectoryLock, String> {
        use std::io::{Read, Seek};
        let path = dir.join(Self::NAME);
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| format!("cannot open the lock file {}: {e}", path.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                let holder = if holder.is_empty() {
                    "another process".to_string()
                } else {
                    holder.to_string()
                };
                return Err(format!(
                    "another exnb run ({holder}) is writing to {}; wait for it to end or give this run another --out",
                    dir.display()
                ));
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(format!("cannot lock {}: {e}", path.display()));
            }
        }
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
        let me = format!("pid {} on {}", std::process::id(), host.trim());
        let _ = file.set_len(0);
        let _ = file.rewind();
        let _ = file.write_all(me.as_bytes());
        let _ = file.sync_all();
        Ok(DirectoryLock { _file: file })
    }
}
