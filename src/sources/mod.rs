//! Liquid entering and leaving a shot. A source fills its shape with liquid moving at its
//! velocity while it acts, or emits a given volume per second through it; a drain opens the level
//! set inside its shape and deletes the particles there. Each works only on the tiles its shape
//! covers, listed once when the simulation is built; a scene without sources or drains has none
//! of this.

use crate::grid::{tile_origin, tile_voxels, Coord, Domain, Field, Topology, TILE_VOXELS};
use crate::levelset::{cell_fraction, cell_in_solid, initial_tiles, LiquidBody};
use crate::particles::Particles;
use crate::shapes::Shape;
use rayon::prelude::*;

/// Where and when liquid enters.
#[derive(Clone, Debug, PartialEq)]
pub struct Source {
    /// The region it fills.
    pub shape: Shape,
    /// The velocity of the liquid inside it (m/s).
    pub velocity: [f64; 3],
    /// When it starts (s).
    pub start: f64,
    /// When it stops (s).
    pub end: f64,
    /// The volume it emits per second (m³/s); `None`: it keeps its shape full instead.
    pub rate: Option<f64>,
}

/// Where and when liquid leaves.
#[derive(Clone, Debug, PartialEq)]
pub struct Drain {
    /// The region it empties.
    pub shape: Shape,
    /// When it starts (s).
    pub start: f64,
    /// When it stops (s).
    pub end: f64,
    /// The volume it takes per second (m³/s) from the liquid inside it; `None`: it empties its
    /// shape instead (a free outlet).
    pub rate: Option<f64>,
}

/// Whether a step starting at `t` falls in the window `[start, end)`.
pub fn acts(start: f64, end: f64, t: f64) -> bool {
    t >= start && t < end
}

/// The tiles of `domain` within `band` (m) of `shape`, sorted.
pub fn shape_tiles(shape: &Shape, domain: &Domain, band: f32) -> Vec<Coord> {
    let body = LiquidBody {
        shape: shape.clone(),
        velocity: [0.0; 3],
        subtract: false,
    };
    initial_tiles(&[body], domain, band)
}

/// Per slot of `topology`, whether it holds one of `tiles` (sorted) and this process computes it.
pub fn slot_flags(topology: &Topology, tiles: &[Coord], owns: impl Fn(usize) -> bool) -> Vec<bool> {
    (0..topology.len())
        .map(|s| owns(s) && tiles.binary_search(&topology.coord(s)).is_ok())
        .collect()
}

/// What a source's fill did, per slot of the topology (m³): the liquid it added, and the liquid
/// inside its shape afterwards. Both count cells as [`crate::levelset::liquid_volume`] does.
pub struct Filled {
    /// Volume added per slot.
    pub added: Vec<f64>,
    /// Volume inside the shape per slot, after the fill.
    pub inside: Vec<f64>,
}

/// Per flagged slot, the liquid inside `shape` and the room there (the volume of its cells
/// outside obstacles), in m³, per slot of the topology.
pub fn measure(
    topology: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    solid: Option<&Field<f32>>,
    shape: &Shape,
    flags: &[bool],
) -> (Vec<f64>, Vec<f64>) {
    let h = domain.h();
    let cell = h.powi(3);
    (0..topology.len())
        .into_par_iter()
        .map(|s| {
            if !flags[s] {
                return (0.0, 0.0);
            }
            let o = tile_origin(topology.coord(s));
            let mask = topology.active_mask(s);
            let nb = solid.map(|f| f.neighborhood(topology, s));
            let t = phi.tile(s);
            let (mut inside, mut room) = (0.0f64, 0.0f64);
            for (n, c) in tile_voxels(o) {
                if !mask.get(n) || nb.as_ref().is_some_and(|nb| cell_in_solid(nb, n)) {
                    continue;
                }
                if shape.sdf(domain.transform.voxel_center(c)) < 0.0 {
                    inside += cell_fraction(t[n], h as f32) as f64;
                    room += 1.0;
                }
            }
            (inside * cell, room * cell)
        })
        .unzip()
}

