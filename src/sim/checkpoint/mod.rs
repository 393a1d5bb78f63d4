//! Checkpoints: the whole state of a simulation after a frame, so that `--resume` continues a
//! killed run and produces the same bytes as an uninterrupted one.
//!
//! Layout: magic `EXNBCKPT`, format version, the scene's identity (a hash of its resolved
//! description without the frame count), the payload's length and CRC-32, then the payload
//! (little-endian: counters, the tile list in slot order, every field's tiles, the particles).

use super::simulation::Simulation;
use crate::grid::{tile_origin, Coord, Field, TILE_VOXELS};
use crate::io::bytes::{ByteReader, ByteWriter};
use crate::io::FormatError;
use crate::particles::{Attributes, Bucket, Particles};
use nalgebra::Matrix3;
use thiserror::Error;

pub mod parts;

const MAGIC: &[u8; 8] = b"EXNBCKPT";

/// The `output` keys that say how a distributed run lays its files out (assembled on rank 0 or
/// as rank files): no byte of the state depends on them, so a resume may change them.
pub const LAYOUT_KEYS: [&str; 2] = ["vdb_parts", "rank_files"];

/// Why a checkpoint cannot be resumed from.
#[derive(Clone, Debug, Error, PartialEq)]
pub enum CheckpointError {
    /// The bytes do not decode.
    #[error("{0}")]
    Format(#[from] FormatError),
    /// The file is not a checkpoint at all.
    #[error("not an exnb checkpoint")]
    NotACheckpoint,
    /// Written by a build with another layout.
    #[error("checkpoint format {found}, this build reads {VERSION}")]
    Version {
        /// The file's format version.
        found: u32,
    },
    /// Written by a run of another scene or other settings.
    #[error("the checkpoint is from another scene or other settings")]
    OtherScene,
    /// The payload is not as long as the header says.
    #[error("the checkpoint holds {stored} bytes of state where its header says {header} (truncated, or data appended)")]
    Length {
        /// Bytes after the header.
        stored: usize,
        /// The length the header records.
        header: u64,
    },
    /// The payload's CRC-32 does not match.
    #[error("the checkpoint is corrupt (checksum mismatch)")]
    Checksum,
    /// The recorded time is neither its frame's end nor inside the next frame.
    #[error("the checkpoint's time {time} s does not belong to its frame {frame} (corrupt)")]
    Time {
        /// The recorded time (s).
        time: f64,
        /// The recorded frame.
        frame: u32,
    },
    /// A tile listed twice or outside the domain.
    #[error("the checkpoint lists tile {tile:?} twice or outside the domain (corrupt)")]
    Tile {
        /// The tile's coordinates.
        tile: [i32; 3],
    },
    /// The checksum holds but the state is impossible (a tile twice, a value not finite …).
    #[error("the checkpoint {0} (corrupt)")]
    Corrupt(&'static str),
}
const VERSION: u32 = 4;

/// The scene identity a checkpoint must match: its resolved description, frame count excluded
/// (a resumed run may go further), and how distributed frames are assembled or written (which
/// changes no byte of the state).
pub fn scene_identity(sim: &Simulation) -> u64 {
    let text: String = sim
        .scene
        .resolved_toml
        .lines()
        .filter(|l| {
            let l = l.trim_start();
            !(l.starts_with("frames =")
                || LAYOUT_KEYS.iter().any(|k| l.starts_with(&format!("{k} ="))))
        })
        .collect::<Vec<_>>()
        .join("\n");
    text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

struct Out(Vec<u8>);

impl Out {
    /// Where the run is and what the volume controller holds: time, steps, frame, the volume it
    /// aims at and its integral (and what sources and drains moved, in scenes with them).
    fn clock(&mut self, sim: &Simulation) {
        self.f64(sim.time);
        self.u64(sim.steps);
        self.u32(sim.frame);
        self.f64(sim.initial_volume);
        self.f64(sim.volume_error_integral);
        if has_flows(sim) {
            self.f64(sim.flowed_volume);
            self.f64(sim.carried_rates.0);
            self.f64(sim.carried_rates.1);
            for &v in &sim.sources_ahead {
                self.f64(v);
            }
        }
        // Which sources and drains acted in the last step.
        let (a, b) = &sim.flows_started;
        for &on in a.iter().chain(b) {
            self.0.put(on as u8);
        }
    }
    fn u32(&mut self, v: u32) {
        self.0.put(v);
    }
    fn u64(&mut self, v: u64) {
        self.0.put(v);
    }
    fn f64(&mut self, v: f64) {
        self.0.put(v);
    }
    fn f32s(&mut self, v: &[f32]) {
        self.u64(v.len() as u64);
        for x in v {
            self.0.put(*x);
        }
    }
    fn u64s(&mut self, v: &[u64]) {
        self.u64(v.len() as u64);
        for x in v {
            self.0.put(*x);
        }
    }
    fn field(&mut self, f: &Field<f32>) {
        for t in f.tiles() {
            for x in t.iter() {
                self.0.put(*x);
            }
        }
    }
}

/// Reads the payload with the shared cursor; every failure is a message about the checkpoint.
struct In<'a>(ByteReader<'a>);

impl In<'_> {
    fn u32(&mut self) -> Result<u32, CheckpointError> {
        Ok(self.0.u32("the checkpoint")?)
    }
    fn u64(&mut self) -> Result<u64, CheckpointError> {
        Ok(self.0.u64("the checkpoint")?)
    }
    fn f64(&mut self) -> Result<f64, CheckpointError> {
        Ok(self.0.f64("the checkpoint")?)
    }
    /// A length-prefixed run of floats, refused unless that many bytes are left.
    fn f32s(&mut self) -> Result<Vec<f32>, CheckpointError> {
        let b = self.run(4)?;
        Ok(b.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }
    /// A length-prefixed run of 64-bit integers, as [`In::f32s`].
    fn u64s(&mut self) -> Result<Vec<u64>, CheckpointError> {
        let b = self.run(8)?;
        Ok(b.chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().unwrap()))
            .collect())
    }
    /// The bytes of a length-prefixed run of `size`-byte values.
    fn run(&mut self, size: usize) -> Result<&[u8], CheckpointError> {
        let n = self.u64()?;
        let bytes = usize::try_from(n)
            .ok()
            .and_then(|n| n.checked_mul(size))
            .filter(|&b| b <= self.0.remaining())
            .ok_or(CheckpointError::Corrupt(
                "has a length that runs past its end",
            ))?;
        Ok(self.0.take(bytes, "the checkpoint")?)
    }
    /// A field stored over the checkpoint's tiles (`slots`: each one's slot in `f`, `None` for
    /// a tile kept elsewhere, whose values are checked and skipped).
    fn field(
        &mut self,
        f: &mut Field<f32>,
        slots: &[Option<usize>],
    ) -> Result<(), CheckpointError> {
        for &s in slots {
            let b = self.0.take(TILE_VOXELS * 4, "the checkpoint's fields")?;
            let values = b
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]));
            match s {
                Some(s) => {
                    for (x, v) in f.tile_mut(s).iter_mut().zip(values) {
                        *x = v;
                    }
                }
                None => {
                    if !values.into_iter().all(|v| v.is_finite()) {
                        return Err(CheckpointError::Corrupt("holds non-finite field values"));
                    }
                }
            }
        }
        Ok(())
    }
}

