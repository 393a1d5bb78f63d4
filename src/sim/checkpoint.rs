//! Checkpoints: the whole state of a simulation after a frame, so that `--resume` continues a
//! killed run and produces the same bytes as an uninterrupted one.
//!
//! Layout: magic `EXNBCKPT`, format version, the scene's identity (a hash of its resolved
//! description without the frame count), the payload's length and CRC-32, then the payload
//! (little-endian: counters, the tile list in slot order, every field's tiles, the particles).

use super::simulation::Simulation;
use crate::grid::{Field, TILE_VOXELS};
use crate::particles::{Bucket, Particles};
use nalgebra::Matrix3;

const MAGIC: &[u8; 8] = b"EXNBCKPT";
const VERSION: u32 = 1;

/// The scene identity a checkpoint must match: its resolved description, frame count excluded
/// (a resumed run may go further).
pub fn scene_identity(sim: &Simulation) -> u64 {
    let text: String = sim
        .scene
        .resolved_toml
        .lines()
        .filter(|l| !l.trim_start().starts_with("frames ="))
        .collect::<Vec<_>>()
        .join("\n");
    text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

struct Out(Vec<u8>);

impl Out {
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f32s(&mut self, v: &[f32]) {
        self.u64(v.len() as u64);
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }
    fn field(&mut self, f: &Field<f32>) {
        for t in f.tiles() {
            for x in t.iter() {
                self.0.extend_from_slice(&x.to_le_bytes());
            }
        }
    }
}

struct In<'a> {
    data: &'a [u8],
    at: usize,
}

impl In<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8], String> {
        if self.data.len().saturating_sub(self.at) < n {
            return Err("the checkpoint is truncated".into());
        }
        self.at += n;
        Ok(&self.data[self.at - n..self.at])
    }
    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }
    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }
    fn f64(&mut self) -> Result<f64, String> {
        Ok(f64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }
    fn f32s(&mut self) -> Result<Vec<f32>, String> {
        let n = self.u64()? as usize;
        let b = self.take(n.checked_mul(4).ok_or("a corrupt length")?)?;
        Ok(b.chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect())
    }
    fn field(&mut self, f: &mut Field<f32>) -> Result<(), String> {
        for t in f.tiles_mut() {
            let b = self.take(TILE_VOXELS * 4)?;
            for (x, c) in t.iter_mut().zip(b.chunks_exact(4)) {
                *x = f32::from_le_bytes(c.try_into().unwrap());
            }
        }
        Ok(())
    }
}

/// The checkpoint of the current state.
pub fn encode(sim: &Simulation) -> Vec<u8> {
    let mut p = Out(Vec::new());
    p.f64(sim.time);
    p.u64(sim.steps);
    p.u32(sim.frame);
    p.f64(sim.initial_volume);
    p.f64(sim.volume_error_integral);
    let g = &sim.grid;
    p.u64(g.topology.len() as u64);
    for c in g.topology.coords() {
        for v in c {
            p.u32(*v as u32);
        }
    }
    p.field(&g.phi);
    for v in &g.vel {
        p.field(v);
    }
    p.field(&g.pressure);
    p.u32(sim.theta.is_some() as u32);
    if let Some(t) = &sim.theta {
        p.field(t);
    }
    p.u32(sim.particles.is_some() as u32);
    if let Some(parts) = &sim.particles {
        for b in &parts.buckets {
            p.f32s(&flat3(&b.pos));
            p.f32s(&flat3(&b.vel));
            p.f32s(
                &b.affine
                    .iter()
                    .flat_map(|m| m.as_slice().to_vec())
                    .collect::<Vec<_>>(),
            );
            p.f32s(&b.heat);
            p.u64(b.cell_start.len() as u64);
            for c in &b.cell_start {
                p.u32(*c);
            }
        }
        let s = &parts.spray;
        p.f32s(&flat3(&s.pos));
        p.f32s(&flat3(&s.vel));
        p.f32s(&s.life);
        p.f32s(&s.heat);
    }
    let payload = p.0;
    let mut out = Vec::with_capacity(payload.len() + 32);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&scene_identity(sim).to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    out.extend_from_slice(&payload);
    out
}