/// Per flagged slot, the volume (m³) the stamp φ = min(φ, d + `offset`) would add (d the shape's
/// signed distance clamped to ±`band`, as [`fill`] stamps it): what a rate source's fill costs
/// when its shape is shrunk by `offset` metres.
#[allow(clippy::too_many_arguments)]
pub fn stamp_volume(
    topology: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    solid: Option<&Field<f32>>,
    shape: &Shape,
    flags: &[bool],
    band: f32,
    offset: f32,
) -> Vec<f64> {
    let h = domain.h();
    let cell = h.powi(3);
    (0..topology.len())
        .into_par_iter()
        .map(|s| {
            if !flags[s] {
                return 0.0;
            }
            let o = tile_origin(topology.coord(s));
            let mask = topology.active_mask(s);
            let nb = solid.map(|f| f.neighborhood(topology, s));
            let t = phi.tile(s);
            let mut added = 0.0f64;
            for (n, c) in tile_voxels(o) {
                if !mask.get(n) || nb.as_ref().is_some_and(|nb| cell_in_solid(nb, n)) {
                    continue;
                }
                let d = shape.sdf(domain.transform.voxel_center(c)) as f32 + offset;
                if d < t[n] {
                    let after = cell_fraction(d.clamp(-band, band), h as f32);
                    added += (after - cell_fraction(t[n], h as f32)) as f64;
                }
            }
            added * cell
        })
        .collect()
}

/// Fills `source`'s shape on the flagged slots: with `stamp` (an offset c ≥ 0, metres),
/// φ = min(φ, d + c) with d its signed distance (clamped to ±`band`); every face whose centre
/// lies inside takes the source's velocity. Only flagged slots change (their ghosts are the
/// caller's to refresh).
#[allow(clippy::too_many_arguments)]
pub fn fill(
    topology: &Topology,
    domain: &Domain,
    fields: (&mut Field<f32>, &mut [Field<f32>; 3]),
    solid: Option<&Field<f32>>,
    source: &Source,
    flags: &[bool],
    band: f32,
    stamp: Option<f32>,
) -> Filled {
    let (phi, vel) = fields;
    let h = domain.h();
    let cell = h.powi(3);
    let v = source.velocity.map(|c| c as f32);
    let [u, w, x] = vel;
    let parts: Vec<(f64, f64)> = phi
        .tiles_mut()
        .par_iter_mut()
        .zip(u.tiles_mut().par_iter_mut())
        .zip(
            w.tiles_mut()
                .par_iter_mut()
                .zip(x.tiles_mut().par_iter_mut()),
        )
        .enumerate()
        .map(|(s, ((pt, ut), (wt, xt)))| {
            if !flags[s] {
                return (0.0, 0.0);
            }
            let o = tile_origin(topology.coord(s));
            let mask = topology.active_mask(s);
            let nb = solid.map(|f| f.neighborhood(topology, s));
            let (mut added, mut inside) = (0.0f64, 0.0f64);
            let mut comps: [&mut [f32; TILE_VOXELS]; 3] = [ut, wt, xt];
            for (n, c) in tile_voxels(o) {
                if !mask.get(n) {
                    continue;
                }
                let centre = domain.transform.voxel_center(c);
                let d = source.shape.sdf(centre) as f32;
                let solid_cell = nb.as_ref().is_some_and(|nb| cell_in_solid(nb, n));
                let before = cell_fraction(pt[n], h as f32);
                if let Some(c) = stamp {
                    if d + c < pt[n] {
                        pt[n] = (d + c).clamp(-band, band);
                    }
                }
                if !solid_cell {
                    let after = cell_fraction(pt[n], h as f32);
                    added += (after - before) as f64;
                    if d < 0.0 {
                        inside += after as f64;
                    }
                }
                for (a, comp) in comps.iter_mut().enumerate() {
                    let mut f = centre;
                    f[a] -= 0.5 * h;
                    if source.shape.sdf(f) < 0.0 {
                        comp[n] = v[a];
                    }
                }
            }
            (added * cell, inside * cell)
        })
        .collect();
    let (added, inside) = parts.into_iter().unzip();
    Filled { added, inside }
}

/// Which way [`crossing`] counts.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Way {
    /// Into the shape (a drain's intake).
    In,
    /// Out of it (a source's output).
    Out,
}

