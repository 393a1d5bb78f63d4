//! APIC particles in per-tile buckets (structure of arrays), so transfers run in parallel over
//! tiles with no atomics and no global sort. A tile without particles costs an empty bucket.
//! Ballistic (escaped) particles live in a separate spray list: they follow gravity only, away from
//! the grid.
//!
//! Positions are in cell-centred index space (cell (i,j,k)'s centre at (i,j,k); the cell covers
//! [i − ½, i + ½)), velocities in m/s, the affine matrix C (APIC) in m/s per cell.

mod advect;
mod correct;
mod obstacles;
pub mod rng;
mod seed;
mod share;
mod spray;

pub use advect::{advect_liquid, advect_spray, leave_through_open_faces, PADDED_FROM};
pub use correct::correct_positions;
pub use obstacles::{ObstacleField, Obstacles};
pub use seed::{resample, ResampleStats, SeedBand, SeedFilter};
pub use spray::{Spray, SprayKey};

use crate::grid::{tile_of, Coord, Halo, Remap, Topology, NO_SLOT, TILE_VOXELS};
use nalgebra::Matrix3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The particles of one tile, sorted by cell so neighbour queries can find a cell's particles.
#[derive(Clone, Debug, Default)]
pub struct Bucket {
    /// Positions (cell-centred index space).
    pub pos: Vec<[f32; 3]>,
    /// Velocities (m/s).
    pub vel: Vec<[f32; 3]>,
    /// APIC affine matrices: row a is the gradient of velocity component a, in m/s per cell.
    pub affine: Vec<Matrix3<f32>>,
    /// Heat γ_p (EXNB-FLIP only; empty otherwise).
    pub heat: Vec<f32>,
    /// Ids (when frames write particles; empty otherwise). [`NEW_ID`] until
    /// [`Particles::assign_ids`] numbers the particles made in a step.
    pub id: Vec<u64>,
    /// Start of each cell's run of particles after `sort_by_cell` (513 entries, or empty).
    pub cell_start: Vec<u32>,
}

