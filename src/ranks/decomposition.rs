//! One rank's share of the tile map: the tiles it owns, a ring of ghost tiles around them (copies
//! of tiles its neighbours own, as wide as the widest stencil or back-trace between two
//! refreshes), and the exchange plan that keeps the ghosts current.
//!
//! Every rank knows the whole list of tiles (12 bytes a tile) and the partition. A [`Layout`] is
//! the exchange over one topology: each rank tells every owner which of its tiles it holds as
//! ghosts, once, and refreshes then send tile blocks to those ranks only. Local slots follow the
//! tiles' coordinates like any topology's, so a send list and the matching receive list are in
//! the same order on both sides.

use super::comm::Counted;
use super::partition::{imbalance, Partition};
use crate::grid::{
    Coord, Decode, Encode, Field, Halo, Mask, Owners, Remap, Topology, NO_SLOT, TILE_VOXELS,
};
use crate::vec3::add;
use hashbrown::{HashMap, HashSet};

/// Rebalance when the heaviest rank carries this much more than the mean.
pub const REBALANCE_ABOVE: f64 = 1.1;

/// What a liquid particle weighs in the balance, in active voxels, until the run has measured it
/// ([`Decomposition::weigh_particles`]): about what a step spends on each (the NB-FLIP dam break
/// at 256 on two threads: 0.7 µs of particle stages a particle, 0.8 µs of the others an active
/// voxel).
pub const PARTICLE_WEIGHT: f64 = 1.0;

/// The measured particle weight is kept within these (a step with almost no particles, or
/// one a rank spent waiting, says little).
const PARTICLE_WEIGHT_RANGE: (f64, f64) = (0.25, 8.0);

/// Loads are counted in these fractions of an active voxel (integers for the partition).
const LOAD_UNITS: u64 = 16;

/// What a relocation carries besides the fields (see [`Decomposition::relocate`]).
#[derive(Clone, Copy)]
pub struct Carried<'a> {
    /// Encodes the record of an old local slot.
    pub records: Encode<'a>,
    /// The particles of an old local slot (weighed into the balance).
    pub count: &'a (dyn Fn(usize) -> u64 + Sync),
}

/// A rank's tiles, ghosts and exchange plan.
#[derive(Clone)]
pub struct Decomposition {
    comm: Counted,
    partition: Partition,
    /// Every tile of the run, sorted.
    global: Vec<Coord>,
    global_set: HashSet<Coord>,
    /// Ghost ring width in tiles.
    ring: i32,
    /// The exchange over the local topology.
    layout: Layout,
    /// The partition's imbalance over the current tiles (see [`imbalance`]).
    imbalance: f64,
    /// Times the partition was recomputed.
    rebalances: u64,
    /// What a liquid particle weighs in the balance, in active voxels (measured, followed).
    particle_weight: f64,
}

/// How a rank's tiles changed in [`Decomposition::relocate`].
pub struct Relocation {
    /// From the old local topology to the new one (`NO_SLOT` for a tile not held before).
    pub remap: Remap,
    /// New local slots of tiles that did not exist anywhere before.
    pub fresh: Vec<usize>,
    /// The records (see [`Decomposition::relocate`]) of the tiles this rank now owns that it
    /// fetched from their old owners: new local slot and record, in slot order.
    pub records: Vec<(usize, Vec<u8>)>,
    /// Old local slots and coordinates of the tiles this rank owned that left the run, in slot
    /// order.
    pub released: Vec<(usize, Coord)>,
}