/// The liquid crossing `shape`'s boundary `way` over `dt`, through the faces of the flagged
/// slots' cells (m³ per slot): per face between a cell inside and one outside, the velocity that
/// way (never the other) times the face's area, the liquid fraction of the cell it comes from
/// and `dt`. An open drain reports its intake so: the volume its opening takes is no measure of
/// what left, since a particle surface rebuilds its skin into the opening every step.
pub fn crossing(
    topology: &Topology,
    domain: &Domain,
    (phi, vel): (&Field<f32>, &[Field<f32>; 3]),
    shape: &Shape,
    flags: &[bool],
    dt: f64,
    way: Way,
) -> Vec<f64> {
    let h = domain.h();
    let per_face = h * h * dt;
    (0..topology.len())
        .into_par_iter()
        .map(|s| {
            if !flags[s] {
                return 0.0;
            }
            let o = tile_origin(topology.coord(s));
            let mask = topology.active_mask(s);
            let nb = phi.neighborhood(topology, s);
            let mut sum = 0.0f64;
            for (n, c) in tile_voxels(o) {
                if !mask.get(n) {
                    continue;
                }
                let here = domain.transform.voxel_center(c);
                let inside = shape.sdf(here) < 0.0;
                let l = crate::grid::local_coord(n);
                for (a, comp) in vel.iter().enumerate() {
                    let mut b = c;
                    b[a] -= 1;
                    if !domain.contains(b) {
                        continue;
                    }
                    let behind = shape.sdf(domain.transform.voxel_center(b)) < 0.0;
                    if inside == behind {
                        continue;
                    }
                    // The face at v − ½e_a; positive velocity points from b into v.
                    let u = comp.tile(s)[n] as f64;
                    let mut lb = l;
                    lb[a] -= 1;
                    // Velocity into the shape, and the φ of the cells outside and inside.
                    let (into, out_phi, in_phi) = if inside {
                        (u, nb.at(lb[0], lb[1], lb[2]), nb.home()[n])
                    } else {
                        (-u, nb.home()[n], nb.at(lb[0], lb[1], lb[2]))
                    };
                    let (speed, from) = match way {
                        Way::In => (into, out_phi),
                        Way::Out => (-into, in_phi),
                    };
                    if speed > 0.0 {
                        sum += speed * cell_fraction(from, h as f32) as f64;
                    }
                }
            }
            sum * per_face
        })
        .collect()
}

/// Opens `drain`'s shape on the flagged slots: φ = max(φ, −d), d its signed distance (clamped
/// to ±`band`).
pub fn open(
    topology: &Topology,
    domain: &Domain,
    phi: &mut Field<f32>,
    drain: &Drain,
    flags: &[bool],
    band: f32,
) {
    phi.tiles_mut()
        .par_iter_mut()
        .enumerate()
        .filter(|(s, _)| flags[*s])
        .for_each(|(s, pt)| {
            let mask = topology.active_mask(s);
            for (n, c) in tile_voxels(tile_origin(topology.coord(s))) {
                if mask.get(n) {
                    let d = drain.shape.sdf(domain.transform.voxel_center(c)) as f32;
                    pt[n] = pt[n].max((-d).clamp(-band, band));
                }
            }
        });
}

