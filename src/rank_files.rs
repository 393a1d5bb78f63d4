//! Rank files (`output.rank_files`): a distributed run's frames and checkpoints written as one
//! part per rank plus a manifest ([`crate::io::parts`]), so that no rank holds a whole frame or
//! checkpoint; [`join`] makes the single files a DCC loads, with the bytes one process writes.
//!
//! Per-rank parts were chosen over one shared file written at computed offsets: an OpenVDB file
//! stores the whole tree's topology before the leaf buffers, in tree order, so each rank's leaves
//! interleave with every other's and one file would need every leaf's size on every rank first;
//! concurrent writers into one file are also unsafe on NFS. Part files joined afterwards are what
//! distributed simulations in DCCs do (Houdini's per-slice outputs), and OpenVDB has no parallel
//! writer to target.

use crate::io::parts::{self, Manifest, PartEntry};
use crate::io::vdb;
use crate::sim::Simulation;
use std::path::{Path, PathBuf};

/// The stem of a run's checkpoint parts.
pub const CHECKPOINT_STEM: &str = "checkpoint";

/// The name of a run's whole-file checkpoint in its output directory.
pub const CHECKPOINT_FILE: &str = "checkpoint.bin";

/// Writes this rank's part of the current frame's OpenVDB file and, on rank 0 once every part
/// is written, its manifest; returns the bytes this rank wrote. The grids are built, encoded and
/// streamed to the part one at a time. Collective.
pub fn write_frame(sim: &Simulation, out: &Path) -> std::io::Result<u64> {
    let o = &sim.scene.output;
    let number = crate::output::file_number(sim);
    let stem = crate::output::frame_stem(&sim.scene.name, number);
    let mut bare = Vec::new();
    let fill = |w: &mut dyn std::io::Write| {
        for name in crate::output::GRID_NAMES {
            if let Some(g) = crate::output::frame_grid(sim, name) {
                vdb::write_share(std::slice::from_ref(&g), o.compression, o.half, w)?;
                bare.push(vdb::bare(&g));
            }
        }
        Ok(())
    };
    let entry = parts::write_part(out, &stem, sim.steps, sim.halo().rank(), fill)?;
    let seed = crate::output::uuid_seed(sim);
    let described = vdb::described(&bare, o.compression, o.half, seed);
    complete_set(sim, out, &stem, entry, &vdb::encode_described(&described))
}

/// Writes this rank's part of the current frame's particle files (`output.particles`,
/// `output.spray`) and, on rank 0 once every part is written, their manifests; returns the bytes
/// this rank wrote. Collective.
pub fn write_particles(sim: &Simulation, out: &Path) -> std::io::Result<u64> {
    let o = &sim.scene.output;
    let (name, number) = (&sim.scene.name, crate::output::file_number(sim));
    let mut bytes = 0;
    for (on, liquid, path) in [
        (
            o.particles,
            true,
            crate::output::particles_path(out, name, number),
        ),
        (o.spray, false, crate::output::spray_path(out, name, number)),
    ] {
        if !on || sim.particles.is_none() {
            continue;
        }
        let stem = path.file_name().unwrap().to_string_lossy().into_owned();
        let mine = crate::output::particle_share(sim, liquid);
        let fill = |w: &mut dyn std::io::Write| w.write_all(&mine);
        let entry = parts::write_part(out, &stem, sim.steps, sim.halo().rank(), fill)?;
        let description = crate::output::particle_description(sim);
        bytes += complete_set(sim, out, &stem, entry, &description)?;
    }
    Ok(bytes)
}

/// Writes this rank's part of the checkpoint and, on rank 0 once every part is written, its
/// manifest (and removes a whole-file checkpoint it replaces); returns the bytes this rank
/// wrote. The records are streamed to the part a tile at a time. Collective.
pub fn write_checkpoint(sim: &Simulation, out: &Path, whole: &Path) -> std::io::Result<u64> {
    use crate::sim::checkpoint::parts as ckpt;
    let fill = |w: &mut dyn std::io::Write| ckpt::write_share(sim, w);
    let entry = parts::write_part(out, CHECKPOINT_STEM, sim.steps, sim.halo().rank(), fill)?;
    let n = complete_set(sim, out, CHECKPOINT_STEM, entry, &ckpt::head(sim))?;
    if sim.halo().rank().0 == 0 && whole.exists() {
        std::fs::remove_file(whole)?;
    }
    Ok(n)
}

/// Removes a checkpoint written as parts (after a whole-file checkpoint replaced it).
pub fn remove_checkpoint_parts(out: &Path) -> std::io::Result<()> {
    let manifest = parts::manifest_path(out, CHECKPOINT_STEM);
    if manifest.exists() {
        std::fs::remove_file(&manifest)?;
        parts::remove_unnamed(out, CHECKPOINT_STEM, None);
    }
    Ok(())
}