/// The checkpoint of the current state.
pub fn encode(sim: &Simulation) -> Vec<u8> {
    let mut p = Out(vec![0; HEADER]);
    p.clock(sim);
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
            put_bucket(&mut p, b);
        }
        put_spray(&mut p, &parts.spray);
        p.u64(parts.next_id);
    }
    finish(sim, p.0)
}

fn put_bucket(p: &mut Out, b: &Bucket) {
    p.f32s(&flat3(&b.pos));
    p.f32s(&flat3(&b.vel));
    p.f32s(
        &b.affine
            .iter()
            .flat_map(|m| m.iter().copied())
            .collect::<Vec<_>>(),
    );
    p.f32s(&b.heat);
    p.u64s(&b.id);
    p.u64(b.cell_start.len() as u64);
    for c in &b.cell_start {
        p.u32(*c);
    }
}

fn put_spray(p: &mut Out, s: &crate::particles::Spray) {
    p.f32s(&flat3(&s.pos));
    p.f32s(&flat3(&s.vel));
    p.f32s(&s.life);
    p.f32s(&s.heat);
    p.u64s(&s.id);
}

/// The checkpoint of a distributed run's state on rank 0 (`None` on the others; on one process,
/// [`encode`]), without gathering the state: each rank encodes the field values and particles of
/// the tiles it owns ([`parts::share`]), and rank 0 orders the parts by tile and writes the bytes
/// [`encode`] would write for the whole state (the ranks' sprays merged by key). Collective.
pub fn encode_shared(sim: &Simulation) -> Option<Vec<u8>> {
    if !sim.halo().is_distributed() {
        return Some(encode(sim));
    }
    let parts = sim.gather_to_root(&parts::share(sim))?;
    // Every part is this run's own, just encoded: one that does not decode is a bug.
    Some(parts::assemble(&parts::head(sim), &parts).expect("every rank's checkpoint part decodes"))
}

