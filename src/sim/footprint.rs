//! What a scene's initial state will cost, estimated from the scene alone before anything is
//! allocated, so that a run too large for the machine is refused with the estimate instead of
//! aborting inside an allocation.

use crate::sim::plan::{MethodPlan, ParticleRegion};
use crate::sim::Scene;

/// Peak bytes per active voxel: the fields (φ, three face velocities, pressure, solid, θ), the
/// topology, and the transient buffers of a step (solver hierarchy, advection scratch), as peak
/// RSS measures them at large resolutions.
const BYTES_PER_VOXEL: f64 = 100.0;
/// Bytes per particle: position, velocity, affine matrix, heat and bucket overhead.
const BYTES_PER_PARTICLE: f64 = 80.0;

/// The estimate, and what it is made of.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Footprint {
    /// Voxels of the tiles the initial liquid activates (an upper bound: the tiles the bodies'
    /// bounding boxes cover together, grown by the band and clipped to the domain).
    pub voxels: f64,
    /// Particles the method seeds (all of the liquid for `flip`, the band under the bounding
    /// boxes' surfaces for the narrow-band methods, none for the level set).
    pub particles: f64,
}

impl Footprint {
    /// Estimated peak bytes.
    pub fn bytes(&self) -> f64 {
        self.voxels * BYTES_PER_VOXEL + self.particles * BYTES_PER_PARTICLE
    }
}

/// Bodies' tile boxes are counted as a union (their tile coordinates sorted, 12 bytes each) while
/// their sum stays under this many tiles (24 MB); past it the sum, capped at the domain's tiles,
/// is the bound (a list that large would itself cost what the estimate is meant to prevent).
const UNION_LIMIT: f64 = 2_097_152.0;

/// Estimates the initial state of `scene` from its liquid's bounds (f64 throughout, so a huge
/// resolution gives a huge number, not an overflow).
pub fn initial_footprint(scene: &Scene) -> Footprint {
    let d = &scene.domain;
    let h = d.h();
    let plan = MethodPlan::new(scene.solver.method);
    let band = scene
        .solver
        .band_cells(plan.particle_band(scene.particles.band)) as f64
        * h;
    let boxes = body_tile_boxes(scene, band);
    let sum: f64 = boxes.iter().map(|b| b.tiles).sum();
    let (dlo, dhi) = d.tile_bounds();
    let domain_tiles: f64 = (0..3).map(|a| (dhi[a] - dlo[a] + 1) as f64).product();
    let tiles = if sum <= UNION_LIMIT {
        let mut all: Vec<[i32; 3]> = Vec::with_capacity(sum as usize);
        for b in &boxes {
            for x in b.lo[0]..=b.hi[0] {
                for y in b.lo[1]..=b.hi[1] {
                    for z in b.lo[2]..=b.hi[2] {
                        all.push([x as i32, y as i32, z as i32]);
                    }
                }
            }
        }
        all.sort_unstable();
        all.dedup();
        all.len() as f64
    } else {
        sum.min(domain_tiles)
    };
    let voxels = tiles * 512.0;
    let surface_cells: f64 = boxes.iter().map(|b| b.surface_cells).sum();
    let per_cell = scene.particles.per_cell as f64;
    let particles = match plan.particles {
        None => 0.0,
        Some(ParticleRegion::Everywhere) => voxels * per_cell,
        Some(_) => (surface_cells * (scene.particles.band as f64 + 1.0)).min(voxels) * per_cell,
    };
    Footprint { voxels, particles }
}

/// One liquid body's bounding box in tiles (grown by the band, clipped to the domain's tiles).
struct TileBox {
    lo: [i64; 3],
    hi: [i64; 3],
    /// Tiles in the box (f64: a huge domain's count does not overflow).
    tiles: f64,
    /// Cells on the box's surface: where the narrow-band methods seed.
    surface_cells: f64,
}

fn body_tile_boxes(scene: &Scene, band: f64) -> Vec<TileBox> {
    let d = &scene.domain;
    let h = d.h();
    let lo = d.transform.origin;
    let top = crate::vec3::add(lo, d.size());
    let (dlo, dhi) = d.tile_bounds();
    let tile = |x: f64, a: usize| -> i64 {
        let cell = ((x - lo[a]) / h).floor().clamp(-1e15, 1e15) as i64;
        cell.div_euclid(8).clamp(dlo[a] as i64, dhi[a] as i64)
    };
    let mut boxes = Vec::new();
    for body in scene.liquids.iter().filter(|b| !b.subtract) {
        // Unbounded shapes (planes, waves) may fill the whole domain.
        let (blo, bhi) = body.shape.bounds().unwrap_or((lo, top));
        let mut b = TileBox {
            lo: [0; 3],
            hi: [0; 3],
            tiles: 1.0,
            surface_cells: 0.0,
        };
        let mut extent = [0.0f64; 3];
        for a in 0..3 {
            let from = blo[a] - band - h;
            let to = bhi[a] + band + h;
            b.lo[a] = tile(from, a);
            b.hi[a] = tile(to, a).max(b.lo[a]);
            b.tiles *= (b.hi[a] - b.lo[a] + 1) as f64;
            extent[a] = (to.min(top[a]) - from.max(lo[a])).max(0.0) / h;
        }
        b.surface_cells =
            2.0 * (extent[0] * extent[1] + extent[1] * extent[2] + extent[0] * extent[2]);
        boxes.push(b);
    }
    boxes
}

/// This machine's physical memory in bytes (Linux `/proc/meminfo`), if it can be read.
pub fn machine_memory() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024.0)
}

/// An initial state larger than the memory a run may use.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error(
    "the initial state needs about {:.3} GB ({:.3e} voxels of active tiles, {:.3e} particles), more than {} ({:.3} GB); lower `domain.resolution`{}",
    .needed.bytes() / 1e9,
    .needed.voxels,
    .needed.particles,
    if *.from_flag { "`--max-memory`" } else { "this machine's memory" },
    .limit / 1e9,
    if *.from_flag { " or raise `--max-memory`" } else { " or give `--max-memory` to say how much may be used" }
)]
pub struct TooLarge {
    /// The estimate.
    pub needed: Footprint,
    /// The limit (bytes).
    pub limit: f64,
    /// Whether the limit is `--max-memory` (else the machine's memory).
    pub from_flag: bool,
}

/// Refuses `scene` when its estimated footprint exceeds `limit` bytes (or, without a limit, the
/// machine's memory).
pub fn check_fits(scene: &Scene, limit: Option<f64>) -> Result<Footprint, TooLarge> {
    let f = initial_footprint(scene);
    let (limit, from_flag) = match limit {
        Some(l) => (l, true),
        None => match machine_memory() {
            Some(m) => (m, false),
            None => return Ok(f),
        },
    };
    if f.bytes() > limit {
        return Err(TooLarge {
            needed: f,
            limit,
            from_flag,
        });
    }
    Ok(f)
}
