//! Rank part files and their manifest: how a distributed run writes a frame or a checkpoint
//! without any rank holding the whole of it.
//!
//! Each rank writes its own part (`parts/STEM.sGEN.nRANKS.rRANK.part`); once every part is written, rank
//! 0 writes the manifest (`parts/STEM.manifest`): the rank count, each part's length and CRC-32,
//! and a header the parts share (the grids' descriptions, a checkpoint's clock). A reader trusts
//! the manifest only: a part written for another generation, cut short or damaged does not match
//! it. Parts carry their generation (the run's step count) in their names, so a new set never
//! overwrites the set the manifest still names, and a run killed while writing leaves the last
//! complete set readable. This module knows nothing of what the payloads hold.

use super::bytes::{ByteReader, ByteWriter};
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

const PART_MAGIC: &[u8; 8] = b"EXNBPART";
const MANIFEST_MAGIC: &[u8; 8] = b"EXNBMANI";
const VERSION: u32 = 1;
/// Bytes of a part file before its payload.
const PART_HEADER: usize = 8 + 4 + 4 + 4 + 8 + 8 + 4;

/// What the manifest records of one part.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PartEntry {
    /// Payload bytes.
    pub len: u64,
    /// CRC-32 of the payload.
    pub crc: u32,
}

/// A complete set of parts: what rank 0 writes once every rank has written its own.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Manifest {
    /// The run's step count when the set was written (in every part's name).
    pub generation: u64,
    /// One entry per rank, in rank order.
    pub parts: Vec<PartEntry>,
    /// What the parts share, as the writer encoded it.
    pub header: Vec<u8>,
}

/// The directory of a run's part files.
pub fn parts_dir(out: &Path) -> PathBuf {
    out.join("parts")
}

/// Path of the manifest of `stem` (e.g. `dam_break.0003.vdb`, `checkpoint`).
pub fn manifest_path(out: &Path, stem: &str) -> PathBuf {
    parts_dir(out).join(format!("{stem}.manifest"))
}

/// Path of rank `rank`'s (of `ranks`) part of `stem` written at `generation`: a set written by
/// another rank count at the same step never overwrites one the manifest names.
pub fn part_path(
    out: &Path,
    stem: &str,
    generation: u64,
    (rank, ranks): (usize, usize),
) -> PathBuf {
    parts_dir(out).join(format!("{stem}.s{generation}.n{ranks}.r{rank:04}.part"))
}