impl Bucket {
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.pos.len()
    }

    /// Whether the bucket is empty.
    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// Appends a particle; `heat` and `id` where the run carries them.
    pub fn push(
        &mut self,
        pos: [f32; 3],
        vel: [f32; 3],
        affine: Matrix3<f32>,
        heat: Option<f32>,
        id: Option<u64>,
    ) {
        self.pos.push(pos);
        self.vel.push(vel);
        self.affine.push(affine);
        if let Some(h) = heat {
            self.heat.push(h);
        }
        if let Some(i) = id {
            self.id.push(i);
        }
    }

    /// Appends a copy of particle `i` of `from`, with whatever it carries.
    pub fn push_from(&mut self, from: &Bucket, i: usize) {
        let (heat, id) = (from.heat.get(i).copied(), from.id.get(i).copied());
        self.push(from.pos[i], from.vel[i], from.affine[i], heat, id);
    }

    /// Keeps the particles for which `keep(i)` holds, in order.
    pub fn retain_indices(&mut self, keep: impl Fn(usize) -> bool) {
        let with_heat = !self.heat.is_empty();
        let with_ids = !self.id.is_empty();
        // Those before the first removed particle stay where they are.
        let Some(first) = (0..self.pos.len()).find(|&i| !keep(i)) else {
            self.cell_start.clear();
            return;
        };
        let mut w = first;
        for i in first + 1..self.pos.len() {
            if keep(i) {
                self.pos[w] = self.pos[i];
                self.vel[w] = self.vel[i];
                self.affine[w] = self.affine[i];
                if with_heat {
                    self.heat[w] = self.heat[i];
                }
                if with_ids {
                    self.id[w] = self.id[i];
                }
                w += 1;
            }
        }
        self.truncate(w);
    }

    fn truncate(&mut self, n: usize) {
        self.pos.truncate(n);
        self.vel.truncate(n);
        self.affine.truncate(n);
        self.heat.truncate(n);
        self.id.truncate(n);
        self.cell_start.clear();
    }

    /// Orders the particles by the cell they are in (a counting sort, stable) and records each
    /// cell's run. `origin` is the tile's first cell.
    pub fn sort_by_cell(&mut self, origin: Coord) {
        let n = self.pos.len();
        let mut count = [0u32; TILE_VOXELS + 1];
        let cells: Vec<u16> = self
            .pos
            .iter()
            .map(|p| local_cell(*p, origin) as u16)
            .collect();
        for &c in &cells {
            count[c as usize + 1] += 1;
        }
        for i in 0..TILE_VOXELS {
            count[i + 1] += count[i];
        }
        self.cell_start.clear();
        self.cell_start.extend_from_slice(&count);
        let sorted = cells.windows(2).all(|w| w[0] <= w[1]);
        if sorted {
            // Capacity follows the particles, not the bucket's history, so that the memory
            // statistics of a resumed run (whose buckets are restored to their lengths) match
            // an uninterrupted one's.
            if self.pos.capacity() != n {
                self.pos.shrink_to_fit();
                self.vel.shrink_to_fit();
                self.affine.shrink_to_fit();
                self.heat.shrink_to_fit();
                self.id.shrink_to_fit();
            }
            return;
        }
        let mut next = count;
        let mut order = vec![0u32; n];
        for (i, &c) in cells.iter().enumerate() {
            order[next[c as usize] as usize] = i as u32;
            next[c as usize] += 1;
        }
        let permute = |v: &mut Vec<[f32; 3]>| {
            let old = std::mem::take(v);
            v.extend(order.iter().map(|&i| old[i as usize]));
        };
        permute(&mut self.pos);
        permute(&mut self.vel);
        let old = std::mem::take(&mut self.affine);
        self.affine.extend(order.iter().map(|&i| old[i as usize]));
        if !self.heat.is_empty() {
            let old = std::mem::take(&mut self.heat);
            self.heat.extend(order.iter().map(|&i| old[i as usize]));
        }
        if !self.id.is_empty() {
            let old = std::mem::take(&mut self.id);
            self.id.extend(order.iter().map(|&i| old[i as usize]));
        }
    }

    /// The particles of local cell `n` (after `sort_by_cell`).
    #[inline]
    pub fn cell_range(&self, n: usize) -> std::ops::Range<usize> {
        self.cells_range(n, n)
    }

    /// The particles of local cells `first..=last` (consecutive offsets, after `sort_by_cell`).
    #[inline]
    pub fn cells_range(&self, first: usize, last: usize) -> std::ops::Range<usize> {
        if self.cell_start.is_empty() {
            return 0..0;
        }
        self.cell_start[first] as usize..self.cell_start[last + 1] as usize
    }

    /// Allocated bytes.
    pub fn memory_bytes(&self) -> usize {
        self.pos.capacity() * 12
            + self.vel.capacity() * 12
            + self.affine.capacity() * 36
            + self.heat.capacity() * 4
            + self.id.capacity() * 8
            + self.cell_start.capacity() * 4
    }
}

/// The id of a particle made in the current step, until [`Particles::assign_ids`] numbers it.
pub const NEW_ID: u64 = u64::MAX;

/// What particles carry beside position, velocity and C.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Attributes {
    /// Heat γ_p (EXNB-FLIP).
    pub heat: bool,
    /// An id, the same in every frame a particle lives (when frames write particles, so a
    /// renderer can follow points across frames for motion blur and retiming).
    pub ids: bool,
}

/// The cell containing a position.
#[inline]
pub fn cell_of(p: [f32; 3]) -> Coord {
    [
        crate::grid::floor_i32(p[0] + 0.5),
        crate::grid::floor_i32(p[1] + 0.5),
        crate::grid::floor_i32(p[2] + 0.5),
    ]
}

/// Visits the particles that may lie within `reach` cells of `p`: those of the cells (of the 27
/// around `p`'s cell) that the box p ± reach overlaps, seen from the tile whose first cell is
/// `origin` and whose neighbour row is `row` (buckets sorted by cell). `f(slot, index, position)`
/// is called in a fixed order (cells in x, y, z order, then bucket order), and the visit stops as
/// soon as `f` returns false. Returns whether every particle was visited. At half a cell of reach
/// this is 8 cells, not 27; the box is widened by a hair so that rounding never drops a cell.
#[inline]
pub(crate) fn visit_near(
    buckets: &[Bucket],
    row: &[u32; 27],
    origin: Coord,
    p: [f32; 3],
    reach: f32,
    f: impl FnMut(usize, usize, [f32; 3]) -> bool,
) -> bool {
    visit_near_after(buckets, row, origin, p, reach, (usize::MAX, 0), f)
}