/// Bytes of a checkpoint's header (see [`with_header`]).
const HEADER: usize = 32;

/// A checkpoint file from `buf`: its first [`HEADER`] bytes are room for the header, the rest
/// the payload (written in place: no second copy of the payload).
fn finish(sim: &Simulation, buf: Vec<u8>) -> Vec<u8> {
    finish_as(scene_identity(sim), buf)
}

/// [`finish`] for a scene of identity `identity` (see [`scene_identity`]).
fn finish_as(identity: u64, mut buf: Vec<u8>) -> Vec<u8> {
    let payload = &buf[HEADER..];
    let mut head = Vec::with_capacity(HEADER);
    head.extend_from_slice(MAGIC);
    head.put(VERSION);
    head.put(identity);
    head.put(payload.len() as u64);
    head.put(crc32fast::hash(payload));
    debug_assert_eq!(head.len(), HEADER);
    buf[..HEADER].copy_from_slice(&head);
    buf
}

/// A checkpoint file around `payload`: magic, version, `sim`'s scene identity, length, checksum.
pub fn with_header(sim: &Simulation, payload: &[u8]) -> Vec<u8> {
    let mut buf = Vec::with_capacity(payload.len() + HEADER);
    buf.resize(HEADER, 0);
    buf.extend_from_slice(payload);
    finish(sim, buf)
}

/// The payload of a checkpoint file (after its 32-byte header), for tools that edit state.
pub fn payload(data: &[u8]) -> Option<&[u8]> {
    data.get(HEADER..)
}

fn flat3(v: &[[f32; 3]]) -> Vec<f32> {
    v.iter().flatten().copied().collect()
}