fn coord_bytes(c: Coord, out: &mut Vec<u8>) {
    for v in c {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

fn read_coords(b: &[u8]) -> Vec<Coord> {
    b.chunks_exact(12)
        .map(|c| {
            let v = |i: usize| i32::from_le_bytes(c[4 * i..4 * i + 4].try_into().unwrap());
            [v(0), v(1), v(2)]
        })
        .collect()
}

fn f32_bytes(v: &[f32], out: &mut Vec<u8>) {
    out.reserve(4 * v.len());
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

fn read_f32s(b: &[u8], into: &mut [f32]) {
    for (x, c) in into.iter_mut().zip(b.chunks_exact(4)) {
        *x = f32::from_le_bytes(c.try_into().unwrap());
    }
}

impl Decomposition {
    /// The share of this rank over `global` (every tile of the run, sorted), split evenly by
    /// `weight`, with ghost rings `ring` tiles wide. Build the local topology from
    /// [`Decomposition::local_tiles`], then call [`Decomposition::plan`] on it.
    pub fn new(
        comm: Counted,
        global: Vec<Coord>,
        weight: impl Fn(Coord) -> u64,
        ring: i32,
    ) -> Decomposition {
        let partition = Partition::balanced(&global, &weight, comm.size());
        Decomposition::with_partition(comm, global, partition, weight, ring)
    }

    /// As [`Decomposition::new`], with the tiles shared out by `partition` (of as many ranks as
    /// `comm` has): a resumed run's, as its checkpoint's parts hold them.
    pub fn with_partition(
        comm: Counted,
        global: Vec<Coord>,
        partition: Partition,
        weight: impl Fn(Coord) -> u64,
        ring: i32,
    ) -> Decomposition {
        debug_assert_eq!(partition.ranks(), comm.size());
        let loads = partition.loads(&global, &weight);
        let global_set = global.iter().copied().collect();
        Decomposition {
            comm,
            partition,
            global,
            global_set,
            ring: ring.max(1),
            layout: Layout::empty(),
            imbalance: imbalance(&loads),
            rebalances: 0,
            particle_weight: PARTICLE_WEIGHT,
        }
    }

    /// Which rank owns which tile.
    pub fn partition(&self) -> &Partition {
        &self.partition
    }

    /// The communicator.
    pub fn comm(&self) -> &Counted {
        &self.comm
    }

    /// Every tile of the run, sorted.
    pub fn global_tiles(&self) -> &[Coord] {
        &self.global
    }

    /// Ghost ring width in tiles.
    pub fn ring(&self) -> i32 {
        self.ring
    }

    /// The partition's imbalance over the current tiles (heaviest rank over the mean).
    pub fn imbalance(&self) -> f64 {
        self.imbalance
    }

    /// Times the partition was recomputed because the imbalance passed [`REBALANCE_ABOVE`].
    pub fn rebalances(&self) -> u64 {
        self.rebalances
    }

    /// What a liquid particle weighs in the balance now, in active voxels.
    pub fn particle_weight(&self) -> f64 {
        self.particle_weight
    }

    /// Follows a step's measured particle weight (`measured`: a particle's cost over an active
    /// voxel's, the same on every rank; 0 for none measured): a third of the way each step,
    /// within [`PARTICLE_WEIGHT_RANGE`], so one noisy step moves no tiles on its own.
    pub fn weigh_particles(&mut self, measured: f64) {
        if measured > 0.0 && measured.is_finite() {
            let (lo, hi) = PARTICLE_WEIGHT_RANGE;
            let w = self.particle_weight + (measured.clamp(lo, hi) - self.particle_weight) / 3.0;
            self.particle_weight = w.clamp(lo, hi);
        }
    }

    /// Ranks this one exchanges ghost tiles with.
    pub fn peers(&self) -> usize {
        self.layout.all.peers()
    }

    /// Owned tiles of this rank.
    pub fn owned_count(&self) -> usize {
        self.layout.owned.iter().filter(|&&o| o).count()
    }

    /// The tiles this rank holds: those it owns and every existing tile within `ring` tiles of
    /// them, sorted.
    pub fn local_tiles(&self) -> Vec<Coord> {
        let me = self.comm.rank();
        let mut out = Vec::new();
        let r = self.ring;
        for &t in self
            .global
            .iter()
            .filter(|&&t| self.partition.owner(t) == me)
        {
            for dx in -r..=r {
                for dy in -r..=r {
                    for dz in -r..=r {
                        let c = add(t, [dx, dy, dz]);
                        if self.global_set.contains(&c) {
                            out.push(c);
                        }
                    }
                }
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }

    /// Builds the exchange plan for `local`, the topology over [`Decomposition::local_tiles`].
    /// Collective.
    pub fn plan(&mut self, local: &Topology) {
        let partition = &self.partition;
        self.layout = Layout::new(&self.comm, local, &|t| partition.owner(t));
    }

    /// Moves this rank onto a new set of run tiles `global` (sorted), a ring `ring` tiles wide,
    /// and the partition (kept while its imbalance stays below [`REBALANCE_ABOVE`]). `channels`
    /// are the fields on `topology` that carry their values: tiles this rank owned are copied,
    /// the others it now holds are fetched from their old owners, tiles new to the run take each
    /// field's background. `carried` (a tile's particles) travels to a tile's new owner as a
    /// record of any length and weighs in the balance with its count. Collective: every rank
    /// calls it with the same `global` and `ring`, and with `carried` on all ranks or none.
    pub fn relocate(
        &mut self,
        topology: &mut Topology,
        channels: &mut [&mut Field<f32>],
        carried: Option<Carried>,
        global: Vec<Coord>,
        ring: i32,
        mask: impl Fn(Coord) -> Mask + Sync,
    ) -> Relocation {
        let old_partition = self.partition.clone();
        let old_set = std::mem::take(&mut self.global_set);
        self.global_set = global.iter().copied().collect();
        self.global = global;
        self.ring = ring.max(1);
        // Particles of the tiles this rank owned that stay in the run (the partition's owner of
        // a tile does not change until it is rebalanced).
        let staying: Vec<(usize, Coord)> = (0..topology.len())
            .filter(|&s| self.layout.owned[s] && self.global_set.contains(&topology.coord(s)))
            .map(|s| (s, topology.coord(s)))
            .collect();
        self.rebalance(&staying, carried, &mask);
        let records = carried.map(|c| c.records);
        let tiles = self.local_tiles();
        let (next, remap) = topology.rebuild(tiles, &mask);
        let (fresh, want) = self.sources_of(&next, &remap, &old_set, &old_partition);
        let requests: Vec<Vec<u8>> = want
            .iter()
            .map(|w| {
                let mut b = Vec::with_capacity(12 * w.len());
                for &(_, t) in w {
                    coord_bytes(t, &mut b);
                }
                b
            })
            .collect();
        let asked = self.comm.all_to_all(&requests);
        let replies = self.answer(&asked, topology, channels, records);
        let got = self.comm.all_to_all(&replies);
        let released: Vec<(usize, Coord)> = (0..topology.len())
            .filter(|&s| self.layout.owned[s] && !self.global_set.contains(&topology.coord(s)))
            .map(|s| (s, topology.coord(s)))
            .collect();
        for c in channels.iter_mut() {
            c.remap(&remap);
        }
        let fetched = receive(&want, &got, channels, records.is_some());
        *topology = next;
        self.plan(topology);
        Relocation {
            remap,
            fresh,
            records: fetched,
            released,
        }
    }

    /// Weighs the run's tiles (active voxels, and liquid particles: `staying`, this rank's owned
    /// tiles that stay, counted by `carried`) and recomputes the partition when the heaviest rank
    /// carries more than [`REBALANCE_ABOVE`] of the mean. Collective.
    fn rebalance(
        &mut self,
        staying: &[(usize, Coord)],
        carried: Option<Carried>,
        mask: &(impl Fn(Coord) -> Mask + Sync),
    ) {
        let n = self.comm.size();
        let mut particles: HashMap<Coord, u64> = HashMap::new();
        let voxels = |t: Coord| LOAD_UNITS * mask(t).count() as u64;
        let per_particle = (LOAD_UNITS as f64 * self.particle_weight).round() as u64;
        let mut loads = self.partition.loads(&self.global, voxels);
        if let Some(c) = carried {
            let mine: u64 = staying.iter().map(|&(s, _)| (c.count)(s)).sum();
            let all = self.comm.all_gather(&(mine * per_particle).to_le_bytes());
            for (l, b) in loads.iter_mut().zip(&all) {
                *l += u64::from_le_bytes(b[..8].try_into().unwrap());
            }
        }
        self.imbalance = imbalance(&loads);
        if self.imbalance <= REBALANCE_ABOVE {
            return;
        }
        if let Some(c) = carried {
            let mut mine = Vec::new();
            for &(s, t) in staying {
                let k = (c.count)(s);
                if k > 0 {
                    coord_bytes(t, &mut mine);
                    mine.extend_from_slice(&k.to_le_bytes());
                }
            }
            for b in self.comm.all_gather(&mine) {
                for rec in b.chunks_exact(20) {
                    let k = u64::from_le_bytes(rec[12..].try_into().unwrap());
                    particles.insert(read_coords(&rec[..12])[0], k);
                }
            }
        }
        let weight = |t: Coord| voxels(t) + per_particle * particles.get(&t).copied().unwrap_or(0);
        self.partition = Partition::balanced(&self.global, weight, n);
        self.imbalance = imbalance(&self.partition.loads(&self.global, weight));
        self.rebalances += 1;
    }

    /// Where each tile of the new topology `next` comes from: tiles this rank owned are copied
    /// (not listed); the others it holds now are fetched from their old owners (a ghost copy is
    /// current only within a tile of the old owned tiles), listed per old owner; tiles new to
    /// the run (`fresh`) start at each field's background.
    #[allow(clippy::type_complexity)]
    fn sources_of(
        &self,
        next: &Topology,
        remap: &Remap,
        old_set: &HashSet<Coord>,
        old_partition: &Partition,
    ) -> (Vec<usize>, Vec<Vec<(usize, Coord)>>) {
        let mut fresh = Vec::new();
        let mut want: Vec<Vec<(usize, Coord)>> = vec![Vec::new(); self.comm.size()];
        for (s, &o) in remap.old_slot.iter().enumerate() {
            let t = next.coord(s);
            let owned_before = o != NO_SLOT && self.layout.owned[o as usize];
            if owned_before {
                continue;
            }
            if old_set.contains(&t) {
                want[old_partition.owner(t)].push((s, t));
            } else {
                fresh.push(s);
            }
        }
        (fresh, want)
    }

    /// The replies to the tiles each rank `asked` for, from the old layout (which owned every
    /// tile asked for): the channels' values and, with `records`, the tile's particle records,
    /// which go only to its new owner (a ghost's would be emptied on arrival; the others get an
    /// empty one).
    fn answer(
        &self,
        asked: &[Vec<u8>],
        topology: &Topology,
        channels: &[&mut Field<f32>],
        records: Option<Encode>,
    ) -> Vec<Vec<u8>> {
        let partition = &self.partition;
        asked
            .iter()
            .enumerate()
            .map(|(requester, b)| {
                let mut out = Vec::new();
                for t in read_coords(b) {
                    let s = topology.slot(t).expect("the old owner of a tile holds it");
                    for c in channels.iter() {
                        f32_bytes(&c.tiles()[s], &mut out);
                    }
                    if let Some(encode) = records {
                        let at = out.len();
                        out.extend_from_slice(&[0; 8]);
                        if partition.owner(t) == requester {
                            encode(s, &mut out);
                        }
                        let n = (out.len() - at - 8) as u64;
                        out[at..at + 8].copy_from_slice(&n.to_le_bytes());
                    }
                }
                out
            })
            .collect()
    }

    /// Every rank's owned tiles of `channels` gathered into `into` on rank 0, fields on `whole`
    /// (the run's tiles): the whole run's fields, for writing. The other ranks only send.
    /// Collective.
    pub fn gather(
        &self,
        topology: &Topology,
        channels: &[&Field<f32>],
        whole: &Topology,
        into: &mut [&mut Field<f32>],
    ) {
        let mut mine = Vec::new();
        for (s, &t) in topology.coords().iter().enumerate() {
            if !self.layout.owned[s] {
                continue;
            }
            coord_bytes(t, &mut mine);
            for c in channels {
                f32_bytes(&c.tiles()[s], &mut mine);
            }
        }
        let Some(parts) = self.comm.gather(&mine) else {
            return;
        };
        let per = 12 + channels.len() * 4 * TILE_VOXELS;
        for b in &parts {
            for rec in b.chunks_exact(per) {
                let t = read_coords(&rec[..12])[0];
                let s = whole.slot(t).expect("an owned tile is one of the run's");
                for (ci, f) in into.iter_mut().enumerate() {
                    let at = 12 + ci * 4 * TILE_VOXELS;
                    read_f32s(&rec[at..at + 4 * TILE_VOXELS], f.tile_mut(s));
                }
            }
        }
    }
}

/// The exchange over one topology: which slots this rank owns, and per other rank the slots it
/// sends (its tiles the other holds as ghosts) and receives (ghosts the other owns).
#[derive(Clone)]
pub struct Layout {
    comm: Option<Counted>,
    owned: Vec<bool>,
    /// Every ghost tile.
    all: Plan,
    /// The ghost tiles within one tile of an owned one.
    near: Plan,
    /// The ghost tiles across a face from an owned one, each with the faces it shows them.
    faces: Plan,
    /// The owner of every tile of the topology.
    owners: HashMap<Coord, u32>,
}

impl Layout {
    fn empty() -> Layout {
        Layout {
            comm: None,
            owned: Vec::new(),
            all: Plan::default(),
            near: Plan::default(),
            faces: Plan::default(),
            owners: HashMap::new(),
        }
    }

    /// The exchange over `local` (this rank's tiles, owned and ghosts), `owner` giving each tile's
    /// owner: every rank asks each owner once for the ghosts it holds. Collective.
    pub fn new(comm: &Counted, local: &Topology, owner: Owners) -> Layout {
        let me = comm.rank();
        let owners: HashMap<Coord, u32> = local
            .coords()
            .iter()
            .map(|&t| (t, owner(t) as u32))
            .collect();
        let owned: Vec<bool> = local
            .coords()
            .iter()
            .map(|t| owners[t] as usize == me)
            .collect();
        let ghosts: Vec<usize> = (0..local.len()).filter(|&s| !owned[s]).collect();
        let near: Vec<usize> = ghosts
            .iter()
            .copied()
            .filter(|&s| {
                local
                    .neighbors(s)
                    .iter()
                    .any(|&n| n != crate::grid::NO_SLOT && owned[n as usize])
            })
            .collect();
        let plan = |slots: &[usize]| Plan::new(comm, local, &owners, slots, None);
        let all = plan(&ghosts);
        let (facing, masks) = facing_owned(local, &owned, &near);
        let faces = Plan::new(comm, local, &owners, &facing, Some(&masks));
        let near = plan(&near);
        Layout {
            comm: Some(comm.clone()),
            owned,
            all,
            near,
            faces,
            owners,
        }
    }

    fn comm(&self) -> &Counted {
        self.comm.as_ref().expect("a planned layout")
    }
}

/// Per rank, the local slots sent to it and the ghost slots received from it, in slot order.
#[derive(Clone, Default)]
struct Plan {
    send: Vec<Vec<u32>>,
    recv: Vec<Vec<u32>>,
    /// Per slot of `send` and `recv`, the tile faces refreshed (bit 2a for the layer at local
    /// coordinate 0 along axis a, 2a + 1 for the layer at 7); empty: whole tiles.
    send_faces: Vec<Vec<u8>>,
    recv_faces: Vec<Vec<u8>>,
}

/// The ghost slots of `near` across a tile face from an owned tile, and for each the faces that
/// show the owned tiles.
fn facing_owned(local: &Topology, owned: &[bool], near: &[usize]) -> (Vec<usize>, Vec<u8>) {
    let mut slots = Vec::new();
    let mut masks = Vec::new();
    for &s in near {
        let t = local.coord(s);
        let mut mask = 0u8;
        for a in 0..3 {
            for (side, step) in [(0, -1), (1, 1)] {
                let mut n = t;
                n[a] += step;
                if local.slot(n).is_some_and(|o| owned[o]) {
                    mask |= 1 << (2 * a + side);
                }
            }
        }
        if mask != 0 {
            slots.push(s);
            masks.push(mask);
        }
    }
    (slots, masks)
}

/// The voxels (offsets in a tile) of face `f` (see [`Plan::send_faces`]), in a fixed order.
fn face_voxels(f: u32) -> impl Iterator<Item = usize> {
    let (a, layer) = ((f / 2) as usize, 7 * (f % 2) as i32);
    (0..64).map(move |k| {
        let (i, j) = (k / 8, k % 8);
        let c = match a {
            0 => [layer, i, j],
            1 => [i, layer, j],
            _ => [i, j, layer],
        };
        crate::grid::voxel_offset(c)
    })
}

impl Plan {
    /// The plan that refreshes `ghosts` (local slots), whole or (`faces`, one mask per ghost)
    /// only their faces: each owner is asked once. Collective.
    fn new(
        comm: &Counted,
        local: &Topology,
        owners: &HashMap<Coord, u32>,
        ghosts: &[usize],
        faces: Option<&[u8]>,
    ) -> Plan {
        let n = comm.size();
        let mut recv = vec![Vec::new(); n];
        let mut recv_faces = vec![Vec::new(); n];
        let mut asks = vec![Vec::new(); n];
        for (k, &s) in ghosts.iter().enumerate() {
            let t = local.coord(s);
            let p = owners[&t] as usize;
            recv[p].push(s as u32);
            coord_bytes(t, &mut asks[p]);
            if let Some(m) = faces {
                recv_faces[p].push(m[k]);
                asks[p].push(m[k]);
            }
        }
        let asked = comm.all_to_all(&asks);
        let record = if faces.is_some() { 13 } else { 12 };
        let mut send_faces = vec![Vec::new(); n];
        let send = asked
            .iter()
            .enumerate()
            .map(|(p, b)| {
                b.chunks_exact(record)
                    .map(|rec| {
                        if faces.is_some() {
                            send_faces[p].push(rec[12]);
                        }
                        let t = read_coords(&rec[..12])[0];
                        let s = local
                            .slot(t)
                            .expect("a rank asks only for tiles their owner holds");
                        s as u32
                    })
                    .collect()
            })
            .collect();
        Plan {
            send,
            recv,
            send_faces,
            recv_faces,
        }
    }

    /// Copies the owners' face layers (as the plan's masks say) into the ghost slots of `data`
    /// (`per_slot` bytes: a whole tile of values). Collective over the plan's peers.
    fn refresh_faces(&self, comm: &Counted, data: &mut [u8], per_slot: usize) {
        let size = per_slot / crate::grid::TILE_VOXELS;
        let faces_of = |mask: u8| (0..6).filter(move |f| mask & (1 << f) != 0);
        let mut out = Vec::new();
        for (p, slots) in self.send.iter().enumerate() {
            if slots.is_empty() {
                continue;
            }
            let mut b = Vec::new();
            for (&s, &mask) in slots.iter().zip(&self.send_faces[p]) {
                let tile = &data[s as usize * per_slot..(s as usize + 1) * per_slot];
                for v in faces_of(mask).flat_map(face_voxels) {
                    b.extend_from_slice(&tile[v * size..(v + 1) * size]);
                }
            }
            out.push((p, b));
        }
        let to: Vec<(usize, &[u8])> = out.iter().map(|(p, b)| (*p, &b[..])).collect();
        let layer = 64 * size;
        let from: Vec<(usize, usize)> = (0..self.recv.len())
            .filter(|&p| !self.recv[p].is_empty())
            .map(|p| {
                let faces: u32 = self.recv_faces[p].iter().map(|m| m.count_ones()).sum();
                (p, layer * faces as usize)
            })
            .collect();
        let got = comm.exchange(&to, &from);
        for (&(p, _), b) in from.iter().zip(&got) {
            let mut at = 0;
            for (&s, &mask) in self.recv[p].iter().zip(&self.recv_faces[p]) {
                let tile = &mut data[s as usize * per_slot..(s as usize + 1) * per_slot];
                for v in faces_of(mask).flat_map(face_voxels) {
                    tile[v * size..(v + 1) * size].copy_from_slice(&b[at..at + size]);
                    at += size;
                }
            }
        }
    }

    /// [`Plan::refresh`] of several arrays in one exchange: each slot's bytes of every array in
    /// turn (one array: the plain refresh).
    fn refresh_many(&self, comm: &Counted, data: &mut [&mut [u8]], per_slot: usize) {
        let k = data.len();
        let out = self.messages(|slots, b| {
            b.reserve(k * per_slot * slots.len());
            for &s in slots {
                let s = s as usize;
                for d in data.iter() {
                    b.extend_from_slice(&d[s * per_slot..(s + 1) * per_slot]);
                }
            }
        });
        let to: Vec<(usize, &[u8])> = out.iter().map(|(p, b)| (*p, &b[..])).collect();
        let from: Vec<(usize, usize)> = (0..self.recv.len())
            .filter(|&p| !self.recv[p].is_empty())
            .map(|p| (p, k * per_slot * self.recv[p].len()))
            .collect();
        let got = comm.exchange(&to, &from);
        for (&(p, _), b) in from.iter().zip(&got) {
            let mut at = 0;
            for &s in &self.recv[p] {
                let s = s as usize;
                for d in data.iter_mut() {
                    d[s * per_slot..(s + 1) * per_slot].copy_from_slice(&b[at..at + per_slot]);
                    at += per_slot;
                }
            }
        }
    }

    /// Copies the owners' bytes into the ghost slots of `data`, talking only to the ranks this
    /// one sends to or receives from. Collective over those ranks.
    fn refresh(&self, comm: &Counted, data: &mut [u8], per_slot: usize) {
        self.refresh_many(comm, &mut [data], per_slot)
    }

    /// Refreshes variable-length records of the ghost slots (see [`Halo::refresh_records`]):
    /// first every message's length, then the messages. Collective over this plan's peers.
    fn refresh_records(&self, comm: &Counted, encode: Encode, decode: Decode) {
        let out = self.messages(|slots, b| {
            for &s in slots {
                // Each record in place after room for its length.
                let at = b.len();
                b.extend_from_slice(&[0; 8]);
                encode(s as usize, b);
                let n = (b.len() - at - 8) as u64;
                b[at..at + 8].copy_from_slice(&n.to_le_bytes());
            }
        });
        let from: Vec<usize> = (0..self.recv.len())
            .filter(|&p| !self.recv[p].is_empty())
            .collect();
        let got = exchange_sized(comm, out, &from);
        for (&p, b) in from.iter().zip(&got) {
            let mut at = 0;
            for &s in &self.recv[p] {
                let n = u64::from_le_bytes(b[at..at + 8].try_into().unwrap()) as usize;
                decode(s as usize, &b[at + 8..at + 8 + n]);
                at += 8 + n;
            }
        }
    }

    /// Per rank this plan sends to, the message `fill` writes from the slots it sends.
    fn messages(&self, mut fill: impl FnMut(&[u32], &mut Vec<u8>)) -> Vec<(usize, Vec<u8>)> {
        let mut out = Vec::new();
        for (p, slots) in self.send.iter().enumerate() {
            if !slots.is_empty() {
                let mut b = Vec::new();
                fill(slots, &mut b);
                out.push((p, b));
            }
        }
        out
    }

    /// Ranks this plan sends to or receives from, ascending.
    fn peer_ranks(&self) -> Vec<usize> {
        (0..self.send.len())
            .filter(|&p| !self.send[p].is_empty() || !self.recv[p].is_empty())
            .collect()
    }

    /// Ranks this plan talks to.
    fn peers(&self) -> usize {
        let to = self.send.iter().filter(|s| !s.is_empty()).count();
        let from = self.recv.iter().filter(|s| !s.is_empty()).count();
        to.max(from)
    }
}

/// Sends `out` (rank, bytes; possibly empty) and receives one message from each rank of `from`,
/// lengths first: both sides need not know a message's size beforehand. Every rank of `out` must
/// list this one in its `from`, and the other way round.
fn exchange_sized(comm: &Counted, out: Vec<(usize, Vec<u8>)>, from: &[usize]) -> Vec<Vec<u8>> {
    let lengths: Vec<(usize, [u8; 8])> = out
        .iter()
        .map(|(p, b)| (*p, (b.len() as u64).to_le_bytes()))
        .collect();
    let to: Vec<(usize, &[u8])> = lengths.iter().map(|(p, b)| (*p, &b[..])).collect();
    let sizes: Vec<(usize, usize)> = from.iter().map(|&p| (p, 8)).collect();
    let got = comm.exchange(&to, &sizes);
    let sizes: Vec<(usize, usize)> = from
        .iter()
        .zip(&got)
        .map(|(&p, b)| (p, u64::from_le_bytes(b[..8].try_into().unwrap()) as usize))
        .collect();
    let to: Vec<(usize, &[u8])> = out.iter().map(|(p, b)| (*p, &b[..])).collect();
    comm.exchange(&to, &sizes)
}

fn gather_u64(comm: &Counted, v: u64) -> u64 {
    comm.all_gather(&v.to_le_bytes())
        .iter()
        .map(|b| u64::from_le_bytes(b[..8].try_into().unwrap()))
        .sum()
}

impl Halo for Layout {
    fn owns(&self, slot: usize) -> bool {
        self.owned[slot]
    }

    fn rank(&self) -> (usize, usize) {
        (self.comm().rank(), self.comm().size())
    }

    fn owner(&self, t: Coord) -> usize {
        self.owners[&t] as usize
    }

    fn refresh_bytes(&self, data: &mut [u8], per_slot: usize) {
        self.near.refresh(self.comm(), data, per_slot)
    }

    fn refresh_all_bytes(&self, data: &mut [u8], per_slot: usize) {
        self.all.refresh(self.comm(), data, per_slot)
    }

    fn refresh_faces_bytes(&self, data: &mut [u8], per_slot: usize) {
        self.faces.refresh_faces(self.comm(), data, per_slot)
    }

    fn refresh_many_bytes(&self, data: &mut [&mut [u8]], per_slot: usize, all: bool) {
        let plan = if all { &self.all } else { &self.near };
        plan.refresh_many(self.comm(), data, per_slot)
    }

    fn sum(&self, topology: &Topology, parts: &[f64]) -> f64 {
        let mut mine = Vec::new();
        for (s, &t) in topology.coords().iter().enumerate() {
            if self.owned[s] {
                coord_bytes(t, &mut mine);
                mine.extend_from_slice(&parts[s].to_le_bytes());
            }
        }
        let all = self.comm().all_gather(&mine);
        let mut pairs: Vec<(Coord, f64)> = all
            .iter()
            .flat_map(|b| b.chunks_exact(20))
            .map(|c| {
                let t = read_coords(&c[..12])[0];
                (t, f64::from_le_bytes(c[12..20].try_into().unwrap()))
            })
            .collect();
        pairs.sort_unstable_by_key(|p| p.0);
        pairs.iter().map(|p| p.1).sum()
    }

    fn max(&self, local: f64) -> f64 {
        self.comm().max(local)
    }

    fn any(&self, local: bool) -> bool {
        self.comm().max(if local { 1.0 } else { 0.0 }) > 0.0
    }

    fn total(&self, local: u64) -> u64 {
        gather_u64(self.comm(), local)
    }

    fn union(&self, mine: Vec<Coord>) -> Vec<Coord> {
        let mut b = Vec::with_capacity(12 * mine.len());
        for t in mine {
            coord_bytes(t, &mut b);
        }
        let mut all: Vec<Coord> = self
            .comm()
            .all_gather(&b)
            .iter()
            .flat_map(|b| read_coords(b))
            .collect();
        all.sort_unstable();
        all.dedup();
        all
    }

    fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>> {
        self.comm().all_gather(mine)
    }

    fn level(&self, topology: &Topology, owner: Owners) -> Box<dyn Halo> {
        Box::new(Layout::new(self.comm(), topology, owner))
    }

    fn refresh_records(&self, all: bool, encode: Encode, decode: Decode) {
        let plan = if all { &self.all } else { &self.near };
        plan.refresh_records(self.comm(), encode, decode)
    }

    fn route(&self, out: Vec<(usize, Vec<u8>)>) -> Vec<(usize, Vec<u8>)> {
        let comm = self.comm();
        let me = comm.rank();
        let peers = self.all.peer_ranks();
        let mut mine = Vec::new();
        let mut by_rank: Vec<Vec<u8>> = vec![Vec::new(); comm.size()];
        for (p, b) in out {
            if p == me {
                mine.extend_from_slice(&b);
            } else {
                assert!(
                    peers.binary_search(&p).is_ok(),
                    "a message for rank {p}, which holds none of this rank's tiles as ghosts"
                );
                by_rank[p].extend_from_slice(&b);
            }
        }
        let out = peers
            .iter()
            .map(|&p| (p, std::mem::take(&mut by_rank[p])))
            .collect();
        let mut got: Vec<(usize, Vec<u8>)> = peers
            .iter()
            .copied()
            .zip(exchange_sized(comm, out, &peers))
            .filter(|(_, b)| !b.is_empty())
            .collect();
        if !mine.is_empty() {
            got.push((me, mine));
            got.sort_by_key(|m| m.0);
        }
        got
    }

    fn send_any(&self, out: Vec<(usize, Vec<u8>)>) -> Vec<(usize, Vec<u8>)> {
        let comm = self.comm();
        let mut by_rank: Vec<Vec<u8>> = vec![Vec::new(); comm.size()];
        for (p, b) in out {
            by_rank[p].extend_from_slice(&b);
        }
        comm.all_to_all(&by_rank)
            .into_iter()
            .enumerate()
            .filter(|(_, b)| !b.is_empty())
            .collect()
    }
}

impl Halo for Decomposition {
    fn owns(&self, slot: usize) -> bool {
        self.layout.owns(slot)
    }
    fn rank(&self) -> (usize, usize) {
        (self.comm.rank(), self.comm.size())
    }
    fn owner(&self, t: Coord) -> usize {
        self.partition.owner(t)
    }
    fn refresh_bytes(&self, data: &mut [u8], per_slot: usize) {
        self.layout.refresh_bytes(data, per_slot)
    }
    fn refresh_all_bytes(&self, data: &mut [u8], per_slot: usize) {
        self.layout.refresh_all_bytes(data, per_slot)
    }
    fn refresh_faces_bytes(&self, data: &mut [u8], per_slot: usize) {
        self.layout.refresh_faces_bytes(data, per_slot)
    }
    fn refresh_many_bytes(&self, data: &mut [&mut [u8]], per_slot: usize, all: bool) {
        self.layout.refresh_many_bytes(data, per_slot, all)
    }
    fn sum(&self, topology: &Topology, parts: &[f64]) -> f64 {
        self.layout.sum(topology, parts)
    }
    fn max(&self, local: f64) -> f64 {
        self.layout.max(local)
    }
    fn any(&self, local: bool) -> bool {
        self.layout.any(local)
    }
    fn total(&self, local: u64) -> u64 {
        self.layout.total(local)
    }
    fn union(&self, mine: Vec<Coord>) -> Vec<Coord> {
        self.layout.union(mine)
    }
    fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>> {
        self.comm.all_gather(mine)
    }
    fn level(&self, topology: &Topology, owner: Owners) -> Box<dyn Halo> {
        Box::new(Layout::new(&self.comm, topology, owner))
    }
    fn refresh_records(&self, all: bool, encode: Encode, decode: Decode) {
        self.layout.refresh_records(all, encode, decode)
    }
    fn route(&self, out: Vec<(usize, Vec<u8>)>) -> Vec<(usize, Vec<u8>)> {
        self.layout.route(out)
    }
    fn send_any(&self, out: Vec<(usize, Vec<u8>)>) -> Vec<(usize, Vec<u8>)> {
        self.layout.send_any(out)
    }
}

/// The fetched tiles (`want`: per old owner, the slots asked for; `got`: its reply) written into
/// the channels, and the particle records that came with them (`records`), in slot order.
fn receive(
    want: &[Vec<(usize, Coord)>],
    got: &[Vec<u8>],
    channels: &mut [&mut Field<f32>],
    records: bool,
) -> Vec<(usize, Vec<u8>)> {
    let tile_bytes = 4 * TILE_VOXELS;
    let mut fetched = Vec::new();
    for (w, b) in want.iter().zip(got) {
        let mut at = 0;
        for &(s, _) in w {
            for c in channels.iter_mut() {
                read_f32s(&b[at..at + tile_bytes], &mut c.tiles_mut()[s]);
                at += tile_bytes;
            }
            if records {
                let n = u64::from_le_bytes(b[at..at + 8].try_into().unwrap()) as usize;
                if n > 0 {
                    fetched.push((s, b[at + 8..at + 8 + n].to_vec()));
                }
                at += 8 + n;
            }
        }
    }
    fetched.sort_unstable_by_key(|r| r.0);
    fetched
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::{WholeGrid, TILE_VOXELS};
    use crate::ranks::Alone;
    use std::sync::Arc;

    fn tiles(n: i32) -> Vec<Coord> {
        let mut v: Vec<Coord> = (0..n)
            .flat_map(|x| (0..n).flat_map(move |y| (0..2).map(move |z| [x, y, z])))
            .filter(|t| (t[0] * 7 + t[1] * 3 + t[2]) % 5 != 0)
            .collect();
        v.sort_unstable();
        v
    }

    /// A face's 64 voxels are the layer at 0 or 7 along its axis, each once; a ghost tile shows
    /// the owned tiles exactly the faces it shares with them (none across an edge or corner).
    #[test]
    fn face_layers_and_the_faces_a_ghost_shows() {
        for f in 0..6u32 {
            let (a, layer) = ((f / 2) as usize, 7 * (f % 2) as i32);
            let mut v: Vec<usize> = face_voxels(f).collect();
            assert!(v.iter().all(|&n| crate::grid::local_coord(n)[a] == layer));
            v.sort_unstable();
            v.dedup();
            assert_eq!(v.len(), 64, "face {f}");
        }
        // Owned: the tile at the origin. Ghosts: +x, −y, and the diagonal (1, 1, 0).
        let topo = Topology::from_tiles(vec![[0, 0, 0], [1, 0, 0], [0, -1, 0], [1, 1, 0]]);
        let slot = |t: Coord| topo.slot(t).unwrap();
        let mut owned = vec![false; topo.len()];
        owned[slot([0, 0, 0])] = true;
        let near = [slot([1, 0, 0]), slot([0, -1, 0]), slot([1, 1, 0])];
        let (slots, masks) = facing_owned(&topo, &owned, &near);
        assert_eq!(slots, vec![slot([1, 0, 0]), slot([0, -1, 0])]);
        // +x's low x face (bit 0) and −y's high y face (bit 3).
        assert_eq!(masks, vec![0b1, 0b1000]);
    }

    /// On one rank every tile is owned and a decomposition behaves as the whole grid: the same
    /// sums, a relocation that keeps kept tiles' values and gives new tiles the background, and
    /// a gather that returns the fields in the run's order.
    #[test]
    fn one_rank_is_the_whole_grid() {
        let comm = Counted::new(Arc::new(Alone));
        let all = tiles(6);
        let mut d = Decomposition::new(comm, all.clone(), |_| 512, 1);
        assert_eq!(d.local_tiles(), all);
        let mut topo = Topology::from_tiles(all.clone());
        d.plan(&topo);
        assert_eq!(d.owned_count(), all.len());
        let parts: Vec<f64> = (0..topo.len()).map(|s| 0.1 * s as f64 + 1e-17).collect();
        let whole: &dyn Halo = &WholeGrid;
        assert_eq!(
            d.sum(&topo, &parts).to_bits(),
            whole.sum(&topo, &parts).to_bits()
        );
        let mut f = Field::new(&topo, -1.0f32);
        for s in 0..topo.len() {
            f.tile_mut(s)[7] = s as f32;
        }
        let before: Vec<(Coord, f32)> = (0..topo.len())
            .map(|s| (topo.coord(s), f.tile(s)[7]))
            .collect();
        let mut next = all[3..].to_vec();
        next.push([40, 40, 40]);
        next.sort_unstable();
        let r = d.relocate(&mut topo, &mut [&mut f], None, next.clone(), 1, |_| {
            Mask::FULL
        });
        assert_eq!(topo.coords(), &next[..]);
        assert_eq!(r.fresh, vec![topo.slot([40, 40, 40]).unwrap()]);
        for (t, v) in &before[3..] {
            assert_eq!(f.tile(topo.slot(*t).unwrap())[7], *v);
        }
        assert_eq!(f.tile(r.fresh[0])[7], -1.0);
        let whole = Topology::from_tiles(next.clone());
        let mut g = Field::new(&whole, 0.0f32);
        d.gather(&topo, &[&f], &whole, &mut [&mut g]);
        assert_eq!(g.tiles().len() * TILE_VOXELS, next.len() * TILE_VOXELS);
        for (i, t) in next.iter().enumerate() {
            let s = topo.slot(*t).unwrap();
            assert_eq!(g.tile(i)[7], f.tile(s)[7]);
        }
    }
}
