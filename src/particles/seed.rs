//! Keeping the particle band populated: escaped particles become ballistic and rejoin when they
//! land, particles too deep are dropped, and cells of the band are refilled to between n and 2n
//! particles (a cell the surface, the band's floor or a solid cuts: to its share of n) with
//! stratified, jittered seeds from the counter-based random stream, each placed only where no
//! particle is within position correction's contact distance (except in cells joining the
//! particle region, which are filled whole).

use super::share::Spill;
use super::{cell_of, rng, ObstacleField, Obstacles, Particles};
use crate::advect::{PositionClamp, VelocitySampler};
use crate::grid::{
    central_gradient, tile_of, tile_origin, voxel_coord, Field, Halo, Padded, Sampler, Topology,
    TILE_VOXELS,
};
use crate::vec3::{dot, norm};
use nalgebra::Matrix3;
use rayon::prelude::*;

/// Where the particles of a method live and how densely.
#[derive(Clone, Copy, Debug)]
pub struct SeedBand {
    /// Depth below the surface in metres (infinity: the whole liquid).
    pub depth: f32,
    /// Particles seeded per cell; cells keep between this and twice as many.
    pub per_cell: u32,
    /// Seed of the random stream.
    pub seed: u64,
    /// The step number (part of every draw's key).
    pub step: u64,
    /// Depth below the surface (m) above which no new particle is seeded: the surface layer is
    /// populated by advected particles only, so the surface the particles define cannot ratchet
    /// outwards through seeding (0 at the very start, when the whole band is filled).
    pub seed_below: f32,
    /// The domain's walls: φ is read at positions clamped to the wall cells' centres (Neumann),
    /// as beyond a wall lies no liquid cell, only the air background, and a read blending it in
    /// would call the outer half of every wall cell air (unseeded, or its particles escaped).
    pub walls: PositionClamp,
    /// Seeds less than this far below the surface (m) are snapped along the normal onto the
    /// particles' surface layer (EXNB-FLIP's Algorithm 2, step 3); 0 for none.
    pub snap: f32,
    /// Depth below the surface (m) above which no particle is seeded at the start or in cells
    /// joining the particle region: where the particle surface puts the surface back.
    pub margin: f32,
    /// Liquid about a cell across (a liquid cell that is a ridge of the distance, see
    /// `Resampling::thin_axes`), for which `margin` would leave no seed: `Some(skin)` seeds it,
    /// drawn in by the particle surface's sheet skin (m) along its thin axes; `None` leaves it
    /// without particles. Only the initial seeding sets it.
    pub thin: Option<f32>,
}

/// The fraction of n a thin cell full of liquid is seeded with at the start. `BallRule` reads a
/// sheet as its particles' count over n plus the sheet skin a side, so a full cell of n would read
/// a one-cell sheet 1.5 to 1.8 cells thick; five of eight read it 1.0 to 1.3 (nbflip: 1.05–1.28,
/// exnb 1.00–1.09 over 0.5 s of free fall), a half 0.7 to 1.0 and thinning.
const THIN_SHARE: f32 = 0.625;

/// What a resampling did.
#[derive(Clone, Copy, Debug, Default)]
pub struct ResampleStats {
    /// Particles added.
    pub added: usize,
    /// Particles removed for being too deep or too crowded.
    pub removed: usize,
    /// Liquid particles that escaped and became ballistic.
    pub escaped: usize,
    /// Ballistic particles that landed and rejoined.
    pub rejoined: usize,
}

/// Which cells may receive new particles: `None` for none (the level-set region of EXNB-FLIP),
/// `Some((heat, fresh))` otherwise: the heat seeds start with (ignored without heat), and whether
/// the cell is joining the particle region (then it is filled up to the surface, as at the start,
/// instead of leaving the surface layer to advected particles).
pub type SeedFilter<'a> = &'a (dyn Fn(usize, usize) -> Option<(f32, bool)> + Sync);

/// An escaping particle: position, velocity, heat and id (where carried).
type Escape = ([f32; 3], [f32; 3], Option<f32>, Option<u64>);

