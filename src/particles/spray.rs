//! The spray: escaped (ballistic) particles. In a distributed run each one is held by the rank
//! owning the tile under it, like every liquid particle, so a rank's spray grows with its share
//! of the splash. Each carries an order key, the order one process appends them in: the spill
//! that made it (counted the same on every rank), the tile it left, its place among that tile's
//! spills. A rank keeps its spray sorted by key, and every reader that needs the whole spray
//! (outputs, checkpoints) merges the ranks' sprays by it.

use super::cell_of;
use crate::grid::{tile_of, Coord, Halo};

/// Where a ballistic particle stands in the order one process appends them in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
pub struct SprayKey {
    /// The spill that made it (1, 2, … in the run; 0 for a particle restored from a checkpoint
    /// file, whose order is its place in the file).
    pub spill: u64,
    /// The tile it left, packed so that the order is the tiles' coordinate order.
    pub tile: u64,
    /// Its place among the particles that left that tile in that spill.
    pub index: u64,
}

impl SprayKey {
    /// The key of the `index`-th particle leaving tile `from` in spill `spill`.
    pub fn new(spill: u64, from: Coord, index: u64) -> SprayKey {
        // 21 bits a coordinate, biased as the Morton code's: lexicographic order kept.
        let bits = |v: i32| ((v as i64 + (1 << 20)).clamp(0, (1 << 21) - 1)) as u64;
        SprayKey {
            spill,
            tile: (bits(from[0]) << 42) | (bits(from[1]) << 21) | bits(from[2]),
            index,
        }
    }

    /// The key of the `index`-th particle of a checkpoint file's spray.
    pub fn restored(index: u64) -> SprayKey {
        SprayKey {
            spill: 0,
            tile: 0,
            index,
        }
    }
}

/// Escaped particles: positions, velocities, remaining lifetime and heat, sorted by key.
#[derive(Clone, Debug, Default)]
pub struct Spray {
    /// Positions (cell-centred index space).
    pub pos: Vec<[f32; 3]>,
    /// Velocities (m/s).
    pub vel: Vec<[f32; 3]>,
    /// Seconds left before removal.
    pub life: Vec<f32>,
    /// Heat (EXNB-FLIP only; ballistic particles do not cool).
    pub heat: Vec<f32>,
    /// Ids (as [`super::Bucket::id`]).
    pub id: Vec<u64>,
    /// Order keys, ascending.
    pub key: Vec<SprayKey>,
}

