//! A distributed run's checkpoint as parts: each rank's *share* (its spray, and the records of the
//! tiles it owns: coordinates, field values, particles) and the *head* every share goes with (the
//! scene's identity, the clock, the particles' attributes, spill count and next id, every tile of
//! the run and the partition the shares follow).
//! [`assemble`] makes the one checkpoint file [`super::encode`] writes for the same state; a rank
//! resuming on as many ranks as wrote the parts reads only its own ([`restore_own`]).

use super::{
    check_bucket, check_spray, put_bucket, put_spray, read_bucket, read_clock, scene_identity,
    CheckpointError, In, Out, HEADER,
};
use crate::grid::{Coord, Field, Halo, TILE_VOXELS};
use crate::io::bytes::{ByteReader, ByteWriter};
use crate::particles::{Bucket, Spray};
use crate::ranks::{Counted, Partition};
use crate::sim::Simulation;

/// The head of `sim`'s checkpoint parts (the same on every rank).
pub fn head(sim: &Simulation) -> Vec<u8> {
    let mut clock = Out(Vec::new());
    clock.clock(sim);
    // What the particles carry, the spills so far and the next id (each rank's spray is in its
    // share).
    let mut tail = Out(Vec::new());
    if let Some(parts) = &sim.particles {
        tail.u32(parts.with_heat as u32);
        tail.u32(parts.with_ids as u32);
        tail.u64(parts.spills);
        tail.u64(parts.next_id);
    }
    let (tiles, splits) = match &sim.dist {
        Some(d) => (d.global_tiles().to_vec(), d.partition().splits().to_vec()),
        None => (
            sim.grid.topology.coords().to_vec(),
            Partition::single(1).splits().to_vec(),
        ),
    };
    let mut h = Vec::new();
    h.put(scene_identity(sim));
    h.put(clock.0.len() as u64);
    h.extend_from_slice(&clock.0);
    h.put(5 + sim.theta.is_some() as u32);
    h.put(sim.particles.is_some() as u32);
    h.put(tail.0.len() as u64);
    h.extend_from_slice(&tail.0);
    h.put(tiles.len() as u64);
    for t in &tiles {
        for v in t {
            h.put(*v as u32);
        }
    }
    h.put(splits.len() as u64);
    for s in &splits {
        h.put(*s);
    }
    h
}

/// This rank's share: its spray's length in bytes and its records ([`Spray::encode_one`], none
/// without particles), then per owned tile its coordinates, its fields' values (φ, velocity,
/// pressure, θ) and, with particles, its bucket's length and bytes.
pub fn share(sim: &Simulation) -> Vec<u8> {
    let mut mine = Vec::new();
    write_share(sim, &mut mine).expect("writing to memory");
    mine
}

/// [`share`] streamed to `w`, a tile's record at a time.
pub fn write_share(sim: &Simulation, w: &mut dyn std::io::Write) -> std::io::Result<()> {
    let halo = sim.halo();
    let g = &sim.grid;
    let mut fields: Vec<&Field<f32>> = vec![&g.phi, &g.vel[0], &g.vel[1], &g.vel[2], &g.pressure];
    fields.extend(sim.theta.as_ref());
    let mut record = Out(Vec::new());
    if let Some(p) = &sim.particles {
        p.spray.encode_all(&mut record.0);
    }
    w.write_all(&(record.0.len() as u64).to_le_bytes())?;
    w.write_all(&record.0)?;
    let mut bucket = Out(Vec::new());
    for s in (0..g.topology.len()).filter(|&s| halo.owns(s)) {
        record.0.clear();
        for v in g.topology.coord(s) {
            record.u32(v as u32);
        }
        for f in &fields {
            for x in f.tile(s) {
                record.0.put(*x);
            }
        }
        if let Some(parts) = &sim.particles {
            bucket.0.clear();
            put_bucket(&mut bucket, &parts.buckets[s]);
            record.u64(bucket.0.len() as u64);
            record.0.extend_from_slice(&bucket.0);
        }
        w.write_all(&record.0)?;
    }
    Ok(())
}

/// What a head says of the particles.
#[derive(Clone, Copy)]
struct Tail {
    heat: bool,
    ids: bool,
    spills: u64,
    next_id: u64,
}