/// Writes this rank's part of `stem` as `fill` streams its payload (atomically: to a temporary
/// beside it, renamed once whole; the directory is made if needed) and returns what the manifest
/// records of it. Streamed, the payload is never held whole.
pub fn write_part(
    out: &Path,
    stem: &str,
    generation: u64,
    (rank, ranks): (usize, usize),
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> std::io::Result<PartEntry> {
    std::fs::create_dir_all(parts_dir(out))?;
    let path = part_path(out, stem, generation, (rank, ranks));
    let tmp = super::temporary_path(&path);
    let written = (|| {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(&[0u8; PART_HEADER])?;
        let mut sink = Summed {
            inner: std::io::BufWriter::with_capacity(1 << 20, file),
            crc: crc32fast::Hasher::new(),
            len: 0,
        };
        fill(&mut sink)?;
        let entry = PartEntry {
            len: sink.len,
            crc: sink.crc.clone().finalize(),
        };
        let mut file = sink.inner.into_inner().map_err(|e| e.into_error())?;
        let mut head = Vec::with_capacity(PART_HEADER);
        head.extend_from_slice(PART_MAGIC);
        head.put(VERSION);
        head.put(rank as u32);
        head.put(ranks as u32);
        head.put(generation);
        head.put(entry.len);
        head.put(entry.crc);
        file.seek(SeekFrom::Start(0))?;
        file.write_all(&head)?;
        file.sync_all()?;
        std::fs::rename(&tmp, &path)?;
        Ok(entry)
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// A writer that counts and checksums what passes through it.
struct Summed<W> {
    inner: W,
    crc: crc32fast::Hasher,
    len: u64,
}

impl<W: Write> Write for Summed<W> {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(b)?;
        self.crc.update(&b[..n]);
        self.len += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl PartEntry {
    /// The entry as the manifest stores it (12 bytes), for gathering to rank 0.
    pub fn to_bytes(self) -> [u8; 12] {
        let mut b = [0u8; 12];
        b[..8].copy_from_slice(&self.len.to_le_bytes());
        b[8..].copy_from_slice(&self.crc.to_le_bytes());
        b
    }

    /// The entry [`PartEntry::to_bytes`] wrote (`None` if `b` is not 12 bytes).
    pub fn from_bytes(b: &[u8]) -> Option<PartEntry> {
        let b: [u8; 12] = b.try_into().ok()?;
        Some(PartEntry {
            len: u64::from_le_bytes(b[..8].try_into().unwrap()),
            crc: u32::from_le_bytes(b[8..].try_into().unwrap()),
        })
    }
}

/// Writes the manifest of `stem` (atomically, after every part it names), then removes the
/// parts of `stem` it does not name: older generations and ranks past its count.
pub fn write_manifest(out: &Path, stem: &str, m: &Manifest) -> std::io::Result<()> {
    let mut b = Vec::new();
    b.extend_from_slice(MANIFEST_MAGIC);
    b.put(VERSION);
    b.put(m.parts.len() as u32);
    b.put(m.generation);
    for p in &m.parts {
        b.put(p.len);
        b.put(p.crc);
    }
    b.put(m.header.len() as u64);
    b.extend_from_slice(&m.header);
    let crc = crc32fast::hash(&b);
    b.put(crc);
    std::fs::create_dir_all(parts_dir(out))?;
    super::write_atomic(&manifest_path(out, stem), &b)?;
    remove_unnamed(out, stem, Some(m));
    Ok(())
}

/// Removes the part files of `stem` that `m` does not name (with `None`, all of them); a file
/// that cannot be removed is left for the next set's writer.
pub fn remove_unnamed(out: &Path, stem: &str, m: Option<&Manifest>) {
    let named: Vec<PathBuf> = m.map_or(Vec::new(), |m| {
        (0..m.parts.len())
            .map(|r| part_path(out, stem, m.generation, (r, m.parts.len())))
            .collect()
    });
    for stale in part_files(out, stem) {
        if !named.contains(&stale) {
            let _ = std::fs::remove_file(stale);
        }
    }
}

/// Every part file of `stem` in the parts directory, of any generation and rank.
fn part_files(out: &Path, stem: &str) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(parts_dir(out)) else {
        return Vec::new();
    };
    let prefix = format!("{stem}.s");
    entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned());
            name.is_some_and(|n| {
                n.strip_prefix(&prefix)
                    .and_then(|rest| rest.strip_suffix(".part"))
                    .and_then(|rest| rest.split_once(".n"))
                    .and_then(|(g, rest)| Some((g, rest.split_once(".r")?)))
                    .is_some_and(|(g, (n, r))| {
                        g.parse::<u64>().is_ok()
                            && n.parse::<u32>().is_ok()
                            && r.parse::<u32>().is_ok()
                    })
            })
        })
        .collect()
}

/// The stems that have a manifest in `out`'s parts directory, sorted.
pub fn manifests(out: &Path) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(parts_dir(out)) else {
        return Vec::new();
    };
    let mut stems: Vec<String> = entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.strip_suffix(".manifest").map(str::to_string)
        })
        .collect();
    stems.sort();
    stems
}

/// Why a set of parts cannot be read: a message naming the file and what to do.
pub type PartError = String;

/// Reads and checks the manifest of `stem`.
pub fn read_manifest(out: &Path, stem: &str) -> Result<Manifest, PartError> {
    let path = manifest_path(out, stem);
    let bytes = super::read_regular(&path, 1 << 40)
        .map_err(|e| format!("{}: cannot read the manifest ({e})", path.display()))?;
    decode_manifest(&bytes).map_err(|why| {
        format!(
            "{}: {why}; the set of parts it describes cannot be used (write it again: rerun \
             the frame, or resume from an earlier checkpoint)",
            path.display()
        )
    })
}

/// What [`write_manifest`] wrote, checked (its checksum, version and lengths).
pub fn decode_manifest(bytes: &[u8]) -> Result<Manifest, String> {
    if bytes.len() < 12 || &bytes[..8] != MANIFEST_MAGIC {
        return Err("not an exnb manifest".into());
    }
    let (body, crc) = bytes.split_at(bytes.len() - 4);
    if crc32fast::hash(body) != u32::from_le_bytes(crc.try_into().unwrap()) {
        return Err("damaged (checksum mismatch)".into());
    }
    let mut r = ByteReader::new(&body[8..]);
    let e = |e: super::FormatError| e.to_string();
    let version = r.u32("the version").map_err(e)?;
    if version != VERSION {
        return Err(format!("format {version}, this build reads {VERSION}"));
    }
    let n = r.count(12, "the part count").map_err(e)?;
    if n == 0 {
        return Err("names no parts".into());
    }
    let generation = r.u64("the generation").map_err(e)?;
    let mut parts = Vec::with_capacity(n);
    for _ in 0..n {
        let len = r.u64("a part's length").map_err(e)?;
        let crc = r.u32("a part's checksum").map_err(e)?;
        parts.push(PartEntry { len, crc });
    }
    let len = r.u64("the header's length").map_err(e)?;
    if len != r.remaining() as u64 {
        return Err("has a header of the wrong length".into());
    }
    let header = r.take(r.remaining(), "the header").map_err(e)?.to_vec();
    Ok(Manifest {
        generation,
        parts,
        header,
    })
}

