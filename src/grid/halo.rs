//! A process's share of a topology: which slots it computes, how the others (ghost tiles, copies
//! of tiles another process owns) are brought up to date, and reductions over the owned slots in
//! an order that does not depend on how the tiles are shared out.
//!
//! A stage that reads neighbours after writing (a sweep, a two-pass scheme) refreshes between its
//! passes, and every stage leaves the ghost tiles within a tile of the owned ones fresh in what it
//! wrote; a stage that reads further refreshes all ghosts first. On one process every slot is
//! owned and nothing is exchanged ([`WholeGrid`]); the distributed share lives in `crate::ranks`.

use super::coord::{Coord, TILE_VOXELS};
use super::field::Field;
use super::subfield::SubField;
use super::topology::Topology;

/// Plain data a halo copies as bytes: no padding, every bit pattern valid.
///
/// # Safety
/// Implement only for types whose bytes can be copied in and out freely.
pub unsafe trait Plain: Copy + Send + Sync {}
unsafe impl Plain for u8 {}
unsafe impl Plain for u32 {}
unsafe impl Plain for f32 {}
unsafe impl Plain for f64 {}

/// Who owns which tile: the owner of tile `t`.
pub type Owners<'a> = &'a (dyn Fn(Coord) -> usize + Sync);

/// The slots this process computes and the exchanges that keep the other slots current.
pub trait Halo: Sync {
    /// Whether this process owns (computes) `slot`; ghost slots are copies of another's.
    fn owns(&self, slot: usize) -> bool;

    /// This process's rank and the number of ranks.
    fn rank(&self) -> (usize, usize);

    /// The rank owning tile `t` (on the finest level any tile of the run's domain; on a level
    /// made by [`Halo::level`], the tiles of its topology).
    fn owner(&self, t: Coord) -> usize;

    /// Overwrites the ghost slots next to this process's own (within one tile) of a per-slot
    /// byte array (`per_slot` consecutive bytes per slot of the topology) with their owners'
    /// bytes: what a stencil of up to a tile's reach reads.
    fn refresh_bytes(&self, data: &mut [u8], per_slot: usize);

    /// As [`Halo::refresh_bytes`], for every ghost slot.
    fn refresh_all_bytes(&self, data: &mut [u8], per_slot: usize);

    /// [`Halo::refresh_bytes`] (or, with `all`, [`Halo::refresh_all_bytes`]) of several per-slot
    /// arrays with the same `per_slot` at once: one exchange where one each would take as many.
    fn refresh_many_bytes(&self, data: &mut [&mut [u8]], per_slot: usize, all: bool) {
        for d in data.iter_mut() {
            if all {
                self.refresh_all_bytes(d, per_slot)
            } else {
                self.refresh_bytes(d, per_slot)
            }
        }
    }

    /// As [`Halo::refresh_bytes`], but only each ghost tile's layer of voxels that faces an owned
    /// tile across a tile face: all that a stencil reaching one voxel along each axis (the
    /// 7-point Laplacian of the pressure solves) reads, an eighth of a tile or less. `per_slot`
    /// is a whole tile of values. By default the near ghosts are refreshed whole.
    fn refresh_faces_bytes(&self, data: &mut [u8], per_slot: usize) {
        self.refresh_bytes(data, per_slot)
    }

    /// The sum of `parts` (one per slot of `topology`) over every owned slot of every process, added
    /// in the order of the tiles' coordinates: the order one process adds them in.
    fn sum(&self, topology: &Topology, parts: &[f64]) -> f64;

    /// The largest of every process's `local`.
    fn max(&self, local: f64) -> f64;

    /// Whether any process's `local` is true.
    fn any(&self, local: bool) -> bool;

    /// The sum of every process's `local` count.
    fn total(&self, local: u64) -> u64;

    /// Every tile any process proposes (its `mine`), sorted and without duplicates.
    fn union(&self, mine: Vec<Coord>) -> Vec<Coord>;

    /// Every process's `mine`, in rank order.
    fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>>;

    /// The share of another topology (a coarser level) among the same processes: `topology` holds
    /// this process's tiles of it (owned and ghosts), `owner` says who owns each. Collective.
    fn level(&self, topology: &Topology, owner: Owners) -> Box<dyn Halo>;

    /// Refreshes per-slot records of any length (a tile's particles): `encode(slot, out)` appends
    /// an owned slot's record, `decode(slot, record)` takes a ghost slot's from its owner. The
    /// ghosts within one tile of the owned ones, or every ghost with `all`. Collective.
    fn refresh_records(&self, all: bool, encode: Encode, decode: Decode);