/// What resampling does to one tile: which particles stay, the escapes, the removals and the
/// seeds to add (position, velocity, heat).
#[derive(Default)]
struct TilePlan {
    keep: Vec<bool>,
    escaped: Vec<Escape>,
    removed: usize,
    seeds: Vec<([f32; 3], [f32; 3], f32)>,
}

/// Whether no particle (buckets as sorted by cell) is closer to `p` than `room` cells. `row` is
/// the tile's neighbour row, `origin` its first cell.
fn has_room(
    buckets: &[super::Bucket],
    row: &[u32; 27],
    origin: [i32; 3],
    p: [f32; 3],
    room: f32,
) -> bool {
    let clear = |o: [f32; 3]| {
        let e = [p[0] - o[0], p[1] - o[1], p[2] - o[2]];
        dot(e, e) >= room * room
    };
    // The seed's own cell first: where a particle blocks it, it is most often there.
    let home = &buckets[row[13] as usize];
    let own = home.cell_range(super::local_cell(p, origin));
    if !home.pos[own].iter().all(|&o| clear(o)) {
        return false;
    }
    super::visit_near(buckets, row, origin, p, room, |_, _, o| clear(o))
}

/// Updates the band: escapes, landings, removals and seeding. `phi` is the surface after this
/// step's update, `vel` the velocity new particles start with, `solid` the obstacles' node
/// distances, `h` the cell size in metres. `halo`'s owned tiles are resampled, reading their
/// neighbours' particles from the ghost buckets (refreshed here, emptied after); the counts are
/// every process's.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
pub fn resample(
    topology: &Topology,
    particles: &mut Particles,
    phi: &Field<f32>,
    vel: &[Field<f32>; 3],
    solid: Option<&Field<f32>>,
    band: SeedBand,
    h: f32,
    lifetime: f32,
    filter: SeedFilter,
    halo: &dyn Halo,
) -> ResampleStats {
    let mut stats = ResampleStats {
        rejoined: halo.total(rejoin(topology, particles, phi, &band.walls, halo) as u64) as usize,
        ..Default::default()
    };
    particles.refresh_ghosts(topology, halo);
    let n_min = band.per_cell as usize;
    let ctx = Resampling {
        topology,
        phi,
        vel,
        solid: solid.map(ObstacleField::new),
        band,
        h,
        filter,
        // A particle escapes once it is a cell outside the surface (spray is farther within a
        // step or two, while a particle at a convex corner sits up to a fraction of a cell
        // outside the smoothed particle surface and must keep supporting it). First seeds and
        // joining cells stop `band.margin` inside the surface, where the particle surface's
        // calibration (see `SurfaceOffset`) puts it back.
        escape: h,
        n_min,
        n_max: 2 * n_min,
        // Candidates are stratified over m³ sub-cells, m = ⌊n^⅓⌋ (2 × 2 × 2 for the default 8).
        strata: ((n_min as f32).cbrt() + 1e-3).floor().max(1.0) as usize,
        // A seed needs room: no particle closer than position correction's contact distance.
        room: 2.0 * particles.radius * super::correct::CONTACT,
    };
    // Per tile, from the buckets as they are (neighbours read, nothing written): which particles
    // stay, which escape, and the seeds to add.
    let buckets = &particles.buckets;
    let plans: Vec<TilePlan> = buckets
        .par_iter()
        .enumerate()
        .map_init(Padded::default, |pad, (s, _)| match halo.owns(s) {
            true => ctx.plan_tile(s, buckets, pad),
            false => TilePlan::default(),
        })
        .collect();
    let results = apply(topology, particles, plans);
    let mut spills = Vec::new();
    let (mut added, mut removed) = (0, 0);
    for (s, (a, r, escaped)) in results.into_iter().enumerate() {
        added += a;
        removed += r;
        let from = topology.coord(s);
        spills.extend(escaped.into_iter().map(|(pos, vel, heat, id)| Spill {
            from,
            pos,
            vel,
            heat,
            id,
        }));
    }
    stats.added = halo.total(added as u64) as usize;
    stats.removed = halo.total(removed as u64) as usize;
    stats.escaped = halo.total(spills.len() as u64) as usize;
    particles.drop_ghosts(halo);
    particles.spill(spills, lifetime, halo);
    stats
}