/// [`visit_near`] without the particles of slot `after.0` up to index `after.1` (inclusive):
/// a pass over a bucket's pairs sees each pair within the bucket once.
#[inline]
pub(crate) fn visit_near_after(
    buckets: &[Bucket],
    row: &[u32; 27],
    origin: Coord,
    p: [f32; 3],
    reach: f32,
    after: (usize, usize),
    mut f: impl FnMut(usize, usize, [f32; 3]) -> bool,
) -> bool {
    let c = cell_of(p);
    let r = reach + 1e-3;
    let lo = cell_of([p[0] - r, p[1] - r, p[2] - r]);
    let hi = cell_of([p[0] + r, p[1] + r, p[2] + r]);
    let span = |a: usize| (lo[a] - c[a]).max(-1)..=(hi[a] - c[a]).min(1);
    let (z0, z1) = span(2).into_inner();
    for dx in span(0) {
        for dy in span(1) {
            // The cells of a column along z are consecutive in a bucket sorted by cell: one run
            // per tile the column crosses (in the same order as cell by cell).
            let (x, y) = (c[0] + dx - origin[0], c[1] + dy - origin[1]);
            let mut z = c[2] + z0 - origin[2];
            let end = c[2] + z1 - origin[2];
            while z <= end {
                let last = end.min((z & !7) + 7);
                let t = row[crate::grid::neighbor_index([x >> 3, y >> 3, z >> 3])];
                if t != NO_SLOT {
                    let nb = &buckets[t as usize];
                    let mut run = nb.cells_range(
                        crate::grid::voxel_offset([x, y, z]),
                        crate::grid::voxel_offset([x, y, last]),
                    );
                    if t as usize == after.0 {
                        run.start = run.start.max(after.1 + 1);
                    }
                    for j in run {
                        if !f(t as usize, j, nb.pos[j]) {
                            return false;
                        }
                    }
                }
                z = last + 1;
            }
        }
    }
    true
}

/// The buckets of the new slots of `remap`, taken from `old` (empty for new tiles).
fn follow(remap: &Remap, old: &mut [Bucket]) -> Vec<Bucket> {
    (remap.old_slot.iter())
        .map(|&o| match o {
            NO_SLOT => Bucket::default(),
            o => std::mem::take(&mut old[o as usize]),
        })
        .collect()
}

/// The tile a particle of slot `from` at `p` is in, and its slot (`None`: not an active tile).
/// Most particles that leave a tile enter a neighbour: the table answers without hashing.
#[inline]
fn destination(topology: &Topology, from: usize, p: [f32; 3]) -> (Coord, Option<usize>) {
    let t = tile_of(cell_of(p));
    let home = topology.coord(from);
    let d = [t[0] - home[0], t[1] - home[1], t[2] - home[2]];
    let slot = if d.iter().all(|v| (-1..=1).contains(v)) {
        topology.neighbor(from, d)
    } else {
        topology.slot(t)
    };
    (t, slot)
}

/// Offset of a position's cell inside the tile whose first cell is `origin`, clamped into it.
#[inline]
pub fn local_cell(p: [f32; 3], origin: Coord) -> usize {
    let c = cell_of(p);
    let l = [
        (c[0] - origin[0]).clamp(0, 7),
        (c[1] - origin[1]).clamp(0, 7),
        (c[2] - origin[2]).clamp(0, 7),
    ];
    ((l[0] << 6) | (l[1] << 3) | l[2]) as usize
}

/// All particles of a simulation.
#[derive(Clone, Debug, Default)]
pub struct Particles {
    /// One bucket per slot of the grid's topology.
    pub buckets: Vec<Bucket>,
    /// Ballistic particles.
    pub spray: Spray,
    /// Whether particles carry heat (EXNB-FLIP).
    pub with_heat: bool,
    /// Whether particles carry ids.
    pub with_ids: bool,
    /// The id the next particle made gets (the same on every process).
    pub next_id: u64,
    /// Particle radius in cells (for position correction and the particle surface).
    pub radius: f32,
    /// Particles this process sent to another since it started (a distributed run's migration).
    pub sent: u64,
    /// Spills so far (the same count on every rank): the first part of the spray's order keys.
    pub spills: u64,
}