    /// Delivers each message of `out` (destination rank, bytes) and returns the messages sent to
    /// this process, by sender rank. A destination must own a tile this process holds (a ghost's
    /// owner: the ranks a refresh talks to). Collective.
    fn route(&self, out: Vec<(usize, Vec<u8>)>) -> Vec<(usize, Vec<u8>)>;

    /// As [`Halo::route`], to any rank (one all-to-all among every process). Collective.
    fn send_any(&self, out: Vec<(usize, Vec<u8>)>) -> Vec<(usize, Vec<u8>)>;
}

/// Appends the record of an owned slot (see [`Halo::refresh_records`]).
pub type Encode<'a> = &'a (dyn Fn(usize, &mut Vec<u8>) + Sync);

/// Takes the record of a ghost slot (see [`Halo::refresh_records`]).
pub type Decode<'a> = &'a mut dyn FnMut(usize, &[u8]);

/// The bytes of a slice of plain values.
fn bytes_of<T: Plain>(data: &mut [T]) -> &mut [u8] {
    let len = std::mem::size_of_val(data);
    // SAFETY: `T: Plain` has no padding and accepts any bytes; the view covers exactly the
    // slice and borrows it.
    unsafe { std::slice::from_raw_parts_mut(data.as_mut_ptr() as *mut u8, len) }
}

impl dyn Halo + '_ {
    /// Overwrites the ghost tiles next to this process's own (within one tile) of `f` with
    /// their owners' values.
    pub fn refresh<T: Plain>(&self, f: &mut Field<T>) {
        self.refresh_slice(f.tiles_mut().as_flattened_mut(), TILE_VOXELS);
    }

    /// Overwrites the voxels of the ghost tiles of `f` that face this process's own tiles
    /// across a tile face (see [`Halo::refresh_faces_bytes`]) with their owners' values.
    pub fn refresh_faces<T: Plain>(&self, f: &mut Field<T>) {
        let per = TILE_VOXELS * std::mem::size_of::<T>();
        self.refresh_faces_bytes(bytes_of(f.tiles_mut().as_flattened_mut()), per);
    }

    /// [`refresh`](Self::refresh) (or, with `all`, [`refresh_all`](Self::refresh_all)) of
    /// several fields in one exchange.
    pub fn refresh_fields<T: Plain>(&self, fields: &mut [&mut Field<T>], all: bool) {
        let per = TILE_VOXELS * std::mem::size_of::<T>();
        let mut data: Vec<&mut [u8]> = fields
            .iter_mut()
            .map(|f| bytes_of(f.tiles_mut().as_flattened_mut()))
            .collect();
        self.refresh_many_bytes(&mut data, per, all);
    }

    /// Overwrites every ghost tile of `f` with its owner's values.
    pub fn refresh_all<T: Plain>(&self, f: &mut Field<T>) {
        let per = TILE_VOXELS * std::mem::size_of::<T>();
        self.refresh_all_bytes(bytes_of(f.tiles_mut().as_flattened_mut()), per);
    }

    /// Overwrites the near ghost slots of a per-slot array (`per_slot` values per slot).
    pub fn refresh_slice<T: Plain>(&self, data: &mut [T], per_slot: usize) {
        self.refresh_bytes(bytes_of(data), per_slot * std::mem::size_of::<T>());
    }

    /// Overwrites every ghost slot of a per-slot array (`per_slot` values per slot).
    pub fn refresh_slice_all<T: Plain>(&self, data: &mut [T], per_slot: usize) {
        self.refresh_all_bytes(bytes_of(data), per_slot * std::mem::size_of::<T>());
    }

    /// Overwrites the near ghost blocks of `f` with their owners'. Both sides must agree on which
    /// of those slots have blocks (a block set chosen from fresh data does): a block the owner
    /// has and this process lacks is dropped here; one the owner lacks is set to the fill value.
    /// Collective.
    pub fn refresh_sub(&self, f: &mut SubField<f32>) {
        if !self.is_distributed() {
            return;
        }
        let fill = f.fill();
        let encode = |s: usize, out: &mut Vec<u8>| {
            if f.has(s) {
                for v in f.tile(s) {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        };
        let mut got = Vec::new();
        let mut decode = |s: usize, b: &[u8]| got.push((s, b.to_vec()));
        self.refresh_records(false, &encode, &mut decode);
        for (s, b) in got {
            if let Some(t) = f.tile_mut(s) {
                if b.is_empty() {
                    t.fill(fill);
                } else {
                    for (v, c) in t.iter_mut().zip(b.chunks_exact(4)) {
                        *v = f32::from_le_bytes(c.try_into().unwrap());
                    }
                }
            }
        }
    }

    /// Whether every process's `local` is true.
    pub fn all(&self, local: bool) -> bool {
        !self.any(!local)
    }

    /// Whether this is a run of several processes.
    pub fn is_distributed(&self) -> bool {
        self.rank().1 > 1
    }
}

/// A halo whose every refresh reaches all ghost tiles: for stages that read further than a tile
/// from their own (back-traces longer than a tile).
pub struct Deep<'a>(pub &'a dyn Halo);