/// What every tile's resampling reads.
struct Resampling<'a> {
    topology: &'a Topology,
    phi: &'a Field<f32>,
    vel: &'a [Field<f32>; 3],
    solid: Option<ObstacleField<'a>>,
    band: SeedBand,
    h: f32,
    filter: SeedFilter<'a>,
    escape: f32,
    n_min: usize,
    n_max: usize,
    strata: usize,
    room: f32,
}

/// What seeding reads around one tile.
struct TileSeeding<'a> {
    origin: [i32; 3],
    ph: Sampler<'a>,
    sd: Option<Obstacles<'a>>,
    u: VelocitySampler<'a>,
    row: &'a [u32; 27],
    buckets: &'a [super::Bucket],
    walls: PositionClamp,
    depth: f32,
}

impl TileSeeding<'_> {
    /// Whether `p` lies outside the obstacles.
    fn clear_of_solid(&self, p: [f32; 3]) -> bool {
        self.sd.as_ref().is_none_or(|ob| ob.outside(&self.walls, p))
    }

    /// Whether `p` lies in the band below `top` (φ) and outside the obstacles.
    fn within(&self, p: [f32; 3], top: f32) -> bool {
        let d = self.ph.trilinear(self.walls.apply(p));
        d < top && d >= -self.depth && self.clear_of_solid(p)
    }
}

/// How one cell is seeded this step.
struct CellSeeds {
    c: [i32; 3],
    /// Particles it holds, and its share of n.
    have: usize,
    share: usize,
    /// The key of this step's stream in the cell.
    key: u64,
    /// Thin liquid at the start: the squeeze along the thin axes, and which they are.
    thin: Option<(f32, [bool; 3])>,
    /// φ below which seeds are placed.
    top: f32,
    /// The seeds' heat, and whether the cell is joining the particle region.
    heat: f32,
    fresh: bool,
}