impl Spray {
    /// Number of ballistic particles.
    pub fn len(&self) -> usize {
        self.pos.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// Keeps the particles for which `keep(i)` holds, in order (as [`super::Bucket::retain_indices`]).
    pub fn retain_indices(&mut self, keep: impl Fn(usize) -> bool) {
        let with_heat = !self.heat.is_empty();
        let with_ids = !self.id.is_empty();
        // Those before the first removed particle stay where they are.
        let Some(first) = (0..self.pos.len()).find(|&i| !keep(i)) else {
            return;
        };
        let mut w = first;
        for i in first + 1..self.pos.len() {
            if keep(i) {
                self.pos[w] = self.pos[i];
                self.vel[w] = self.vel[i];
                self.life[w] = self.life[i];
                self.key[w] = self.key[i];
                if with_heat {
                    self.heat[w] = self.heat[i];
                }
                if with_ids {
                    self.id[w] = self.id[i];
                }
                w += 1;
            }
        }
        self.pos.truncate(w);
        self.vel.truncate(w);
        self.life.truncate(w);
        self.key.truncate(w);
        self.heat.truncate(w);
        self.id.truncate(w);
    }

    /// Appends a ballistic particle; `heat` and `id` where the run carries them. Its key must
    /// not be below the last one's.
    pub fn push(
        &mut self,
        (pos, vel, life): ([f32; 3], [f32; 3], f32),
        heat: Option<f32>,
        id: Option<u64>,
        key: SprayKey,
    ) {
        debug_assert!(self.key.last().is_none_or(|&k| k <= key));
        self.pos.push(pos);
        self.vel.push(vel);
        self.life.push(life);
        self.key.push(key);
        if let Some(h) = heat {
            self.heat.push(h);
        }
        if let Some(i) = id {
            self.id.push(i);
        }
    }

    /// Appends particle `i` of `other` (same attributes).
    pub fn push_from(&mut self, other: &Spray, i: usize) {
        let (heat, id) = (other.heat.get(i).copied(), other.id.get(i).copied());
        let moving = (other.pos[i], other.vel[i], other.life[i]);
        self.push(moving, heat, id, other.key[i]);
    }

    /// The sprays of `parts` as one, sorted by key: the whole spray, from every rank's (or a
    /// rank's own with what arrived).
    pub fn merged(parts: Vec<Spray>) -> Spray {
        let mut order: Vec<(SprayKey, usize, usize)> = parts
            .iter()
            .enumerate()
            .flat_map(|(p, s)| s.key.iter().enumerate().map(move |(i, &k)| (k, p, i)))
            .collect();
        order.sort_unstable();
        let mut out = Spray::default();
        for (_, p, i) in order {
            out.push_from(&parts[p], i);
        }
        out
    }

    /// Particle `i` as bytes (position, velocity, life, key, heat and id where carried).
    pub fn encode_one(&self, i: usize, out: &mut Vec<u8>) {
        for v in self.pos[i]
            .iter()
            .chain(&self.vel[i])
            .chain([&self.life[i]])
        {
            out.extend_from_slice(&v.to_le_bytes());
        }
        let k = self.key[i];
        for w in [k.spill, k.tile, k.index] {
            out.extend_from_slice(&w.to_le_bytes());
        }
        if let Some(h) = self.heat.get(i) {
            out.extend_from_slice(&h.to_le_bytes());
        }
        if let Some(d) = self.id.get(i) {
            out.extend_from_slice(&d.to_le_bytes());
        }
    }

    /// Every particle as [`Spray::encode_one`] writes it, in order.
    pub fn encode_all(&self, out: &mut Vec<u8>) {
        (0..self.len()).for_each(|i| self.encode_one(i, out));
    }

    /// The rank owning the tile under each particle.
    pub fn owners(&self, halo: &dyn Halo) -> Vec<usize> {
        self.pos
            .iter()
            .map(|&p| halo.owner(tile_of(cell_of(p))))
            .collect()
    }

    /// Whether this rank owns the tile under each particle (holds it).
    pub fn held_here(&self, halo: &dyn Halo) -> Vec<bool> {
        let me = halo.rank().0;
        self.owners(halo).into_iter().map(|o| o == me).collect()
    }

    /// Bytes of one particle as [`Spray::encode_one`] writes it.
    pub fn record_bytes(heat: bool, ids: bool) -> usize {
        28 + 24 + 4 * heat as usize + 8 * ids as usize
    }

    /// The particles [`Spray::encode_one`] wrote into `bytes` (whole records only), appended
    /// in order.
    pub fn decode_into(&mut self, bytes: &[u8], heat: bool, ids: bool) {
        let n = Spray::record_bytes(heat, ids);
        for r in bytes.chunks_exact(n) {
            let f = |k: usize| f32::from_le_bytes(r[4 * k..4 * k + 4].try_into().unwrap());
            let w = |at: usize| u64::from_le_bytes(r[at..at + 8].try_into().unwrap());
            let key = SprayKey {
                spill: w(28),
                tile: w(36),
                index: w(44),
            };
            let h = heat.then(|| f(13));
            let d = ids.then(|| w(52 + 4 * heat as usize));
            self.pos.push([f(0), f(1), f(2)]);
            self.vel.push([f(3), f(4), f(5)]);
            self.life.push(f(6));
            self.key.push(key);
            self.heat.extend(h);
            self.id.extend(d);
        }
    }

    /// Allocated bytes.
    pub fn memory_bytes(&self) -> usize {
        self.pos.capacity() * 12
            + self.vel.capacity() * 12
            + (self.life.capacity() + self.heat.capacity()) * 4
            + self.id.capacity() * 8
            + self.key.capacity() * std::mem::size_of::<SprayKey>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Keys order as (spill, tile coordinates, index); sprays merged by key come out in that
    /// order whatever they were split into; records round-trip.
    #[test]
    fn keys_order_and_merge_as_one_process_appends() {
        let k = |s, t: Coord, i| SprayKey::new(s, t, i);
        assert!(k(1, [5, 0, 0], 0) < k(2, [-3, 0, 0], 0));
        assert!(k(1, [-1, 9, 9], 7) < k(1, [0, -9, -9], 0));
        assert!(k(1, [0, 0, 1], 0) < k(1, [0, 1, -5], 0));
        assert!(SprayKey::restored(99) < k(1, [-1000, -1000, -1000], 0));
        // Four spills over a few tiles, appended in key order as a spill appends.
        let mut keys: Vec<SprayKey> = (0..40u64)
            .map(|n| k(1 + n / 10, [(n % 5) as i32 - 2, (n % 3) as i32, 0], n))
            .collect();
        keys.sort();
        let mut sorted = Spray::default();
        for (n, &key) in keys.iter().enumerate() {
            let n = n as u64;
            sorted.push(
                ([n as f32, 0.0, 0.0], [0.0; 3], 1.0),
                Some(0.5),
                Some(n),
                key,
            );
        }
        let parts: Vec<Spray> = (0..3)
            .map(|r| {
                let mut p = Spray::default();
                let mut bytes = Vec::new();
                for i in (0..sorted.len()).filter(|i| i % 3 == r) {
                    sorted.encode_one(i, &mut bytes);
                }
                p.decode_into(&bytes, true, true);
                p
            })
            .collect();
        let merged = Spray::merged(parts);
        assert_eq!(merged.key, sorted.key);
        assert_eq!(merged.pos, sorted.pos);
        assert_eq!(merged.id, sorted.id);
        assert_eq!(merged.heat, sorted.heat);
    }
}