fn unflat3(v: Vec<f32>) -> Result<Vec<[f32; 3]>, CheckpointError> {
    if !v.len().is_multiple_of(3) {
        return Err(CheckpointError::Corrupt(
            "has a vector length not a multiple of 3",
        ));
    }
    Ok(v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

/// Restores `sim` (freshly built from the same scene) to the state in `data`. The state is
/// checked, not only the checksum: every tile inside the domain and listed once, every value
/// finite, every particle in its own tile, the time consistent with the frame count.
pub fn restore(sim: &mut Simulation, data: &[u8]) -> Result<(), CheckpointError> {
    restore_in(sim, data, None)
}

/// [`restore`] as one rank of a distributed run over `comm`: the checkpoint's tiles are shared
/// out as a fresh run's would be, and this rank decodes only its own tiles and their ghosts (and
/// keeps the spray over its own tiles); the other tiles are checked and skipped, so every rank
/// accepts or refuses the same file. Collective once the file is accepted.
pub fn restore_share(
    sim: &mut Simulation,
    data: &[u8],
    comm: crate::ranks::Counted,
) -> Result<(), CheckpointError> {
    restore_in(sim, data, Some(comm))
}

fn restore_in(
    sim: &mut Simulation,
    data: &[u8],
    comm: Option<crate::ranks::Counted>,
) -> Result<(), CheckpointError> {
    let payload = checked_payload(sim, data)?;
    let mut p = In(ByteReader::new(payload));
    let clock = read_clock(&mut p, sim)?;
    // Moving obstacles' solid is evaluated at the checkpoint's moment.
    sim.solids.time = clock.time;
    let (tiles, slots, share) = read_grid(&mut p, sim, payload.len(), comm)?;
    read_particles(&mut p, sim, &tiles, &slots, share.as_ref())?;
    if p.0.remaining() != 0 {
        return Err(CheckpointError::Corrupt("has trailing data"));
    }
    if let Some(mut d) = share {
        d.plan(&sim.grid.topology);
        sim.dist = Some(d);
    }
    clock.apply(sim);
    Ok(())
}

/// Where a checkpoint's run was: what [`Out::clock`] wrote.
struct Clock {
    time: f64,
    steps: u64,
    frame: u32,
    initial_volume: f64,
    integral: f64,
    flows: FlowState,
}

/// Reads and checks the clock record: the time must lie at its frame's end or inside the next.
fn read_clock(p: &mut In, sim: &Simulation) -> Result<Clock, CheckpointError> {
    let time = p.f64()?;
    let steps = p.u64()?;
    let frame = p.u32()?;
    let initial_volume = p.f64()?;
    let integral = p.f64()?;
    let flows = read_flows(p, sim)?;
    // At the end of its frame count, or inside the next frame (a run stopped by a signal).
    let frame_time = frame as f64 / sim.scene.time.fps;
    let next = (frame as f64 + 1.0) / sim.scene.time.fps;
    let slack = 1e-9 * frame_time.max(1.0);
    if !(time.is_finite() && time >= 0.0 && time >= frame_time - slack && time < next - slack) {
        return Err(CheckpointError::Time { time, frame });
    }
    if !(initial_volume.is_finite()
        && initial_volume >= 0.0
        && integral.is_finite()
        && flows.flowed.is_finite())
    {
        return Err(CheckpointError::Corrupt(
            "has a volume record that is not finite",
        ));
    }
    Ok(Clock {
        time,
        steps,
        frame,
        initial_volume,
        integral,
        flows,
    })
}

impl Clock {
    fn apply(self, sim: &mut Simulation) {
        sim.time = self.time;
        sim.steps = self.steps;
        sim.frame = self.frame;
        sim.initial_volume = self.initial_volume;
        sim.volume_error_integral = self.integral;
        sim.flowed_volume = self.flows.flowed;
        sim.flows_started = self.flows.started;
        sim.carried_rates = self.flows.carried;
        sim.sources_ahead = self.flows.ahead;
    }
}

/// What sources, drains and open faces carry between steps, as the clock record holds it.
struct FlowState {
    flowed: f64,
    carried: (f64, f64),
    ahead: Vec<f64>,
    started: (Vec<bool>, Vec<bool>),
}

/// Reads the flows' part of the clock record ([`Out::clock`]).
fn read_flows(p: &mut In, sim: &Simulation) -> Result<FlowState, CheckpointError> {
    let flowed = if has_flows(sim) { p.f64()? } else { 0.0 };
    let carried = if has_flows(sim) {
        (p.f64()?, p.f64()?)
    } else {
        (0.0, 0.0)
    };
    if !(carried.0.is_finite() && carried.1.is_finite() && carried.0 >= 0.0 && carried.1 >= 0.0) {
        return Err(CheckpointError::Corrupt(
            "has a rate flow that is not a finite volume",
        ));
    }
    let mut ahead = vec![0.0; sim.scene.sources.len()];
    if has_flows(sim) {
        for v in ahead.iter_mut() {
            *v = p.f64()?;
            if !v.is_finite() {
                return Err(CheckpointError::Corrupt(
                    "has a source's volume ahead of its rate that is not finite",
                ));
            }
        }
    }
    let mut started = (
        vec![false; sim.scene.sources.len()],
        vec![false; sim.scene.drains.len()],
    );
    for on in started.0.iter_mut().chain(started.1.iter_mut()) {
        *on = match p.0.take(1, "whether a source or drain acted")?[0] {
            0 => false,
            1 => true,
            _ => {
                return Err(CheckpointError::Corrupt(
                    "has a source or drain flag that is not 0 or 1",
                ))
            }
        };
    }
    Ok(FlowState {
        flowed,
        carried,
        ahead,
        started,
    })
}

/// Whether the scene can move volume in or out (sources, drains, open faces): only then does a
/// checkpoint hold the volume they moved (the scene is part of the checkpoint's identity, so
/// writer and reader agree).
fn has_flows(sim: &Simulation) -> bool {
    !(sim.scene.sources.is_empty() && sim.scene.drains.is_empty()) || sim.domain.any_open()
}

/// The payload of `data` after checking its header (magic, version, scene, length, checksum).
fn checked_payload<'a>(sim: &Simulation, data: &'a [u8]) -> Result<&'a [u8], CheckpointError> {
    let mut h = ByteReader::new(data);
    let not_ours = |_| CheckpointError::NotACheckpoint;
    if h.take(8, "the magic number").map_err(not_ours)? != MAGIC {
        return Err(CheckpointError::NotACheckpoint);
    }
    let version = h.u32("the format version").map_err(not_ours)?;
    if version != VERSION {
        return Err(CheckpointError::Version { found: version });
    }
    if h.u64("the scene identity")? != scene_identity(sim) {
        return Err(CheckpointError::OtherScene);
    }
    let len = h.u64("the payload length")?;
    let crc = h.u32("the checksum")?;
    if len != h.remaining() as u64 {
        return Err(CheckpointError::Length {
            stored: h.remaining(),
            header: len,
        });
    }
    let payload = h.take(h.remaining(), "the payload")?;
    if crc32fast::hash(payload) != crc {
        return Err(CheckpointError::Checksum);
    }
    Ok(payload)
}