impl Resampling<'_> {
    /// What resampling does to tile `s` (its φ read through `pad` when it holds many particles).
    fn plan_tile(&self, s: usize, buckets: &[super::Bucket], pad: &mut Padded) -> TilePlan {
        let b = &buckets[s];
        let mut ph = Sampler::new(self.phi, self.topology, s);
        if b.len() >= super::PADDED_FROM {
            ph = ph.through(pad);
        }
        let (mut plan, count) = self.classify(s, b, &ph);
        self.refill(s, buckets, &count, &mut plan, ph);
        plan
    }

    /// Classifies tile `s`'s particles (stay, escape, too deep, too crowded) and counts those
    /// that stay per cell.
    fn classify(
        &self,
        s: usize,
        b: &super::Bucket,
        ph: &Sampler,
    ) -> (TilePlan, [u16; TILE_VOXELS]) {
        let origin = tile_origin(self.topology.coord(s));
        let band = &self.band;
        let mut plan = TilePlan {
            keep: vec![true; b.len()],
            ..Default::default()
        };
        let mut count = [0u16; TILE_VOXELS];
        for i in 0..b.len() {
            let d = ph.trilinear(band.walls.apply(b.pos[i]));
            if d > self.escape {
                plan.keep[i] = false;
                let (heat, id) = (b.heat.get(i).copied(), b.id.get(i).copied());
                plan.escaped.push((b.pos[i], b.vel[i], heat, id));
            } else if d < -band.depth {
                plan.keep[i] = false;
                plan.removed += 1;
            } else {
                let c = super::local_cell(b.pos[i], origin);
                if count[c] as usize >= self.n_max {
                    plan.keep[i] = false;
                    plan.removed += 1;
                } else {
                    count[c] += 1;
                }
            }
        }
        (plan, count)
    }

    /// Adds to `plan` the seeds that bring tile `s`'s band cells up to their share of n (`ph`:
    /// φ around the tile).
    fn refill<'a>(
        &'a self,
        s: usize,
        buckets: &'a [super::Bucket],
        count: &[u16; TILE_VOXELS],
        plan: &mut TilePlan,
        ph: Sampler<'a>,
    ) {
        let (topology, band, h) = (self.topology, &self.band, self.h);
        let origin = tile_origin(topology.coord(s));
        let tile = TileSeeding {
            origin,
            ph,
            sd: self.solid.as_ref().map(|o| o.around(topology, s)),
            u: VelocitySampler::new(self.vel, topology, s),
            row: topology.neighbors(s),
            buckets,
            walls: band.walls,
            depth: band.depth,
        };
        let pt = self.phi.tile(s);
        for n in topology.active_mask(s).iter_ones() {
            let have = count[n] as usize;
            let centre = pt[n];
            // Only cells the band reaches (a cell's centre may sit just above the surface while
            // part of it is liquid).
            if have >= self.n_min || centre >= 0.5 * h || centre < -band.depth - h {
                continue;
            }
            let Some((heat, fresh)) = (self.filter)(s, n) else {
                continue;
            };
            // A cell joining the particle region is filled up to the surface, as at the start.
            let below = if fresh { 0.0 } else { band.seed_below };
            if centre >= 0.5 * h - below {
                continue;
            }
            let c = voxel_coord(origin, n);
            let cell = self.cell_seeds(&tile, c, have, centre, below, (heat, fresh));
            self.place_seeds(&tile, &cell, plan);
        }
    }

    /// How cell `c` (holding `have` particles, φ = `centre` at its centre, seeded no higher than
    /// `below` under the surface; `need`: the seeds' heat and whether the cell is joining) is
    /// seeded this step.
    fn cell_seeds(
        &self,
        tile: &TileSeeding,
        c: [i32; 3],
        have: usize,
        centre: f32,
        below: f32,
        (heat, fresh): (f32, bool),
    ) -> CellSeeds {
        let (band, h, n_min) = (&self.band, self.h, self.n_min);
        // The cell's share of n: how many of n stratified candidates lie inside the band and
        // outside obstacles. Filling only up to that share keeps the density uniform in cells
        // the surface, the band's floor or a solid cuts (a cell a quarter inside gets a
        // quarter of n), where filling to n would crowd the cut cell, and a crowded top layer
        // lifts the particle surface. The share is drawn from a stream keyed by the cell
        // alone, so it does not fluctuate from step to step (filling up to a fluctuating share
        // would ratchet up to its largest draw).
        let top = -band.margin.max(below);
        let share_key = rng::cell_key(band.seed, u64::MAX, c);
        // Thin liquid at the start: the margin would leave it without particles, and the
        // particle surface (the grid eroded under it) would lose it in the first step. Its
        // cell gets the share its centre's level set gives it, spread over the cell drawn in
        // by the sheet skin along the thin axes, which `BallRule`'s sheet reading adds back.
        let thin = band
            .thin
            .filter(|_| centre < 0.0)
            .map(|skin| (1.0 - skin / h, self.thin_axes(&tile.ph, c)))
            .filter(|(_, axes)| axes.iter().any(|&a| a));
        let share = match thin {
            Some(_) => {
                (THIN_SHARE * n_min as f32 * (0.5 - centre / h).clamp(0.0, 1.0)).round() as usize
            }
            None => (0..n_min)
                .filter(|&k| tile.within(stratified(share_key, k, c, self.strata), top))
                .count(),
        };
        CellSeeds {
            c,
            have,
            share,
            key: rng::cell_key(band.seed, band.step, c),
            thin,
            top,
            heat,
            fresh,
        }
    }

    /// Adds to `plan` the seeds of one cell: candidates from this step's stream until the cell
    /// holds its share.
    fn place_seeds(&self, tile: &TileSeeding, cell: &CellSeeds, plan: &mut TilePlan) {
        let (band, h) = (&self.band, self.h);
        let c = cell.c;
        let candidate = |k: usize| {
            let p = stratified(cell.key, k, c, self.strata);
            match cell.thin {
                Some((squeeze, axes)) => std::array::from_fn(|a| {
                    let o = c[a] as f32;
                    if axes[a] {
                        o + (p[a] - o) * squeeze
                    } else {
                        p[a]
                    }
                }),
                None => p,
            }
        };
        let valid = |p: [f32; 3]| match cell.thin {
            Some(_) => tile.clear_of_solid(p),
            None => tile.within(p, cell.top),
        };
        // Four tries per missing particle. A cell short of its share only because particles
        // drifted to a neighbour has no hole for a seed; filling it anyway while the neighbour
        // keeps its surplus (up to 2n) would raise the density step after step (a `flip` pool at
        // rest: +10 % particles in 0.6 s). Most cells are short by one or two, and a random
        // point among n particles finds room about one time in seventy: 4n tries each spent
        // 40 % of the resampling to add 2 % more particles.
        let (share, have) = (cell.share, cell.have);
        let mut made = have;
        let mut k = 0;
        while made < share && k < 4 * (share - have) {
            let p = candidate(k);
            k += 1;
            if !valid(p) {
                continue;
            }
            let p = match cell.thin {
                Some(_) => p,
                None => {
                    let sd = tile.sd.as_ref();
                    snap_to_layer(&tile.ph, sd, band, p, tile.origin, band.margin, h)
                }
            };
            // Particles never enter the outer half of a wall cell (the position clamp), so a
            // seed drawn there is placed where advection would put it, and must find room
            // there: unclamped, wall cells would lose their seeds to the clamp plane every step,
            // and be refilled.
            let p = band.walls.apply(p);
            // A joining cell is filled whole, as at the start: checked for room against the
            // particles next to it, its seeds would leave gaps along the seam (the exnb dam
            // break, uncorrected, swells by 16 % in a second instead of 9 %).
            if !cell.fresh && !has_room(tile.buckets, tile.row, tile.origin, p, self.room) {
                continue;
            }
            plan.seeds.push((p, tile.u.at(p), cell.heat));
            made += 1;
        }
    }

    /// The axes across which cell `c` is a ridge of the distance: air on both sides, and φ
    /// bending by a cell or more across it (2Δx across a sheet a cell or less thick, about zero
    /// where a smooth surface's top cell merely dips under it). There the liquid is no more than
    /// about a cell across: a sheet across one axis, a drop across all three.
    fn thin_axes(&self, ph: &Sampler, c: [i32; 3]) -> [bool; 3] {
        let at = |q: [f32; 3]| ph.trilinear(self.band.walls.apply(q));
        let centre = at(c.map(|v| v as f32));
        std::array::from_fn(|a| {
            let side = |d: f32| {
                let mut q = c.map(|v| v as f32);
                q[a] += d;
                at(q)
            };
            let (lo, hi) = (side(-1.0), side(1.0));
            lo >= 0.0 && hi >= 0.0 && lo + hi - 2.0 * centre >= self.h
        })
    }
}