impl Particles {
    /// No particles, with buckets for every tile of `topology`.
    pub fn new(topology: &Topology, carry: Attributes, per_cell: u32) -> Self {
        Particles {
            buckets: vec![Bucket::default(); topology.len()],
            spray: Spray::default(),
            with_heat: carry.heat,
            with_ids: carry.ids,
            next_id: 0,
            radius: 0.5 / (per_cell as f32).cbrt(),
            sent: 0,
            spills: 0,
        }
    }

    /// What these particles carry.
    pub fn attributes(&self) -> Attributes {
        Attributes {
            heat: self.with_heat,
            ids: self.with_ids,
        }
    }

    /// The id a particle made now gets until [`Particles::assign_ids`] (`None` without ids).
    pub fn new_id(&self) -> Option<u64> {
        self.with_ids.then_some(NEW_ID)
    }

    /// Numbers the particles made since the last call ([`NEW_ID`]): consecutive ids from
    /// `next_id`, tile by tile in the order of the tiles' coordinates and in bucket order within
    /// a tile, so the ids do not depend on the thread count or on how tiles are shared among
    /// processes. Collective.
    pub fn assign_ids(&mut self, topology: &Topology, halo: &dyn Halo) {
        if !self.with_ids {
            return;
        }
        let fresh = |b: &Bucket| b.id.iter().filter(|&&i| i == NEW_ID).count() as u64;
        let mine: Vec<(Coord, u64)> = (self.buckets.iter().enumerate())
            .filter(|(s, b)| halo.owns(*s) && !b.is_empty())
            .map(|(s, b)| (topology.coord(s), fresh(b)))
            .filter(|(_, n)| *n > 0)
            .collect();
        let mut all = if halo.is_distributed() {
            let mut bytes = Vec::with_capacity(20 * mine.len());
            for (c, n) in &mine {
                for v in c {
                    bytes.extend_from_slice(&v.to_le_bytes());
                }
                bytes.extend_from_slice(&n.to_le_bytes());
            }
            let mut all = Vec::new();
            for part in halo.all_gather(&bytes) {
                for r in part.chunks_exact(20) {
                    let i = |k: usize| i32::from_le_bytes(r[4 * k..4 * k + 4].try_into().unwrap());
                    let n = u64::from_le_bytes(r[12..20].try_into().unwrap());
                    all.push(([i(0), i(1), i(2)], n));
                }
            }
            all
        } else {
            mine
        };
        all.sort_unstable_by_key(|r| r.0);
        let mut next = self.next_id;
        for (c, n) in all {
            if let Some(s) = topology.slot(c).filter(|&s| halo.owns(s)) {
                for id in self.buckets[s].id.iter_mut().filter(|i| **i == NEW_ID) {
                    *id = next;
                    next += 1;
                }
            } else {
                next += n;
            }
        }
        self.next_id = next;
    }

    /// Particles per cell the seeding aims at (from the radius, r = ½ n^(−⅓)).
    pub fn per_cell_density(&self) -> f32 {
        (0.5 / self.radius).powi(3)
    }

    /// Liquid (non-ballistic) particles.
    pub fn liquid_count(&self) -> usize {
        self.buckets.iter().map(|b| b.len()).sum()
    }

    /// Whether every particle's position, velocity and affine matrix is finite.
    pub fn all_finite(&self) -> bool {
        let fin = |v: &[[f32; 3]]| v.iter().flatten().all(|x| x.is_finite());
        self.buckets.par_iter().all(|b| {
            fin(&b.pos) && fin(&b.vel) && b.affine.iter().all(|m| m.iter().all(|x| x.is_finite()))
        }) && fin(&self.spray.pos)
            && fin(&self.spray.vel)
    }

    /// Ballistic particles.
    pub fn ballistic_count(&self) -> usize {
        self.spray.len()
    }

    /// Allocated bytes.
    pub fn memory_bytes(&self) -> usize {
        self.buckets.iter().map(|b| b.memory_bytes()).sum::<usize>()
            + self.buckets.capacity() * std::mem::size_of::<Bucket>()
            + self.spray.memory_bytes()
    }