impl Halo for Deep<'_> {
    fn owns(&self, slot: usize) -> bool {
        self.0.owns(slot)
    }
    fn rank(&self) -> (usize, usize) {
        self.0.rank()
    }
    fn owner(&self, t: Coord) -> usize {
        self.0.owner(t)
    }
    fn refresh_bytes(&self, data: &mut [u8], per_slot: usize) {
        self.0.refresh_all_bytes(data, per_slot)
    }
    fn refresh_all_bytes(&self, data: &mut [u8], per_slot: usize) {
        self.0.refresh_all_bytes(data, per_slot)
    }
    fn refresh_many_bytes(&self, data: &mut [&mut [u8]], per_slot: usize, _all: bool) {
        self.0.refresh_many_bytes(data, per_slot, true)
    }
    fn sum(&self, topology: &Topology, parts: &[f64]) -> f64 {
        self.0.sum(topology, parts)
    }
    fn max(&self, local: f64) -> f64 {
        self.0.max(local)
    }
    fn any(&self, local: bool) -> bool {
        self.0.any(local)
    }
    fn total(&self, local: u64) -> u64 {
        self.0.total(local)
    }
    fn union(&self, mine: Vec<Coord>) -> Vec<Coord> {
        self.0.union(mine)
    }
    fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>> {
        self.0.all_gather(mine)
    }
    fn level(&self, topology: &Topology, owner: Owners) -> Box<dyn Halo> {
        self.0.level(topology, owner)
    }
    fn refresh_records(&self, _all: bool, encode: Encode, decode: Decode) {
        self.0.refresh_records(true, encode, decode)
    }
    fn route(&self, out: Vec<(usize, Vec<u8>)>) -> Vec<(usize, Vec<u8>)> {
        self.0.route(out)
    }
    fn send_any(&self, out: Vec<(usize, Vec<u8>)>) -> Vec<(usize, Vec<u8>)> {
        self.0.send_any(out)
    }
}

/// One process holding every tile: all slots owned, nothing to exchange.
#[derive(Clone, Copy, Debug, Default)]
pub struct WholeGrid;

impl Halo for WholeGrid {
    fn owns(&self, _slot: usize) -> bool {
        true
    }

    fn rank(&self) -> (usize, usize) {
        (0, 1)
    }

    fn owner(&self, _t: Coord) -> usize {
        0
    }

    fn refresh_bytes(&self, _data: &mut [u8], _per_slot: usize) {}

    fn refresh_all_bytes(&self, _data: &mut [u8], _per_slot: usize) {}

    fn sum(&self, _topology: &Topology, parts: &[f64]) -> f64 {
        parts.iter().sum()
    }

    fn max(&self, local: f64) -> f64 {
        local
    }

    fn any(&self, local: bool) -> bool {
        local
    }

    fn total(&self, local: u64) -> u64 {
        local
    }

    fn union(&self, mut mine: Vec<Coord>) -> Vec<Coord> {
        mine.sort_unstable();
        mine.dedup();
        mine
    }

    fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>> {
        vec![mine.to_vec()]
    }

    fn level(&self, _topology: &Topology, _owner: Owners) -> Box<dyn Halo> {
        Box::new(WholeGrid)
    }

    fn refresh_records(&self, _all: bool, _encode: Encode, _decode: Decode) {}

    fn route(&self, out: Vec<(usize, Vec<u8>)>) -> Vec<(usize, Vec<u8>)> {
        out
    }

    fn send_any(&self, out: Vec<(usize, Vec<u8>)>) -> Vec<(usize, Vec<u8>)> {
        out
    }
}