/// What [`read_grid`] found: the stored tiles, each one's local slot (`None`: kept by other
/// ranks only) and, in a distributed run, the decomposition (still to be planned).
type GridRead = (
    Vec<Coord>,
    Vec<Option<usize>>,
    Option<crate::ranks::Decomposition>,
);

/// The tiles, their fields and θ, onto `sim`'s grid (with `comm`, this rank's share of them).
fn read_grid(
    p: &mut In,
    sim: &mut Simulation,
    payload_len: usize,
    comm: Option<crate::ranks::Counted>,
) -> Result<GridRead, CheckpointError> {
    let n = p.u64()?;
    // Each tile carries five fields of 512 floats: a count the payload cannot hold is refused
    // before anything is allocated for it.
    let tile_bytes = 12 + 5 * TILE_VOXELS as u64 * 4;
    if n.saturating_mul(tile_bytes) > payload_len as u64 {
        return Err(CheckpointError::Corrupt(
            "has a tile count its payload cannot hold",
        ));
    }
    let mut tiles = Vec::with_capacity(n as usize);
    for _ in 0..n {
        tiles.push([p.u32()? as i32, p.u32()? as i32, p.u32()? as i32]);
    }
    check_tiles(sim, &tiles)?;
    let share = comm.map(|c| super::simulation::decompose(c, tiles.clone(), &sim.scene));
    let g = &mut sim.grid;
    // Onto the checkpoint's tiles, or this rank's share of them (the fields are overwritten
    // below; solid distances are a function of the tile, evaluated from the obstacles).
    let local = match &share {
        Some(d) => d.local_tiles(),
        None => tiles.clone(),
    };
    g.set_tiles(local, &sim.domain, &sim.solids);
    let slots: Vec<Option<usize>> = tiles.iter().map(|&t| g.topology.slot(t)).collect();
    p.field(&mut g.phi, &slots)?;
    for v in &mut g.vel {
        p.field(v, &slots)?;
    }
    p.field(&mut g.pressure, &slots)?;
    sim.theta = if p.u32()? == 1 {
        let mut t = Field::new(&g.topology, 0.0f32);
        p.field(&mut t, &slots)?;
        Some(t)
    } else {
        None
    };
    let finite = |f: &Field<f32>| f.tiles().iter().flatten().all(|v| v.is_finite());
    if !(finite(&g.phi)
        && g.vel.iter().all(finite)
        && finite(&g.pressure)
        && sim.theta.as_ref().is_none_or(finite))
    {
        return Err(CheckpointError::Corrupt("holds non-finite field values"));
    }
    Ok((tiles, slots, share))
}