    /// Follows a topology change on one process: kept tiles keep their bucket; particles of
    /// released tiles join the spray (they are no longer inside the band, so they are escaping).
    pub fn remap(&mut self, remap: &Remap, lifetime: f32) {
        let mut old = std::mem::take(&mut self.buckets);
        let mut kept = vec![false; old.len()];
        for &o in remap.old_slot.iter().filter(|&&o| o != NO_SLOT) {
            kept[o as usize] = true;
        }
        self.buckets = follow(remap, &mut old);
        // In the old slots' order (one process: no other order to agree with).
        let mut spills = Vec::new();
        for (_, b) in old.iter().enumerate().filter(|(s, _)| !kept[*s]) {
            spills.extend((0..b.len()).map(|i| share::Spill::of([0; 3], b, i)));
        }
        self.spill(spills, lifetime, &crate::grid::WholeGrid);
    }

    /// Moves every particle to the bucket of the tile it is now in. Particles whose tile is not
    /// active become ballistic. Order is deterministic: destination buckets receive arrivals in
    /// slot order of their origin.
    pub fn migrate(&mut self, topology: &Topology, lifetime: f32, halo: &dyn Halo) {
        if halo.is_distributed() {
            return self.migrate_shared(topology, lifetime, halo);
        }
        // Split each bucket into stayers and leavers, in parallel.
        let leavers: Vec<Bucket> = self
            .buckets
            .par_iter_mut()
            .enumerate()
            .map(|(s, b)| {
                let home = topology.coord(s);
                let mut out = Bucket::default();
                b.retain_or_move(|p| tile_of(cell_of(p)) == home, &mut out);
                out
            })
            .collect();
        let mut spills = Vec::new();
        for (from, b) in leavers.into_iter().enumerate() {
            for i in 0..b.len() {
                match destination(topology, from, b.pos[i]).1 {
                    Some(d) => self.buckets[d].push_from(&b, i),
                    None => spills.push(share::Spill::of(topology.coord(from), &b, i)),
                }
            }
        }
        self.spill(spills, lifetime, halo);
        self.sort_buckets(topology);
    }

    /// Sorts every bucket by cell (after any change of membership).
    pub fn sort_buckets(&mut self, topology: &Topology) {
        self.buckets
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, b)| b.sort_by_cell(crate::grid::tile_origin(topology.coord(s))));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::{tile_origin, Topology};
    use crate::vec3::dot;

    /// The narrowed visit finds every particle within its reach, in the order a full scan of the
    /// 27 cells finds them, for reaches below and above half a cell and for positions near cell
    /// and tile faces.
    #[test]
    fn visit_near_finds_every_particle_within_reach() {
        let topo = Topology::from_tiles(
            (0..2).flat_map(|x| (0..2).flat_map(move |y| (0..2).map(move |z| [x, y, z]))),
        );
        let mut particles = Particles::new(&topo, Attributes::default(), 8);
        let draw = |k: u64| rng::uniform(rng::mix(7), k) * 16.0 - 0.5;
        for i in 0..20_000u64 {
            let p = [draw(3 * i), draw(3 * i + 1), draw(3 * i + 2)];
            let s = topo.slot(tile_of(cell_of(p))).unwrap();
            particles.buckets[s].push(p, [0.0; 3], Matrix3::zeros(), None, None);
        }
        particles.sort_buckets(&topo);
        let b = &particles.buckets;
        for s in 0..topo.len() {
            let (row, origin) = (topo.neighbors(s), tile_origin(topo.coord(s)));
            for &p in b[s].pos.iter().step_by(97) {
                for reach in [0.1f32, 0.5, 0.99] {
                    // The reference: every particle of the 27 cells around p's cell.
                    let c = cell_of(p);
                    let mut full = Vec::new();
                    for k in 0..27 {
                        let d = [k / 9 - 1, k / 3 % 3 - 1, k % 3 - 1];
                        let l = std::array::from_fn(|a| c[a] + d[a] - origin[a]);
                        let t = row[crate::grid::neighbor_index(l.map(|v: i32| v >> 3))];
                        if t != NO_SLOT {
                            let cells = b[t as usize].cell_range(crate::grid::voxel_offset(l));
                            full.extend(cells.map(|j| (t as usize, j)));
                        }
                    }
                    let near = |q: [f32; 3]| {
                        let e = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
                        dot(e, e) < reach * reach
                    };
                    full.retain(|&(t, j)| near(b[t].pos[j]));
                    let mut seen = Vec::new();
                    visit_near(b, row, origin, p, reach, |t, j, q| {
                        if near(q) {
                            seen.push((t, j));
                        }
                        true
                    });
                    assert_eq!(seen, full, "p {p:?}, reach {reach}");
                    assert!(!full.is_empty(), "a particle is within reach of itself");
                }
            }
        }
    }
}

