//! Particles over the processes of a distributed run. A process's owned buckets hold its
//! particles; its ghost buckets hold copies of the owners' (refreshed before a stage reads its
//! neighbours' particles, emptied when the stage is done). The spray is held by tiles too: each
//! ballistic particle by the owner of the tile under it (see [`super::spray`]).
//! On one process ([`crate::grid::WholeGrid`]) nothing is copied and nothing travels.

use super::{cell_of, Attributes, Bucket, Particles};
use crate::grid::{tile_of, tile_origin, Coord, Halo, Remap, Topology};
use nalgebra::Matrix3;
use rayon::prelude::*;

fn put_f32s(out: &mut Vec<u8>, v: &[f32]) {
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

fn put_coord(out: &mut Vec<u8>, c: Coord) {
    for v in c {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

/// Reads little-endian values off the front of a byte slice.
struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn f32(&mut self) -> f32 {
        let (v, rest) = self.0.split_at(4);
        self.0 = rest;
        f32::from_le_bytes(v.try_into().unwrap())
    }
    fn i32(&mut self) -> i32 {
        let (v, rest) = self.0.split_at(4);
        self.0 = rest;
        i32::from_le_bytes(v.try_into().unwrap())
    }
    fn u64(&mut self) -> u64 {
        let (v, rest) = self.0.split_at(8);
        self.0 = rest;
        u64::from_le_bytes(v.try_into().unwrap())
    }
    fn vec3(&mut self) -> [f32; 3] {
        [self.f32(), self.f32(), self.f32()]
    }
    fn coord(&mut self) -> Coord {
        [self.i32(), self.i32(), self.i32()]
    }
    fn matrix(&mut self) -> Matrix3<f32> {
        let mut m = Matrix3::zeros();
        for v in m.iter_mut() {
            *v = self.f32();
        }
        m
    }
    fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

fn put_particle(out: &mut Vec<u8>, b: &Bucket, i: usize, carry: Attributes) {
    put_f32s(out, &b.pos[i]);
    put_f32s(out, &b.vel[i]);
    put_f32s(out, b.affine[i].as_slice());
    if carry.heat {
        out.extend_from_slice(&b.heat[i].to_le_bytes());
    }
    if carry.ids {
        out.extend_from_slice(&b.id[i].to_le_bytes());
    }
}

fn take_particle(r: &mut Reader, into: &mut Bucket, carry: Attributes) {
    let (p, v, c) = (r.vec3(), r.vec3(), r.matrix());
    let heat = carry.heat.then(|| r.f32());
    let id = carry.ids.then(|| r.u64());
    into.push(p, v, c, heat, id);
}

/// A particle joining the spray: the tile it left, position, velocity, heat and id.
pub(crate) struct Spill {
    pub from: Coord,
    pub pos: [f32; 3],
    pub vel: [f32; 3],
    pub heat: Option<f32>,
    pub id: Option<u64>,
}

impl Spill {
    /// Particle `i` of bucket `b`, leaving tile `from`.
    pub(super) fn of(from: Coord, b: &Bucket, i: usize) -> Spill {
        Spill {
            from,
            pos: b.pos[i],
            vel: b.vel[i],
            heat: b.heat.get(i).copied(),
            id: b.id.get(i).copied(),
        }
    }
}

impl Bucket {
    /// The bucket as bytes: its particles in order, and whether it has a cell table (rebuilt on
    /// arrival: a bucket without one is invisible to neighbour queries, here as there).
    pub fn encode(&self, carry: Attributes, out: &mut Vec<u8>) {
        out.push(!self.cell_start.is_empty() as u8);
        out.extend_from_slice(&(self.len() as u64).to_le_bytes());
        for i in 0..self.len() {
            put_particle(out, self, i, carry);
        }
    }

    /// A bucket from [`Bucket::encode`]'s bytes (`origin`: its tile's first cell).
    pub fn decode(bytes: &[u8], carry: Attributes, origin: Coord) -> Bucket {
        let (table, bytes) = bytes.split_first().expect("an encoded bucket");
        let mut r = Reader(bytes);
        let n = r.u64() as usize;
        let mut b = Bucket::default();
        b.pos.reserve_exact(n);
        b.vel.reserve_exact(n);
        b.affine.reserve_exact(n);
        if carry.heat {
            b.heat.reserve_exact(n);
        }
        if carry.ids {
            b.id.reserve_exact(n);
        }
        for _ in 0..n {
            take_particle(&mut r, &mut b, carry);
        }
        if *table != 0 {
            // Sorted already: this only rebuilds the table.
            b.sort_by_cell(origin);
        }
        b
    }
}

impl Particles {
    /// Copies the owners' particles into the ghost buckets within a tile of the owned ones (what
    /// neighbour queries and the splats of up to a tile's reach read). Collective.
    pub fn refresh_ghosts(&mut self, topology: &Topology, halo: &dyn Halo) {
        if !halo.is_distributed() {
            return;
        }
        let carry = self.attributes();
        let buckets = &mut self.buckets;
        let mut got: Vec<(usize, Bucket)> = Vec::new();
        {
            let view: &[Bucket] = buckets;
            let encode = |s: usize, out: &mut Vec<u8>| view[s].encode(carry, out);
            let mut decode = |s: usize, b: &[u8]| {
                let origin = tile_origin(topology.coord(s));
                got.push((s, Bucket::decode(b, carry, origin)));
            };
            halo.refresh_records(false, &encode, &mut decode);
        }
        for (s, b) in got {
            buckets[s] = b;
        }
    }

    /// Empties the ghost buckets (their copies are stale once the owners' particles move).
    pub fn drop_ghosts(&mut self, halo: &dyn Halo) {
        if !halo.is_distributed() {
            return;
        }
        for (s, b) in self.buckets.iter_mut().enumerate() {
            if !halo.owns(s) && !b.is_empty() {
                *b = Bucket::default();
            }
        }
    }

    /// Liquid particles of every process.
    pub fn liquid_count_on(&self, halo: &dyn Halo) -> u64 {
        let mine: usize = (self.buckets.iter().enumerate())
            .filter(|(s, _)| halo.owns(*s))
            .map(|(_, b)| b.len())
            .sum();
        halo.total(mine as u64)
    }

    /// Whether every process's particles are finite.
    pub fn all_finite_on(&self, halo: &dyn Halo) -> bool {
        halo.all(self.all_finite())
    }

    /// Appends `spills` to the spray, each keyed by this spill, the tile it left and its place
    /// among that tile's (in the order they come), then hands every ballistic particle to the
    /// owner of the tile under it. Collective.
    pub(crate) fn spill(&mut self, mut spills: Vec<Spill>, lifetime: f32, halo: &dyn Halo) {
        self.spills += 1;
        // Stable: a tile's spills keep their order.
        spills.sort_by_key(|s| s.from);
        let mut index = 0;
        for (k, s) in spills.iter().enumerate() {
            index = if k > 0 && spills[k - 1].from == s.from {
                index + 1
            } else {
                0
            };
            let key = super::SprayKey::new(self.spills, s.from, index);
            self.spray.push((s.pos, s.vel, lifetime), s.heat, s.id, key);
        }
        if halo.is_distributed() {
            self.route_spray(halo);
        }
    }

    /// Sends each ballistic particle to the rank owning the tile under it (any rank: spray flies
    /// over tiles that do not exist) and merges what arrives by key. Collective.
    pub(crate) fn route_spray(&mut self, halo: &dyn Halo) {
        let carry = self.attributes();
        let me = halo.rank().0;
        let owner = self.spray.owners(halo);
        let mut out: Vec<(usize, Vec<u8>)> = Vec::new();
        for (i, &o) in owner.iter().enumerate().filter(|(_, &o)| o != me) {
            match out.iter_mut().find(|m| m.0 == o) {
                Some(m) => self.spray.encode_one(i, &mut m.1),
                None => {
                    let mut m = Vec::new();
                    self.spray.encode_one(i, &mut m);
                    out.push((o, m));
                }
            }
        }
        self.spray.retain_indices(|i| owner[i] == me);
        let got = halo.send_any(out);
        if got.iter().all(|(_, b)| b.is_empty()) {
            return;
        }
        let mut arrived = super::Spray::default();
        for (_, b) in got {
            arrived.decode_into(&b, carry.heat, carry.ids);
        }
        let mine = std::mem::take(&mut self.spray);
        self.spray = super::Spray::merged(vec![mine, arrived]);
    }

    /// [`Particles::migrate`] over the processes of a distributed run: particles that enter a
    /// tile another process owns travel to it; arrivals join their bucket in the order of the
    /// tiles they came from, as on one process (which pushes them straight from the leavers,
    /// without this path's copy of every arrival).
    pub(crate) fn migrate_shared(&mut self, topology: &Topology, lifetime: f32, halo: &dyn Halo) {
        let carry = self.attributes();
        let leavers: Vec<Bucket> = self
            .buckets
            .par_iter_mut()
            .enumerate()
            .map(|(s, b)| {
                if !halo.owns(s) {
                    *b = Bucket::default();
                    return Bucket::default();
                }
                let home = topology.coord(s);
                let mut out = Bucket::default();
                b.retain_or_move(|p| tile_of(cell_of(p)) == home, &mut out);
                out
            })
            .collect();
        // Arrivals: destination slot, origin tile, index in `carried`.
        let mut carried = Bucket::default();
        let mut arrivals: Vec<(usize, Coord, u32)> = Vec::new();
        let mut messages: Vec<(usize, Vec<u8>)> = Vec::new();
        let mut spills = Vec::new();
        let mut sent = 0;
        for (from, b) in leavers.iter().enumerate() {
            let home = topology.coord(from);
            for i in 0..b.len() {
                let (t, dest) = super::destination(topology, from, b.pos[i]);
                match dest {
                    Some(d) if halo.owns(d) => {
                        arrivals.push((d, home, carried.len() as u32));
                        carried.push_from(b, i);
                    }
                    Some(_) => {
                        let owner = halo.owner(t);
                        let m = match messages.last_mut() {
                            Some((p, m)) if *p == owner => m,
                            _ => {
                                messages.push((owner, Vec::new()));
                                &mut messages.last_mut().unwrap().1
                            }
                        };
                        put_coord(m, t);
                        put_coord(m, home);
                        put_particle(m, b, i, carry);
                        sent += 1;
                    }
                    None => spills.push(Spill::of(home, b, i)),
                }
            }
        }
        self.sent += sent;
        for (_, m) in halo.route(messages) {
            let mut r = Reader(&m);
            while !r.is_empty() {
                let (t, from) = (r.coord(), r.coord());
                let d = topology
                    .slot(t)
                    .expect("a particle travels to its tile's owner");
                arrivals.push((d, from, carried.len() as u32));
                take_particle(&mut r, &mut carried, carry);
            }
        }
        // Stable: arrivals from one tile keep their order.
        arrivals.sort_by_key(|a| a.1);
        for (d, _, k) in arrivals {
            self.buckets[d].push_from(&carried, k as usize);
        }
        self.spill(spills, lifetime, halo);
        self.sort_buckets(topology);
    }

    /// Follows a distributed run's change of tiles (the topology is already the new one):
    /// buckets of tiles kept locally stay, buckets of tiles fetched from their old owners are
    /// `records` (new slot, [`Bucket::encode`]d), particles of `released` tiles (old slot and
    /// coordinate, tiles this process owned that left the run) join the spray, and ghosts are
    /// emptied.
    pub fn relocate(
        &mut self,
        topology: &Topology,
        remap: &Remap,
        released: &[(usize, Coord)],
        records: Vec<(usize, Vec<u8>)>,
        lifetime: f32,
        halo: &dyn Halo,
    ) {
        let carry = self.attributes();
        let mut old = std::mem::take(&mut self.buckets);
        let mut spills = Vec::new();
        for &(s, from) in released {
            let b = &old[s];
            spills.extend((0..b.len()).map(|i| Spill::of(from, b, i)));
        }
        self.buckets = super::follow(remap, &mut old);
        for (s, r) in records {
            let origin = tile_origin(topology.coord(s));
            self.buckets[s] = Bucket::decode(&r, carry, origin);
        }
        self.drop_ghosts(halo);
        self.spill(spills, lifetime, halo);
    }
}

impl Bucket {
    /// Keeps the particles whose position satisfies `stay`, in order, and appends the others to
    /// `out`.
    pub(super) fn retain_or_move(&mut self, stay: impl Fn([f32; 3]) -> bool, out: &mut Bucket) {
        let keep: Vec<bool> = self.pos.iter().map(|&p| stay(p)).collect();
        if keep.iter().all(|&k| k) {
            self.cell_start.clear();
            return;
        }
        for (i, _) in keep.iter().enumerate().filter(|(_, k)| !**k) {
            out.push_from(self, i);
        }
        self.retain_indices(|i| keep[i]);
    }
}