/// Every tile inside the domain and listed once.
fn check_tiles(sim: &Simulation, tiles: &[Coord]) -> Result<(), CheckpointError> {
    let mut seen = hashbrown::HashSet::with_capacity(tiles.len());
    for &t in tiles {
        if !sim.domain.allows_tile(t) || !seen.insert(t) {
            return Err(CheckpointError::Tile { tile: t });
        }
    }
    Ok(())
}

/// The particles (liquid buckets, one per tile, and the spray), or a fresh empty set.
/// `tiles` and `slots`: the stored tiles and their local slots; with `share`, only the owned
/// tiles' buckets are kept.
fn read_particles(
    p: &mut In,
    sim: &mut Simulation,
    tiles: &[Coord],
    slots: &[Option<usize>],
    share: Option<&crate::ranks::Decomposition>,
) -> Result<(), CheckpointError> {
    let g = &sim.grid;
    if p.u32()? == 1 {
        let Some(parts) = &mut sim.particles else {
            return Err(CheckpointError::Corrupt(
                "has particles where the scene's method has none",
            ));
        };
        let mut buckets = vec![Bucket::default(); g.topology.len()];
        // The partition names each tile's owner (the exchange plan is made after).
        let halo = crate::sim::stages::share(share);
        let me = halo.rank().0;
        for (&s, &t) in slots.iter().zip(tiles) {
            let b = read_bucket(p, parts.attributes())?;
            check_bucket(&b, tile_origin(t))?;
            if let Some(s) = s.filter(|_| halo.owner(t) == me) {
                buckets[s] = b;
            }
        }
        parts.buckets = buckets;
        read_spray(p, parts)?;
        if share.is_some() {
            // Each rank holds the spray over its own tiles.
            let here = parts.spray.held_here(halo);
            parts.spray.retain_indices(|i| here[i]);
        }
    } else if let Some(parts) = &mut sim.particles {
        *parts = Particles::new(
            &g.topology,
            parts.attributes(),
            sim.scene.particles.per_cell,
        );
    }
    Ok(())
}

/// The spray (in file order: its order keys are its places) and the next particle id, after
/// the buckets (which must be in `parts` already: no particle may hold an id past the next one).
fn read_spray(p: &mut In, parts: &mut Particles) -> Result<(), CheckpointError> {
    let s = &mut parts.spray;
    s.pos = unflat3(p.f32s()?)?;
    s.vel = unflat3(p.f32s()?)?;
    s.life = p.f32s()?;
    s.heat = p.f32s()?;
    s.id = p.u64s()?;
    let n = s.pos.len();
    // A file's spray is in the order one process keeps it.
    s.key = (0..n as u64)
        .map(crate::particles::SprayKey::restored)
        .collect();
    parts.next_id = p.u64()?;
    check_spray(parts)
}