/// Where the particle surface sits relative to its outermost particles, which fixes the ball
/// radius r̄ and how close to the surface seeds are placed. A scene choice, `particles.surface`:
/// each calibration trades one bias of the kernel-mean surface against another (measured in
/// `tests/particles.rs` and `docs/limits.md`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SurfaceOffset {
    /// r̄ = half a cell diagonal (plus 1 %), so that even a lone particle's ball holds a cell
    /// centre and is never overlooked by the grid (as mantaflow's NB-FLIP does). A uniform
    /// half-space of particles then has its surface about half a cell beyond the outermost
    /// particles, and seeds stay half a cell under the surface to match. Sharp convex features
    /// keep their volume best (a cube's edges −0.6 % on the first step). Sheets are given
    /// their particles' thickness plus a quarter cell a side (`sheet_skin`): the half cell
    /// that a flat surface keeps would be created anew with every unit of splash area.
    #[default]
    HalfCell,
    /// r̄ = 0.53 cells, which puts the surface of a uniformly seeded half-space on its boundary
    /// (0.49 for a continuum; 0.53 measured with the stratified seeds: a pool at rest moves
    /// < 0.1 % in its first step), and seeds fill up to the surface, so sheets hold exactly
    /// their particles. Splashes gain less still (the obstacle course +3.7 % instead of +9.4 %
    /// in 0.4 s without the controller); convex features are rounded more (−1.8 % on a cube's
    /// first step), and the band carries ~25 % more particles. NB-FLIP and full FLIP only:
    /// EXNB-FLIP's particle region ends inside the liquid, where the tighter ball rounds it
    /// away.
    None,
}

impl SurfaceOffset {
    /// The ball radius r̄ in cells.
    pub fn radius(self) -> f32 {
        match self {
            SurfaceOffset::HalfCell => 0.5 * 1.732_050_8 * 1.01,
            SurfaceOffset::None => 0.53,
        }
    }

    /// What a sheet's ball adds to its particles' half-thickness (cells; see `BallRule`).
    /// `None`: 0, a sheet is exactly as thick as its particles. `HalfCell`: a quarter cell,
    /// halfway between the 0 that suits a stretched sheet (its particles are all the liquid
    /// there is) and the half cell of particle-free liquid that a slab seeded at rest has on
    /// each side. Measured on the obstacle course (64, 0.4 s, no controller), nbflip / exnb:
    /// a quarter cell +9.4 / +5.0 %, a half cell (nothing read) +49 / +45 %.
    pub fn sheet_skin(self) -> f32 {
        match self {
            SurfaceOffset::HalfCell => 0.25,
            SurfaceOffset::None => 0.0,
        }
    }

    /// How far under the surface (cells) the first seeding and cells joining the particle region
    /// stop: where this calibration puts the surface back.
    pub fn seed_margin(self) -> f32 {
        match self {
            SurfaceOffset::HalfCell => 0.5,
            SurfaceOffset::None => 0.0,
        }
    }
}

/// `[particles]`: APIC particles of the particle methods.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ParticleParams {
    /// Depth of the particle band below the surface, in cells (NB-FLIP's R).
    pub band: u32,
    /// Particles seeded per cell; resampling keeps between this and twice as many.
    pub per_cell: u32,
    /// Seconds a ballistic (escaped) particle lives before it is removed.
    pub ballistic_lifetime: f64,
    /// Push overlapping particles apart (section 3.2.2) with the Jacobian velocity correction.
    pub position_correction: bool,
    /// Seed of the deterministic random stream used for jittered seeding.
    pub seed: u64,
    /// The longest RK2 substep of a particle's path through a step's velocity, in cells: a
    /// particle that travels further takes as many equal substeps as keep each this short.
    pub substep_cells: f64,
    /// Where the particle surface sits: `half_cell` beyond the outermost particles, or `none`,
    /// on them (sheets hold exactly their particles, convex edges are rounded more; not for
    /// `exnb`).
    pub surface: SurfaceOffset,
}

impl Default for ParticleParams {
    fn default() -> Self {
        ParticleParams {
            band: 3,
            per_cell: 8,
            ballistic_lifetime: 0.5,
            position_correction: true,
            seed: 1,
            substep_cells: 1.0,
            surface: SurfaceOffset::HalfCell,
        }
    }
}