/// Applies every tile's plan to its bucket; returns per tile the particles added, removed and
/// escaped.
fn apply(
    topology: &Topology,
    particles: &mut Particles,
    plans: Vec<TilePlan>,
) -> Vec<(usize, usize, Vec<Escape>)> {
    let with_heat = particles.with_heat;
    let id = particles.new_id();
    particles
        .buckets
        .par_iter_mut()
        .zip(plans)
        .enumerate()
        .map(|(s, (b, plan))| {
            let added = plan.seeds.len();
            if plan.keep.iter().any(|k| !k) {
                b.retain_indices(|i| plan.keep[i]);
            }
            for (p, v, heat) in plan.seeds {
                b.push(p, v, Matrix3::zeros(), with_heat.then_some(heat), id);
            }
            if added > 0 || plan.removed > 0 || !plan.escaped.is_empty() {
                b.sort_by_cell(tile_origin(topology.coord(s)));
            }
            (added, plan.removed, plan.escaped)
        })
        .collect()
}

/// The paper snaps seeds within `band.snap` of the surface onto it along the normal, so that a
/// region turning to particles starts with its surface where the level set had it. EXNB-FLIP's
/// particle surface sits `margin` (half a cell: it always uses `SurfaceOffset::HalfCell`) outside
/// its outermost particles, so the layer to snap onto is φ = −margin: seeds between it and
/// `band.snap` below the surface move up onto it (two Newton steps along ∇φ, each at most
/// `band.snap` long). A move is clamped to the seed's tile (a seed whose layer lies in the next
/// tile stops at the tile's face) and kept only if it ends inside the band and outside obstacles;
/// otherwise the seed stays where it was. Only seeds below −margin exist, so a `snap` of half a
/// cell or less snaps nothing.
/// Snapping onto φ = 0 instead put the surface half a cell too high every time a cell joined,
/// and the liquid ratcheted outwards (+260 % in a simulated second).
fn snap_to_layer(
    ph: &Sampler,
    solid: Option<&Obstacles>,
    band: &SeedBand,
    p: [f32; 3],
    origin: [i32; 3],
    margin: f32,
    h: f32,
) -> [f32; 3] {
    let phi_at = |q: [f32; 3]| ph.trilinear(band.walls.apply(q));
    if phi_at(p) < -band.snap {
        return p;
    }
    let mut q = p;
    for _ in 0..2 {
        let d = phi_at(q);
        let g = central_gradient(q, phi_at);
        let len = norm(g);
        if len <= 0.0 {
            return p;
        }
        // Cells to move along the unit normal (φ changes by `len` metres per cell along it).
        let cap = band.snap / h;
        let step = ((-margin - d) / len).clamp(-cap, cap);
        for a in 0..3 {
            let lo = origin[a] as f32 - 0.5;
            q[a] = (q[a] + step * g[a] / len).clamp(lo, lo + 7.999);
        }
    }
    let inside = phi_at(q) < 0.0 && phi_at(q) >= -band.depth;
    let clear = solid.is_none_or(|ob| ob.outside(&band.walls, q));
    if inside && clear {
        q
    } else {
        p
    }
}