/// What a head holds (see [`head`]).
struct Head<'a> {
    identity: u64,
    clock: &'a [u8],
    fields: usize,
    particles: bool,
    /// With particles: whether they carry heat and ids, the spills so far, the next id.
    tail: Option<Tail>,
    tiles: Vec<Coord>,
    splits: Vec<u64>,
}

impl<'a> Head<'a> {
    fn parse(b: &'a [u8]) -> Result<Head<'a>, CheckpointError> {
        let mut r = ByteReader::new(b);
        let what = "the checkpoint parts' head";
        let identity = r.u64(what)?;
        let n = len(&mut r)?;
        let clock = r.take(n, what)?;
        let fields = r.u32(what)? as usize;
        let particles = r.u32(what)?;
        if !(fields == 5 || fields == 6) || particles > 1 {
            return Err(CheckpointError::Corrupt("has a head naming unknown fields"));
        }
        let n = len(&mut r)?;
        let mut t = ByteReader::new(r.take(n, what)?);
        let flag = |t: &mut ByteReader| match t.u32(what) {
            Ok(0) => Ok(false),
            Ok(1) => Ok(true),
            _ => Err(CheckpointError::Corrupt(
                "has a particle flag that is not 0 or 1",
            )),
        };
        let tail = match particles == 1 {
            true => Some(Tail {
                heat: flag(&mut t)?,
                ids: flag(&mut t)?,
                spills: t.u64(what)?,
                next_id: t.u64(what)?,
            }),
            false => None,
        };
        if t.remaining() != 0 {
            return Err(CheckpointError::Corrupt("has a head of the wrong length"));
        }
        let n = r.u64(what)?;
        if n.saturating_mul(12) > r.remaining() as u64 {
            return Err(CheckpointError::Corrupt(
                "has a tile count its head cannot hold",
            ));
        }
        let mut tiles = Vec::with_capacity(n as usize);
        for _ in 0..n {
            tiles.push([
                r.u32(what)? as i32,
                r.u32(what)? as i32,
                r.u32(what)? as i32,
            ]);
        }
        let n = r.u64(what)?;
        if n.saturating_mul(8) != r.remaining() as u64 {
            return Err(CheckpointError::Corrupt("has a head of the wrong length"));
        }
        let splits = (0..n).map(|_| r.u64(what)).collect::<Result<_, _>>()?;
        Ok(Head {
            identity,
            clock,
            fields,
            particles: particles == 1,
            tail,
            tiles,
            splits,
        })
    }
}

/// A length that must fit in what is left of `r`.
fn len(r: &mut ByteReader) -> Result<usize, CheckpointError> {
    let n = r.u64("a length in the checkpoint parts")?;
    usize::try_from(n)
        .ok()
        .filter(|&n| n <= r.remaining())
        .ok_or(CheckpointError::Corrupt(
            "has a length that runs past its end",
        ))
}

/// One tile's record in a share: its coordinates, its field values, its bucket's bytes.
type Record<'a> = (Coord, &'a [u8], &'a [u8]);

/// The spray of `share` and every record of it.
fn records<'a>(share: &'a [u8], h: &Head) -> Result<(Spray, Vec<Record<'a>>), CheckpointError> {
    let mut r = ByteReader::new(share);
    let mut out = Vec::new();
    let what = "a checkpoint part";
    let n = len(&mut r)?;
    let sprayed = r.take(n, what)?;
    let mut spray = Spray::default();
    if let Some(t) = h.tail {
        if n % Spray::record_bytes(t.heat, t.ids) != 0 {
            return Err(CheckpointError::Corrupt("has a part's spray cut short"));
        }
        spray.decode_into(sprayed, t.heat, t.ids);
        if !spray.key.windows(2).all(|w| w[0] < w[1]) {
            return Err(CheckpointError::Corrupt("has a part's spray out of order"));
        }
    } else if n != 0 {
        return Err(CheckpointError::Corrupt("has a spray without particles"));
    }
    while r.remaining() > 0 {
        let t = [
            r.u32(what)? as i32,
            r.u32(what)? as i32,
            r.u32(what)? as i32,
        ];
        let values = r.take(h.fields * TILE_VOXELS * 4, what)?;
        let bucket = if h.particles {
            let n = len(&mut r)?;
            r.take(n, what)?
        } else {
            &[]
        };
        out.push((t, values, bucket));
    }
    Ok((spray, out))
}

