//! Reading a level set from an OpenVDB file (through vdb-rs), as initial liquid or an obstacle.
//!
//! vdb-rs trusts its input: a corrupt length can make it panic or ask for absurd allocations. So
//! the header and every grid descriptor are checked here first (lengths and offsets within the
//! file), and the parse itself runs under `catch_unwind`; every failure becomes a message naming
//! the file and the grid.

use crate::shapes::SampledSdf;
use std::path::Path;

/// Little-endian cursor over the file's bytes with bounds checks.
struct Bytes<'a> {
    data: &'a [u8],
    at: usize,
}

impl Bytes<'_> {
    fn take(&mut self, n: usize, what: &str) -> Result<&[u8], String> {
        if self.data.len().saturating_sub(self.at) < n {
            return Err(format!("truncated at byte {} (reading {what})", self.at));
        }
        self.at += n;
        Ok(&self.data[self.at - n..self.at])
    }
    fn u32(&mut self, what: &str) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4, what)?.try_into().unwrap()))
    }
    fn i64(&mut self, what: &str) -> Result<i64, String> {
        Ok(i64::from_le_bytes(self.take(8, what)?.try_into().unwrap()))
    }
    fn string(&mut self, what: &str) -> Result<String, String> {
        let n = self.u32(what)? as usize;
        Ok(String::from_utf8_lossy(self.take(n, what)?).into_owned())
    }
}

/// Checks the header and the grid descriptors; returns the grid names and types.
fn validate(data: &[u8]) -> Result<Vec<(String, String)>, String> {
    let mut b = Bytes { data, at: 0 };
    if b.i64("the magic number")? != 0x5644_4220 {
        return Err("not an OpenVDB file (wrong magic number)".into());
    }
    let version = b.u32("the file version")?;
    if !(222..=225).contains(&version) {
        return Err(format!(
            "file format version {version} is not supported (222 to 225 are)"
        ));
    }
    b.take(8, "the library version")?;
    if b.take(1, "the offsets flag")?[0] != 1 {
        return Err("the file has no grid offsets (not seekable)".into());
    }
    b.take(36, "the UUID")?;
    let metas = b.u32("the file metadata count")?;
    for _ in 0..metas {
        b.string("a metadata name")?;
        b.string("a metadata type")?;
        let n = b.u32("a metadata size")? as usize;
        b.take(n, "a metadata value")?;
    }
    let count = b.u32("the grid count")?;
    let mut grids = Vec::new();
    for g in 0..count {
        let name = b.string("a grid name")?;
        let ty = b.string("a grid type")?;
        b.string("an instance parent")?;
        let grid_pos = b.i64("grid_pos")?;
        let block_pos = b.i64("block_pos")?;
        let end_pos = b.i64("end_pos")?;
        let len = data.len() as i64;
        if !(grid_pos == b.at as i64
            && grid_pos <= block_pos
            && block_pos <= end_pos
            && end_pos <= len)
        {
            return Err(format!(
                "grid {g} (`{name}`) has offsets {grid_pos}/{block_pos}/{end_pos} outside the file's {len} bytes (truncated or corrupt)"
            ));
        }
        if grids.iter().any(|(n, _): &(String, String)| *n == name) {
            return Err(format!("two grids are named `{name}`"));
        }
        grids.push((name, ty));
        b.at = end_pos as usize;
    }
    Ok(grids)
}

thread_local! {
    static QUIET: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f`, catching a panic without printing it. The process-wide panic hook is wrapped once
/// so that only panics on a thread inside `quietly` are silenced (tests and other threads keep
/// their messages).
fn quietly<R>(f: impl FnOnce() -> R + std::panic::UnwindSafe) -> std::thread::Result<R> {
    static WRAP: std::sync::Once = std::sync::Once::new();
    WRAP.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !QUIET.with(|q| q.get()) {
                previous(info);
            }
        }));
    });
    QUIET.with(|q| q.set(true));
    let r = std::panic::catch_unwind(f);
    QUIET.with(|q| q.set(false));
    r
}

/// The float level set `grid` of the file at `path` (or its only float grid, or `surface`).
pub fn read_level_set(path: &Path, grid: Option<&str>) -> Result<SampledSdf, String> {
    let file = path.display();
    let data = std::fs::read(path).map_err(|e| format!("cannot read {file}: {e}"))?;
    let grids = validate(&data).map_err(|e| format!("{file}: {e}"))?;
    let floats: Vec<&String> = grids
        .iter()
        .filter(|(_, t)| t.starts_with("Tree_float_5_4_3"))
        .map(|(n, _)| n)
        .collect();
    let names = || {
        grids
            .iter()
            .map(|(n, t)| format!("`{n}` ({t})"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let name = match grid {
        Some(g) => {
            if !floats.iter().any(|n| *n == g) {
                return Err(format!(
                    "{file}: no float grid named `{g}`; the file has {}",
                    names()
                ));
            }
            g.to_string()
        }
        None if floats.len() == 1 => floats[0].clone(),
        None if floats.iter().any(|n| *n == "surface") => "surface".into(),
        None => {
            return Err(format!(
                "{file}: say which grid to use with `grid = \"…\"`; the file has {}",
                names()
            ))
        }
    };
    // A reader panic is caught and reported as corruption; its default message is not printed.
    let parsed = quietly(|| -> Result<_, String> {
        let mut r =
            vdb_rs::VdbReader::new(std::io::Cursor::new(&data)).map_err(|e| format!("{e:?}"))?;
        let g = r.read_grid::<f32>(&name).map_err(|e| format!("{e:?}"))?;
        let (scale, translation) = match g.transform {
            vdb_rs::Map::UniformScaleMap { voxel_size, .. } => (voxel_size, [0.0; 3]),
            vdb_rs::Map::ScaleTranslateMap {
                voxel_size,
                translation,
                ..
            } => (voxel_size, [translation.x, translation.y, translation.z]),
        };
        let mut voxels = Vec::new();
        for (p, v, level) in g.iter() {
            let c = [p.x as i32, p.y as i32, p.z as i32];
            match level {
                vdb_rs::VdbLevel::Voxel => voxels.push((c, v)),
                vdb_rs::VdbLevel::Node3 => {
                    for n in 0..512 {
                        voxels.push(([c[0] + (n >> 6), c[1] + ((n >> 3) & 7), c[2] + (n & 7)], v));
                    }
                }
                vdb_rs::VdbLevel::Node4 => {
                    return Err("active 128³ tiles are not a narrow-band level set".into())
                }
            }
        }
        Ok((scale, translation, voxels))
    });
    let (scale, translation, voxels) = match parsed {
        Ok(Ok(x)) => x,
        Ok(Err(e)) => return Err(format!("{file}: grid `{name}` cannot be read: {e}")),
        Err(_) => {
            return Err(format!(
                "{file}: grid `{name}` is corrupt (the reader gave up)"
            ))
        }
    };
    if (scale.x - scale.y).abs() > 1e-9 * scale.x || (scale.x - scale.z).abs() > 1e-9 * scale.x {
        return Err(format!(
            "{file}: grid `{name}` has non-uniform voxels {scale:?}; a level set needs cubes"
        ));
    }
    if voxels.is_empty() {
        return Err(format!("{file}: grid `{name}` has no active voxels"));
    }
    if !voxels.iter().any(|v| v.1 < 0.0) || !voxels.iter().any(|v| v.1 > 0.0) {
        return Err(format!(
            "{file}: grid `{name}` is not a level set (its values do not change sign)"
        ));
    }
    Ok(SampledSdf::from_voxels(
        format!("{file}:{name}"),
        scale.x,
        translation,
        &voxels,
    ))
}