/// The payload of part `rank` of the set `m` describes, checked against it.
pub fn read_part(out: &Path, stem: &str, m: &Manifest, rank: usize) -> Result<Vec<u8>, PartError> {
    let path = part_path(out, stem, m.generation, (rank, m.parts.len()));
    let fail = |why: String| {
        format!(
            "{}: {why}; the set of parts in {} cannot be used (write it again: rerun the frame, \
             or resume from an earlier checkpoint)",
            path.display(),
            parts_dir(out).display()
        )
    };
    let Some(&entry) = m.parts.get(rank) else {
        return Err(fail(format!(
            "is not among the manifest's {} parts",
            m.parts.len()
        )));
    };
    let mut bytes = super::read_regular(&path, entry.len.saturating_add(PART_HEADER as u64))
        .map_err(|e| fail(format!("cannot read the part ({e})")))?;
    if bytes.len() < PART_HEADER || &bytes[..8] != PART_MAGIC {
        return Err(fail("not an exnb part file".into()));
    }
    let mut r = ByteReader::new(&bytes[8..PART_HEADER]);
    let word = |r: &mut ByteReader| r.u32("").unwrap_or(u32::MAX);
    let (version, at, ranks) = (word(&mut r), word(&mut r), word(&mut r));
    let (generation, len) = (r.u64("").unwrap_or(0), r.u64("").unwrap_or(0));
    let crc = word(&mut r);
    if version != VERSION {
        return Err(fail(format!(
            "format {version}, this build reads {VERSION}"
        )));
    }
    if (at as usize, ranks as usize, generation) != (rank, m.parts.len(), m.generation) {
        return Err(fail(format!(
            "is rank {at} of {ranks} at step {generation}, where the manifest names rank {rank} \
             of {} at step {}",
            m.parts.len(),
            m.generation
        )));
    }
    let payload_len = bytes.len() - PART_HEADER;
    if (len, crc) != (entry.len, entry.crc) || payload_len as u64 != entry.len {
        return Err(fail(format!(
            "holds {payload_len} bytes where the manifest records {} (cut short or replaced)",
            entry.len
        )));
    }
    bytes.drain(..PART_HEADER);
    if crc32fast::hash(&bytes) != entry.crc {
        return Err(fail("damaged (checksum mismatch)".into()));
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("exnb-parts-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    /// A set written part by part reads back whole; a newer generation replaces it and removes
    /// the older parts; a part damaged, cut short or from another generation is refused with its
    /// path named.
    #[test]
    fn parts_round_trip_and_damage_is_refused() {
        let out = scratch("trip");
        let payloads = [b"alpha".to_vec(), Vec::new(), vec![7u8; 1000]];
        let write = |generation: u64| {
            let parts = (0..3)
                .map(|r| {
                    let fill = |w: &mut dyn Write| w.write_all(&payloads[r]);
                    write_part(&out, "f.0001.vdb", generation, (r, 3), fill).unwrap()
                })
                .collect();
            let m = Manifest {
                generation,
                parts,
                header: b"head".to_vec(),
            };
            write_manifest(&out, "f.0001.vdb", &m).unwrap();
            m
        };
        write(5);
        let m = write(9);
        assert!(!part_path(&out, "f.0001.vdb", 5, (0, 3)).exists());
        let read = read_manifest(&out, "f.0001.vdb").unwrap();
        assert_eq!(read, m);
        for (r, p) in payloads.iter().enumerate() {
            assert_eq!(&read_part(&out, "f.0001.vdb", &read, r).unwrap(), p);
        }
        assert_eq!(manifests(&out), vec!["f.0001.vdb".to_string()]);
        // Damage one byte of a payload, then cut another short.
        let p2 = part_path(&out, "f.0001.vdb", 9, (2, 3));
        let mut b = std::fs::read(&p2).unwrap();
        b[PART_HEADER + 10] ^= 1;
        std::fs::write(&p2, &b).unwrap();
        let e = read_part(&out, "f.0001.vdb", &read, 2).unwrap_err();
        assert!(e.contains("checksum") && e.contains(".r0002.part"), "{e}");
        let p0 = part_path(&out, "f.0001.vdb", 9, (0, 3));
        let b = std::fs::read(&p0).unwrap();
        std::fs::write(&p0, &b[..b.len() - 1]).unwrap();
        let e = read_part(&out, "f.0001.vdb", &read, 0).unwrap_err();
        assert!(e.contains("cut short"), "{e}");
        // A damaged manifest.
        let mp = manifest_path(&out, "f.0001.vdb");
        let mut b = std::fs::read(&mp).unwrap();
        b[14] ^= 1;
        std::fs::write(&mp, &b).unwrap();
        let e = read_manifest(&out, "f.0001.vdb").unwrap_err();
        assert!(e.contains("checksum") && e.contains(".manifest"), "{e}");
        let _ = std::fs::remove_dir_all(&out);
    }
}