/// The checkpoint file of the state whose head is `head` and whose shares are `shares` (any
/// order): the bytes [`super::encode`] writes for it.
pub fn assemble(head: &[u8], shares: &[impl AsRef<[u8]>]) -> Result<Vec<u8>, CheckpointError> {
    let h = Head::parse(head)?;
    let mut all = Vec::new();
    let mut sprays = Vec::new();
    for s in shares {
        let (spray, records) = records(s.as_ref(), &h)?;
        all.extend(records);
        sprays.push(spray);
    }
    all.sort_unstable_by_key(|r| r.0);
    let listed_once = h.tiles.windows(2).all(|w| w[0] < w[1]);
    if !listed_once
        || all.len() != h.tiles.len()
        || all.iter().zip(&h.tiles).any(|(r, t)| r.0 != *t)
    {
        return Err(CheckpointError::Corrupt(
            "has parts whose tiles are not the run's (a part missing, or from another run)",
        ));
    }
    let size: usize = shares.iter().map(|s| s.as_ref().len()).sum();
    let mut p = Out(Vec::with_capacity(size + head.len() + HEADER + 64));
    p.0.resize(HEADER, 0);
    p.0.extend_from_slice(h.clock);
    p.u64(all.len() as u64);
    for (t, _, _) in &all {
        for v in t {
            p.u32(*v as u32);
        }
    }
    let tile_bytes = TILE_VOXELS * 4;
    for k in 0..h.fields {
        if k == 5 {
            p.u32(1); // θ follows
        }
        for (_, values, _) in &all {
            p.0.extend_from_slice(&values[k * tile_bytes..(k + 1) * tile_bytes]);
        }
    }
    if h.fields == 5 {
        p.u32(0);
    }
    p.u32(h.particles as u32);
    if let Some(t) = h.tail {
        for (_, _, b) in &all {
            p.0.extend_from_slice(b);
        }
        put_spray(&mut p, &Spray::merged(sprays));
        p.u64(t.next_id);
    }
    Ok(super::finish_as(h.identity, p.0))
}

/// The number of shares the head `head` was written with (its partition's ranks).
pub fn ranks_of(head: &[u8]) -> Result<usize, CheckpointError> {
    Ok(Head::parse(head)?.splits.len().saturating_sub(1))
}

/// Restores this rank's share of the state from the head `head` and its own share `mine`, on as
/// many ranks as wrote them (`comm`): the tiles are shared out as the parts were, this rank
/// decodes its own and takes its ghosts from their owners. Every rank learns whether any refused
/// its share before the exchanges start. Collective.
pub fn restore_own(
    sim: &mut Simulation,
    head: &[u8],
    mine: &[u8],
    comm: Counted,
) -> Result<(), CheckpointError> {
    let h = Head::parse(head)?;
    if h.identity != scene_identity(sim) {
        return Err(CheckpointError::OtherScene);
    }
    let mut p = In(ByteReader::new(h.clock));
    let clock = read_clock(&mut p, sim)?;
    if p.0.remaining() != 0 {
        return Err(CheckpointError::Corrupt(
            "has a clock record of the wrong length",
        ));
    }
    sim.solids.time = clock.time;
    let partition = Partition::from_splits(h.splits.clone())
        .filter(|q| q.ranks() == comm.size())
        .ok_or(CheckpointError::Corrupt(
            "has a partition of another rank count",
        ))?;
    super::check_tiles(sim, &h.tiles)?;
    let d = crate::sim::simulation::decompose_as(comm, h.tiles.clone(), partition, &sim.scene);
    let g = &mut sim.grid;
    g.set_tiles(d.local_tiles(), &sim.domain, &sim.solids);
    let decoded = decode_own(sim, &h, mine, &d);
    if d.comm().max(decoded.is_err() as u8 as f64) > 0.0 {
        return Err(decoded.err().unwrap_or(CheckpointError::Corrupt(
            "parts: another rank's part was refused (its message says why)",
        )));
    }
    let mut d = d;
    d.plan(&sim.grid.topology);
    let halo: &dyn Halo = &d;
    let g = &mut sim.grid;
    let [v0, v1, v2] = &mut g.vel;
    halo.refresh_fields(&mut [&mut g.phi, v0, v1, v2, &mut g.pressure], true);
    if let Some(t) = &mut sim.theta {
        halo.refresh_all(t);
    }
    sim.dist = Some(d);
    clock.apply(sim);
    Ok(())
}