/// Rank 0's manifest over every rank's `entry` for its part of `stem` (gathered: a rank's entry
/// arrives only once its part is on disk); returns the bytes this rank wrote.
fn complete_set(
    sim: &Simulation,
    out: &Path,
    stem: &str,
    entry: PartEntry,
    header: &[u8],
) -> std::io::Result<u64> {
    let Some(entries) = sim.gather_to_root(&entry.to_bytes()) else {
        return Ok(entry.len);
    };
    let manifest = Manifest {
        generation: sim.steps,
        parts: entries
            .iter()
            .map(|e| PartEntry::from_bytes(e).expect("a rank's 12-byte entry"))
            .collect(),
        header: header.to_vec(),
    };
    parts::write_manifest(out, stem, &manifest)?;
    Ok(entry.len + header.len() as u64)
}

/// What [`join`] wrote.
#[derive(Debug, serde::Serialize)]
pub struct Joined {
    /// The files written, in order.
    pub files: Vec<PathBuf>,
    /// Their total size in bytes.
    pub bytes: u64,
}

/// Joins every set of parts in `out` (frames, particle files and the checkpoint) into its single
/// file beside them (atomically): `out/STEM` for a frame's file, `out/checkpoint.bin` for the
/// checkpoint. With
/// `remove`, each set's parts and manifest are deleted once its file is written.
pub fn join(out: &Path, remove: bool) -> Result<Joined, String> {
    let stems = parts::manifests(out);
    if stems.is_empty() {
        return Err(format!(
            "{}: no manifests to join (a run with output.rank_files = true over several MPI ranks \
             writes them); give the run's output directory",
            parts::parts_dir(out).display()
        ));
    }
    let mut joined = Joined {
        files: Vec::new(),
        bytes: 0,
    };
    for stem in stems {
        let (path, bytes) = join_one(out, &stem)?;
        crate::io::write_atomic(&path, &bytes)
            .map_err(|e| format!("{}: cannot write the joined file ({e})", path.display()))?;
        if remove {
            std::fs::remove_file(parts::manifest_path(out, &stem))
                .map_err(|e| format!("{}: cannot remove ({e})", stem))?;
            parts::remove_unnamed(out, &stem, None);
        }
        joined.bytes += bytes.len() as u64;
        joined.files.push(path);
    }
    Ok(joined)
}

/// The file the parts of `stem` make, and where it goes.
fn join_one(out: &Path, stem: &str) -> Result<(PathBuf, Vec<u8>), String> {
    let m = parts::read_manifest(out, stem)?;
    let shares = (0..m.parts.len())
        .map(|r| parts::read_part(out, stem, &m, r))
        .collect::<Result<Vec<_>, _>>()?;
    let bad = |e: String| {
        format!(
            "{}: the parts do not join ({e}); write them again (rerun the frame, or resume from \
             an earlier checkpoint)",
            parts::manifest_path(out, stem).display()
        )
    };
    if stem == CHECKPOINT_STEM {
        let bytes = crate::sim::checkpoint::parts::assemble(&m.header, &shares)
            .map_err(|e| bad(e.to_string()))?;
        Ok((out.join(CHECKPOINT_FILE), bytes))
    } else if stem.ends_with(".ply") {
        let liquid = stem.ends_with(".particles.ply");
        let bytes = crate::output::assemble_particles(&m.header, &shares, liquid)
            .map_err(|e| bad(e.to_string()))?;
        Ok((out.join(stem), bytes))
    } else {
        let d = vdb::decode_described(&m.header).map_err(|e| bad(e.to_string()))?;
        let bytes = vdb::assemble(d, &shares).map_err(|e| bad(e.to_string()))?;
        Ok((out.join(stem), bytes))
    }
}

/// A checkpoint as a resume reads it.
pub enum Stored {
    /// A whole checkpoint file's bytes (read, or joined from parts in memory).
    Whole(Vec<u8>),
    /// This rank's own part and the head it goes with (parts written by as many ranks).
    Own {
        /// The parts' shared head (the manifest's).
        head: Vec<u8>,
        /// This rank's part.
        mine: Vec<u8>,
    },
}

/// Whether `out` holds a checkpoint as parts that a resume should read: when the run writes
/// rank files, or when no whole-file checkpoint is there.
pub fn resumes_from_parts(out: &Path, rank_files: bool) -> bool {
    parts::manifest_path(out, CHECKPOINT_STEM).exists()
        && (rank_files || !out.join(CHECKPOINT_FILE).exists())
}

/// The checkpoint parts in `out`, for rank `rank` of `ranks`: its own part where as many ranks
/// wrote them, else every part joined in memory.
pub fn read_checkpoint_parts(out: &Path, (rank, ranks): (usize, usize)) -> Result<Stored, String> {
    let m = parts::read_manifest(out, CHECKPOINT_STEM)?;
    if ranks > 1 && m.parts.len() == ranks {
        let mine = parts::read_part(out, CHECKPOINT_STEM, &m, rank)?;
        return Ok(Stored::Own {
            head: m.header,
            mine,
        });
    }
    Ok(Stored::Whole(join_one(out, CHECKPOINT_STEM)?.1))
}