/// The spray's arrays agree, its particles are finite, and no particle holds an id past the next
/// one to give.
fn check_spray(parts: &Particles) -> Result<(), CheckpointError> {
    let s = &parts.spray;
    let n = s.pos.len();
    let heat_len = if parts.with_heat { n } else { 0 };
    let id_len = if parts.with_ids { n } else { 0 };
    if s.vel.len() != n || s.life.len() != n || s.heat.len() != heat_len || s.id.len() != id_len {
        return Err(CheckpointError::Corrupt(
            "has inconsistent ballistic particle arrays",
        ));
    }
    let all_finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
    if !(all_finite(&flat3(&s.pos))
        && all_finite(&flat3(&s.vel))
        && all_finite(&s.life)
        && all_finite(&s.heat))
    {
        return Err(CheckpointError::Corrupt(
            "holds non-finite ballistic particles",
        ));
    }
    let ids = parts
        .buckets
        .iter()
        .flat_map(|b| &b.id)
        .chain(&parts.spray.id);
    if ids.into_iter().any(|&i| i >= parts.next_id) {
        return Err(CheckpointError::Corrupt(
            "holds a particle id past the next one to give",
        ));
    }
    Ok(())
}

/// One tile's particles as stored.
fn read_bucket(p: &mut In, carry: Attributes) -> Result<Bucket, CheckpointError> {
    let pos = unflat3(p.f32s()?)?;
    let vel = unflat3(p.f32s()?)?;
    let aff = p.f32s()?;
    let heat = p.f32s()?;
    let id = p.u64s()?;
    let nc = p.u64()?;
    if nc != 0 && nc != TILE_VOXELS as u64 + 1 {
        return Err(CheckpointError::Corrupt(
            "has a particle cell table of the wrong size",
        ));
    }
    // Capacity as the run had it, so a resumed run's memory statistics match.
    let mut cell_start = Vec::with_capacity(nc as usize);
    for _ in 0..nc {
        cell_start.push(p.u32()?);
    }
    let heat_len = if carry.heat { pos.len() } else { 0 };
    let id_len = if carry.ids { pos.len() } else { 0 };
    if vel.len() != pos.len()
        || aff.len() != 9 * pos.len()
        || heat.len() != heat_len
        || id.len() != id_len
    {
        return Err(CheckpointError::Corrupt("has inconsistent particle arrays"));
    }
    let affine = aff
        .chunks_exact(9)
        .map(Matrix3::from_column_slice)
        .collect();
    Ok(Bucket {
        pos,
        vel,
        affine,
        heat,
        id,
        cell_start,
    })
}

/// A bucket's particles are finite, in its tile (within the cell a particle may lie past its
/// edge before migrating), and where its cell table says.
fn check_bucket(b: &Bucket, origin: [i32; 3]) -> Result<(), CheckpointError> {
    let finite = b.pos.iter().chain(&b.vel).flatten().all(|v| v.is_finite())
        && b.affine.iter().all(|m| m.iter().all(|v| v.is_finite()))
        && b.heat.iter().all(|v| v.is_finite());
    if !finite {
        return Err(CheckpointError::Corrupt("holds non-finite particles"));
    }
    let inside = b.pos.iter().all(|&x| {
        let c = crate::particles::cell_of(x);
        (0..3).all(|a| (-1..=8).contains(&(c[a] - origin[a])))
    });
    if !inside {
        return Err(CheckpointError::Corrupt(
            "holds a particle outside its tile",
        ));
    }
    let cs = &b.cell_start;
    if !cs.is_empty() {
        let ordered = cs[0] == 0 && cs.windows(2).all(|w| w[0] <= w[1]);
        let runs_match = ordered
            && cs[TILE_VOXELS] as usize == b.len()
            && (0..TILE_VOXELS).all(|n| {
                b.pos[b.cell_range(n)]
                    .iter()
                    .all(|&x| crate::particles::local_cell(x, origin) == n)
            });
        if !runs_match {
            return Err(CheckpointError::Corrupt(
                "has a particle cell table that does not match its particles",
            ));
        }
    }
    Ok(())
}