/// The buckets of the flagged slots, with their slots, in parallel.
fn flagged<'a>(
    particles: &'a mut Particles,
    flags: &'a [bool],
) -> impl ParallelIterator<Item = (usize, &'a mut crate::particles::Bucket)> + 'a {
    particles
        .buckets
        .par_iter_mut()
        .enumerate()
        .filter(|(s, _)| flags[*s])
}

/// World position of a particle (cell-centred index space).
fn world(domain: &Domain, p: [f32; 3]) -> [f64; 3] {
    domain.transform.index_to_world(p.map(f64::from))
}

/// Particles of the flagged slots inside `shape` take `velocity` (and no velocity gradient), so
/// the splat of the next transfer carries the source's flow, not what they held.
pub fn set_particle_velocity(
    particles: &mut Particles,
    domain: &Domain,
    shape: &Shape,
    velocity: [f64; 3],
    flags: &[bool],
) {
    let v = velocity.map(|c| c as f32);
    flagged(particles, flags).for_each(|(_, b)| {
        for i in 0..b.len() {
            if shape.sdf(world(domain, b.pos[i])) < 0.0 {
                b.vel[i] = v;
                b.affine[i] = nalgebra::Matrix3::zeros();
            }
        }
    });
}

/// Fills the cells of the flagged slots whose centres lie inside `source`'s shape up to
/// `per_cell` particles each, at stratified random positions inside the shape (drawn from a
/// stream keyed by `seed`, the step and the cell, so any thread count places the same ones),
/// moving at the source's velocity and, with heat, hot: without particles, a particle method's
/// surface would wear the stamped liquid away every step and the fill would count it again.
/// With `liquid` (a rate source's level set after its fill), only its liquid cells are seeded:
/// particles in empty cells would make liquid the rate does not allow.
pub fn seed_particles(
    particles: &mut Particles,
    topology: &Topology,
    domain: &Domain,
    source: &Source,
    flags: &[bool],
    (per_cell, seed, step): (u32, u64, u64),
    liquid: Option<&Field<f32>>,
) {
    use crate::particles::{local_cell, rng};
    let v = source.velocity.map(|c| c as f32);
    let with_heat = particles.with_heat;
    let id = particles.new_id();
    flagged(particles, flags).for_each(|(s, b)| {
        let o = tile_origin(topology.coord(s));
        let mut count = [0u32; TILE_VOXELS];
        for &p in &b.pos {
            count[local_cell(p, o)] += 1;
        }
        let before = b.len();
        let dry = |n: usize| liquid.is_some_and(|phi| phi.tile(s)[n] >= 0.0);
        for (n, c) in tile_voxels(o) {
            if count[n] >= per_cell
                || dry(n)
                || source.shape.sdf(domain.transform.voxel_center(c)) >= 0.0
            {
                continue;
            }
            // A salt keeps these streams apart from the band's reseeding.
            let key = rng::cell_key(seed ^ 0x5eed_50c3, step, c);
            let mut made = count[n];
            for k in 0..4 * per_cell as u64 {
                if made >= per_cell {
                    break;
                }
                let p: [f32; 3] = std::array::from_fn(|a| {
                    c[a] as f32 + rng::uniform(key, 3 * k + a as u64) - 0.5
                });
                if source.shape.sdf(world(domain, p)) < 0.0 {
                    let heat = with_heat.then_some(1.0);
                    b.push(p, v, nalgebra::Matrix3::zeros(), heat, id);
                    made += 1;
                }
            }
        }
        if b.len() > before && !b.cell_start.is_empty() {
            b.sort_by_cell(o);
        }
    });
}

/// Deletes the particles inside `shape`: those of the flagged slots' buckets, and every
/// ballistic one this process holds.
pub fn delete_particles(
    particles: &mut Particles,
    topology: &Topology,
    domain: &Domain,
    shape: &Shape,
    flags: &[bool],
) {
    let inside = |p: [f32; 3]| shape.sdf(world(domain, p)) < 0.0;
    flagged(particles, flags).for_each(|(s, b)| {
        let gone: Vec<bool> = b.pos.iter().map(|&p| inside(p)).collect();
        if gone.iter().any(|&g| g) {
            let sorted = !b.cell_start.is_empty();
            b.retain_indices(|i| !gone[i]);
            if sorted {
                b.sort_by_cell(tile_origin(topology.coord(s)));
            }
        }
    });
    let spray = &mut particles.spray;
    let gone: Vec<bool> = spray.pos.iter().map(|&p| inside(p)).collect();
    if gone.iter().any(|&g| g) {
        spray.retain_indices(|i| !gone[i]);
    }
}

/// Adds `divergence` (1/s, what a rate source or drain asks of its liquid cells) to the cells of
/// the tile at `origin` whose centres lie inside `shape`; the projection applies it to the
/// liquid ones.
pub fn add_divergence(
    domain: &Domain,
    shape: &Shape,
    origin: Coord,
    divergence: f32,
    out: &mut [f32; TILE_VOXELS],
) {
    for (n, c) in tile_voxels(origin) {
        if shape.sdf(domain.transform.voxel_center(c)) < 0.0 {
            out[n] += divergence;
        }
    }
}