/// The `k`-th candidate position of a stream in cell `c`: uniform within sub-cell k mod m³ of the
/// cell's m × m × m strata (cell-centred index space).
fn stratified(key: u64, k: usize, c: [i32; 3], m: usize) -> [f32; 3] {
    let st = k % (m * m * m);
    let sub = [st / (m * m), (st / m) % m, st % m];
    std::array::from_fn(|a| {
        let u = rng::uniform(key, 3 * k as u64 + a as u64);
        c[a] as f32 + (sub[a] as f32 + u) / m as f32 - 0.5
    })
}

/// Ballistic particles that are inside the liquid again rejoin the buckets. The spray is grouped by
/// tile first, so each tile is looked up once.
fn rejoin(
    topology: &Topology,
    particles: &mut Particles,
    phi: &Field<f32>,
    walls: &PositionClamp,
    halo: &dyn Halo,
) -> usize {
    let spray = &mut particles.spray;
    if spray.is_empty() {
        return 0;
    }
    let tiles: Vec<[i32; 3]> = spray.pos.iter().map(|&p| tile_of(cell_of(p))).collect();
    let mut order: Vec<usize> = (0..spray.len()).collect();
    order.sort_by_key(|&i| (tiles[i], i));
    let mut back = vec![false; spray.len()];
    let mut i = 0;
    while i < order.len() {
        let t = tiles[order[i]];
        let mut j = i;
        while j < order.len() && tiles[order[j]] == t {
            j += 1;
        }
        // A rank holds the spray over the tiles it owns (`Particles::route_spray`).
        if let Some(s) = topology.slot(t).filter(|&s| halo.owns(s)) {
            let ph = Sampler::new(phi, topology, s);
            let mut landed = false;
            for &k in &order[i..j] {
                if ph.trilinear(walls.apply(spray.pos[k])) < 0.0 {
                    back[k] = true;
                    landed = true;
                    let (heat, id) = (spray.heat.get(k).copied(), spray.id.get(k).copied());
                    let (p, v) = (spray.pos[k], spray.vel[k]);
                    particles.buckets[s].push(p, v, Matrix3::zeros(), heat, id);
                }
            }
            // Keep the cell runs whole: seeding looks for room among them.
            if landed {
                particles.buckets[s].sort_by_cell(tile_origin(t));
            }
        }
        i = j;
    }
    let n = back.iter().filter(|&&b| b).count();
    if n > 0 {
        spray.retain_indices(|i| !back[i]);
    }
    n
}