fn flat3(v: &[[f32; 3]]) -> Vec<f32> {
    v.iter().flatten().copied().collect()
}

fn unflat3(v: Vec<f32>) -> Result<Vec<[f32; 3]>, String> {
    if !v.len().is_multiple_of(3) {
        return Err("a corrupt vector length".into());
    }
    Ok(v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

/// Restores `sim` (freshly built from the same scene) to the state in `data`.
pub fn restore(sim: &mut Simulation, data: &[u8]) -> Result<(), String> {
    let mut h = In { data, at: 0 };
    if h.take(8)
        .map_err(|_| "not an exnb checkpoint".to_string())?
        != MAGIC
    {
        return Err("not an exnb checkpoint".into());
    }
    let version = h.u32()?;
    if version != VERSION {
        return Err(format!(
            "checkpoint format {version}, this build reads {VERSION}"
        ));
    }
    if h.u64()? != scene_identity(sim) {
        return Err("the checkpoint is from another scene or other settings".into());
    }
    let len = h.u64()? as usize;
    let crc = h.u32()?;
    let payload = h.take(len)?;
    if crc32fast::hash(payload) != crc {
        return Err("the checkpoint is corrupt (checksum mismatch)".into());
    }
    let mut p = In {
        data: payload,
        at: 0,
    };
    let time = p.f64()?;
    let steps = p.u64()?;
    let frame = p.u32()?;
    let initial_volume = p.f64()?;
    let integral = p.f64()?;
    let n = p.u64()? as usize;
    if n > payload.len() / 12 {
        return Err("a corrupt tile count".into());
    }
    let mut tiles = Vec::with_capacity(n);
    for _ in 0..n {
        tiles.push([p.u32()? as i32, p.u32()? as i32, p.u32()? as i32]);
    }
    let g = &mut sim.grid;
    // Onto the checkpoint's tiles (the fields are overwritten below; solid distances are a
    // function of the tile, evaluated from the obstacles).
    g.set_tiles(tiles, &sim.domain, &sim.solids);
    p.field(&mut g.phi)?;
    for v in &mut g.vel {
        p.field(v)?;
    }
    p.field(&mut g.pressure)?;
    sim.theta = if p.u32()? == 1 {
        let mut t = Field::new(&g.topology, 0.0f32);
        p.field(&mut t)?;
        Some(t)
    } else {
        None
    };
    if p.u32()? == 1 {
        let Some(parts) = &mut sim.particles else {
            return Err("the checkpoint has particles, the scene's method none".into());
        };
        let mut buckets = Vec::with_capacity(g.topology.len());
        for _ in 0..g.topology.len() {
            let pos = unflat3(p.f32s()?)?;
            let vel = unflat3(p.f32s()?)?;
            let aff = p.f32s()?;
            let heat = p.f32s()?;
            let nc = p.u64()? as usize;
            if nc > payload.len() {
                return Err("a corrupt length".into());
            }
            let mut cell_start = Vec::with_capacity(nc);
            for _ in 0..nc {
                cell_start.push(p.u32()?);
            }
            if vel.len() != pos.len() || aff.len() != 9 * pos.len() {
                return Err("inconsistent particle arrays".into());
            }
            let affine = aff
                .chunks_exact(9)
                .map(Matrix3::from_column_slice)
                .collect();
            buckets.push(Bucket {
                pos,
                vel,
                affine,
                heat,
                cell_start,
            });
        }
        parts.buckets = buckets;
        parts.spray.pos = unflat3(p.f32s()?)?;
        parts.spray.vel = unflat3(p.f32s()?)?;
        parts.spray.life = p.f32s()?;
        parts.spray.heat = p.f32s()?;
    } else if let Some(parts) = &mut sim.particles {
        *parts = Particles::new(&g.topology, parts.with_heat, sim.scene.particles.per_cell);
    }
    if p.at != payload.len() {
        return Err("the checkpoint has trailing data".into());
    }
    sim.time = time;
    sim.steps = steps;
    sim.frame = frame;
    sim.initial_volume = initial_volume;
    sim.volume_error_integral = integral;
    Ok(())
}