/// This rank's records of `mine` onto its tiles: every owned tile exactly once, every value
/// finite, every particle in its tile; then the spray.
fn decode_own(
    sim: &mut Simulation,
    h: &Head,
    mine: &[u8],
    d: &crate::ranks::Decomposition,
) -> Result<(), CheckpointError> {
    let g = &mut sim.grid;
    sim.theta = (h.fields == 6).then(|| Field::new(&g.topology, 0.0f32));
    if h.tail.is_some() && sim.particles.is_none() {
        return Err(CheckpointError::Corrupt(
            "has particles where the scene's method has none",
        ));
    }
    let halo: &dyn Halo = d;
    let me = halo.rank().0;
    let mut buckets = vec![Bucket::default(); g.topology.len()];
    let mut seen = vec![false; g.topology.len()];
    let attributes = sim.particles.as_ref().map(|p| p.attributes());
    let (spray, records) = records(mine, h)?;
    for (t, values, bucket) in records {
        let s = g
            .topology
            .slot(t)
            .filter(|&s| halo.owner(t) == me && !seen[s]);
        let Some(s) = s else {
            return Err(CheckpointError::Corrupt(
                "has a part holding a tile another rank owns, or one twice",
            ));
        };
        seen[s] = true;
        let mut fields: Vec<&mut Field<f32>> = vec![&mut g.phi];
        fields.extend(g.vel.iter_mut());
        fields.push(&mut g.pressure);
        fields.extend(sim.theta.as_mut());
        for (f, v) in fields.into_iter().zip(values.chunks_exact(TILE_VOXELS * 4)) {
            for (x, c) in f.tile_mut(s).iter_mut().zip(v.chunks_exact(4)) {
                *x = f32::from_le_bytes(c.try_into().unwrap());
                if !x.is_finite() {
                    return Err(CheckpointError::Corrupt("holds non-finite field values"));
                }
            }
        }
        if let Some(carry) = attributes.filter(|_| h.tail.is_some()) {
            let mut p = In(ByteReader::new(bucket));
            let b = read_bucket(&mut p, carry)?;
            if p.0.remaining() != 0 {
                return Err(CheckpointError::Corrupt("has a bucket with trailing bytes"));
            }
            check_bucket(&b, crate::grid::tile_origin(t))?;
            buckets[s] = b;
        }
    }
    let owned = h.tiles.iter().filter(|&&t| halo.owner(t) == me).count();
    if seen.iter().filter(|&&s| s).count() != owned {
        return Err(CheckpointError::Corrupt(
            "has a part missing some of its rank's tiles",
        ));
    }
    if let Some(parts) = &mut sim.particles {
        match h.tail {
            Some(t) => own_particles(parts, t, buckets, spray, halo)?,
            None => {
                let per_cell = sim.scene.particles.per_cell;
                *parts =
                    crate::particles::Particles::new(&g.topology, parts.attributes(), per_cell);
            }
        }
    }
    Ok(())
}

/// This rank's decoded `buckets` and `spray` into `parts`, with the head's counters `t`:
/// attributes as the scene's, the spray only over this rank's tiles.
fn own_particles(
    parts: &mut crate::particles::Particles,
    t: Tail,
    buckets: Vec<Bucket>,
    spray: Spray,
    halo: &dyn Halo,
) -> Result<(), CheckpointError> {
    if (t.heat, t.ids) != (parts.with_heat, parts.with_ids) {
        return Err(CheckpointError::Corrupt(
            "has particles carrying other attributes than the scene's",
        ));
    }
    parts.buckets = buckets;
    parts.spray = spray;
    parts.spills = t.spills;
    parts.next_id = t.next_id;
    check_spray(parts)?;
    if parts.spray.key.last().is_some_and(|k| k.spill > t.spills) {
        return Err(CheckpointError::Corrupt(
            "has spray from a spill past the head's count",
        ));
    }
    if !parts.spray.held_here(halo).iter().all(|&h| h) {
        return Err(CheckpointError::Corrupt(
            "has a part holding spray over another rank's tiles",
        ));
    }
    Ok(())
}
