//! The level set of the particles (Zhu and Bridson 2005): at each cell, the distance to a ball of
//! radius r̄ around the kernel-weighted mean of the particles within R.
//!
//! A kernel cut off by a wall or an obstacle would pull the mean away from it and open a false
//! gap of air along every solid boundary (which the eroded grid surface of NB-FLIP then deepens
//! step after step). So the neighbourhood is mirrored at domain walls, and particles close to an
//! obstacle bring their mirror image across its surface: solids then look like more liquid, as a
//! Neumann condition should.

use crate::grid::{
    local_coord, neighbor_index, tile_origin, voxel_offset, Field, Sampler, Topology, NO_SLOT,
};
use crate::particles::Particles;
use crate::sim::domain::Domain;
use rayon::prelude::*;

/// Kernel radius R in cells (Zhu and Bridson's 2Δx).
const KERNEL_RADIUS: f32 = 2.0;
/// Where the particle surface sits relative to its outermost particles, which fixes the ball
/// radius r̄ and how close to the surface seeds are placed. A scene choice, `particles.surface`:
/// each calibration trades one bias of the kernel-mean surface against another (measured in
/// `tests/particles.rs` and README "Known limits").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SurfaceOffset {
    /// r̄ = half a cell diagonal (plus 1 %), so that even a lone particle's ball holds a cell
    /// centre and is never overlooked by the grid (as mantaflow's NB-FLIP does). A uniform
    /// half-space of particles then has its surface about half a cell beyond the outermost
    /// particles, and seeds stay half a cell under the surface to match. Sharp convex features
    /// keep their volume best (a cube's edges −0.6 % on the first step), but every sheet is
    /// about a cell thicker than its particles hold, so splashes gain volume.
    #[default]
    HalfCell,
    /// r̄ = 0.53 cells, which puts the surface of a uniformly seeded half-space on its boundary
    /// (0.49 for a continuum; 0.53 measured with the stratified seeds: a pool at rest moves
    /// < 0.1 % in its first step), and seeds fill up to the surface. Splashes gain about half as
    /// much; convex features are rounded more (−1.8 % on a cube's first step), and the band
    /// carries ~25 % more particles. NB-FLIP and full FLIP only: EXNB-FLIP's particle region
    /// ends inside the liquid, where the tighter ball rounds it away.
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

    /// How far under the surface (cells) the first seeding and cells joining the particle region
    /// stop: where this calibration puts the surface back.
    pub fn seed_margin(self) -> f32 {
        match self {
            SurfaceOffset::HalfCell => 0.5,
            SurfaceOffset::None => 0.0,
        }
    }
}

/// The kernel weight Σk at which the ball keeps its full radius. Where fewer particles are in
/// reach (spray, stretched sheets), the radius shrinks as (Σk / this)^⅓, so a sparse particle
/// stands for about its own volume instead of a ball twenty times larger; that inflation, summed
/// over every splash, was the particle methods' volume gain. At 8 particles per cell (and the
/// default `SurfaceOffset::HalfCell`) a flat surface sees Σk ≈ 7.5 where φ_p = 0 and still about
/// 2 a cell outside it, so the air side of a dense surface stays a distance: at 6 (an earlier
/// choice) the radius already shrank within a cell of a flat surface, φ_p rose faster than the distance there (|∇φ| ≈ 1.4), and the zero
/// crossing interpolated between cell centres sat up to 0.15 cells low or high depending on where
/// the surface fell between them: a pool at rest settled 2.4 % low or crept up 1 %/s.
const DENSE_WEIGHT: f32 = 1.5;

/// Cells the kernel reaches on each side. The cells skipped per voxel (see the gather loop) are
/// those R or more away for R = 2; a different radius needs that rule rederived.
const REACH: i32 = KERNEL_RADIUS as i32;
const _: () = assert!(REACH == 2);
/// Side of a tile with its halo of `REACH` cells.
const HALO: i32 = 8 + 2 * REACH;

/// The particles of one tile and a halo of `REACH` cells around it, copied once per tile so that
/// every voxel reads its neighbourhood as contiguous runs along z (cells in x, y, z order), with
/// the particles across closed walls already mirrored back inside. Reused across tiles.
#[derive(Default)]
struct Halo {
    /// Start of each halo cell's particles in `pos`, and the end.
    start: Vec<u32>,
    pos: Vec<[f32; 3]>,
    /// Obstacle images that can reach the tile.
    images: Vec<Image>,
}

impl Halo {
    fn gather(
        &mut self,
        o: [i32; 3],
        row: &[u32; 27],
        buckets: &[crate::particles::Bucket],
        domain: &Domain,
        walls: &[[Option<f32>; 2]; 3],
    ) {
        self.start.clear();
        self.pos.clear();
        for x in -REACH..8 + REACH {
            for y in -REACH..8 + REACH {
                for z in -REACH..8 + REACH {
                    self.start.push(self.pos.len() as u32);
                    // The cell to read, mirrored back inside at walls, and which axes were
                    // mirrored (their particles are reflected).
                    let mut q = [x, y, z];
                    let mut flip: [Option<f32>; 3] = [None; 3];
                    for a in 0..3 {
                        let gq = o[a] + q[a];
                        if gq < 0 {
                            if let Some(m) = walls[a][0] {
                                q[a] = -1 - gq - o[a];
                                flip[a] = Some(m);
                            }
                        } else if gq >= domain.cells[a] {
                            if let Some(m) = walls[a][1] {
                                q[a] = 2 * domain.cells[a] - 1 - gq - o[a];
                                flip[a] = Some(m);
                            }
                        }
                    }
                    let tt = row[neighbor_index([q[0] >> 3, q[1] >> 3, q[2] >> 3])];
                    if tt == NO_SLOT {
                        continue;
                    }
                    let b = &buckets[tt as usize];
                    for i in b.cell_range(voxel_offset(q)) {
                        let mut p = b.pos[i];
                        for a in 0..3 {
                            if let Some(w) = flip[a] {
                                p[a] = 2.0 * w - p[a];
                            }
                        }
                        self.pos.push(p);
                    }
                }
            }
        }
        self.start.push(self.pos.len() as u32);
    }

    /// The obstacle images of the 27 tiles around that fall within the kernel's reach of this
    /// tile (the others add nothing to any of its voxels), in the same order.
    fn gather_images(&mut self, o: [i32; 3], row: &[u32; 27], images: &[Vec<Image>]) {
        self.images.clear();
        let r = KERNEL_RADIUS;
        let (lo, hi) = (o.map(|v| v as f32 - r), o.map(|v| (v + 7) as f32 + r));
        for &tt in row.iter() {
            if tt == NO_SLOT {
                continue;
            }
            for im in &images[tt as usize] {
                let p = im.0;
                if (0..3).all(|a| p[a] > lo[a] && p[a] < hi[a]) {
                    self.images.push(*im);
                }
            }
        }
    }

    /// The particles of the halo cells (x, y, z0..=z1), in tile-local cell coordinates.
    #[inline]
    fn column(&self, x: i32, y: i32, z0: i32, z1: i32) -> &[[f32; 3]] {
        let cell = |z: i32| (((x + REACH) * HALO + y + REACH) * HALO + z + REACH) as usize;
        &self.pos[self.start[cell(z0)] as usize..self.start[cell(z1) + 1] as usize]
    }
}

/// A particle's mirror image across an obstacle, and the mirror plane (a point on it and its
/// outward unit normal): only cells on the liquid's side of that plane see the image, so an image
/// never reaches through a thin obstacle to the far side.
type Image = ([f32; 3], [f32; 3], [f32; 3]);

/// Per tile, the mirror images across obstacles of its particles that lie within R of one.
fn obstacle_images(
    topology: &Topology,
    particles: &Particles,
    solid: &Field<f32>,
    h: f32,
) -> Vec<Vec<Image>> {
    particles
        .buckets
        .par_iter()
        .enumerate()
        .map(|(s, b)| {
            let mut out = Vec::new();
            if b.is_empty() {
                return out;
            }
            let sd = Sampler::new(solid, topology, s);
            for &p in &b.pos {
                // Node distances sit at cell corners: cell-centred position + ½.
                let q = [p[0] + 0.5, p[1] + 0.5, p[2] + 0.5];
                let d = sd.trilinear(q) / h;
                if !(0.0..KERNEL_RADIUS).contains(&d) {
                    continue;
                }
                let mut g = [0.0f32; 3];
                for a in 0..3 {
                    let (mut hi, mut lo) = (q, q);
                    hi[a] += 0.25;
                    lo[a] -= 0.25;
                    g[a] = (sd.trilinear(hi) - sd.trilinear(lo)) / (0.5 * h);
                }
                let n = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
                if n < 1e-3 {
                    continue;
                }
                let k = 2.0 * d / n;
                let u = [g[0] / n, g[1] / n, g[2] / n];
                let c = [
                    p[0] - 0.5 * k * g[0],
                    p[1] - 0.5 * k * g[1],
                    p[2] - 0.5 * k * g[2],
                ];
                out.push(([p[0] - k * g[0], p[1] - k * g[1], p[2] - k * g[2]], c, u));
            }
            out
        })
        .collect()
}

/// φ_p (metres, clamped to ±band), evaluated only where it can matter to the union
/// min(φ_g + h, φ_p): φ_p ≥ −r̄ everywhere, so cells with φ_g + h < −r̄ keep the grid's value and
/// are left at +band here. Elsewhere +band where no particle is within reach.
pub fn particle_level_set(
    topology: &Topology,
    domain: &Domain,
    particles: &Particles,
    phi_grid: &Field<f32>,
    solid: Option<&Field<f32>>,
    band: f32,
    offset: SurfaceOffset,
) -> Field<f32> {
    let h = domain.h() as f32;
    let mut out = Field::new(topology, band);
    let r = offset.radius();
    // Σk scales with the particle density; the reference is for 8 per cell.
    let dense = DENSE_WEIGHT * particles.per_cell_density() / 8.0;
    let skip_below = -(r + 1.0) * h;
    let inv_r2 = 1.0 / (KERNEL_RADIUS * KERNEL_RADIUS);
    let buckets = &particles.buckets;
    let images = solid.map(|f| obstacle_images(topology, particles, f, h));
    // Mirror planes of the walls, in cell-centred coordinates (−½ and n − ½).
    let walls: [[Option<f32>; 2]; 3] = std::array::from_fn(|a| {
        [
            (!domain.is_open(a, 0)).then_some(-0.5),
            (!domain.is_open(a, 1)).then_some(domain.cells[a] as f32 - 0.5),
        ]
    });
    out.tiles_mut()
        .par_iter_mut()
        .enumerate()
        .for_each_init(Halo::default, |halo, (s, t)| {
            let row = topology.neighbors(s);
            if row
                .iter()
                .all(|&n| n == NO_SLOT || buckets[n as usize].is_empty())
            {
                return;
            }
            let g = phi_grid.tile(s);
            // A tile wholly below the union's reach keeps the grid's value: nothing to gather.
            if g.iter().all(|&v| v < skip_below) {
                return;
            }
            let o = tile_origin(topology.coord(s));
            halo.gather(o, row, buckets, domain, &walls);
            if let Some(im) = &images {
                halo.gather_images(o, row, im);
            }
            for (n, v) in t.iter_mut().enumerate() {
                if g[n] < skip_below {
                    continue;
                }
                let l = local_coord(n);
                let x = [
                    (o[0] + l[0]) as f32,
                    (o[1] + l[1]) as f32,
                    (o[2] + l[2]) as f32,
                ];
                let mut wsum = 0.0f32;
                let mut mean = [0.0f32; 3];
                let mut add = |p: [f32; 3]| {
                    let e = [p[0] - x[0], p[1] - x[1], p[2] - x[2]];
                    let s2 = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]) * inv_r2;
                    if s2 < 1.0 {
                        let k = (1.0 - s2) * (1.0 - s2) * (1.0 - s2);
                        wsum += k;
                        mean[0] += k * p[0];
                        mean[1] += k * p[1];
                        mean[2] += k * p[2];
                    }
                };
                for dx in -REACH..=REACH {
                    for dy in -REACH..=REACH {
                        // Cells whose nearest point is R or more away hold no particle in reach:
                        // with two offsets of 2 (or one and dz = ±2) they are skipped.
                        let edge = (dx.abs() == REACH) as i32 + (dy.abs() == REACH) as i32;
                        if edge == 2 {
                            continue;
                        }
                        let dz = REACH - edge;
                        for &p in halo.column(l[0] + dx, l[1] + dy, l[2] - dz, l[2] + dz) {
                            add(p);
                        }
                    }
                }
                for &(p, c, u) in &halo.images {
                    let side = (x[0] - c[0]) * u[0] + (x[1] - c[1]) * u[1] + (x[2] - c[2]) * u[2];
                    if side >= -0.5 {
                        add(p);
                    }
                }
                if wsum > 0.0 {
                    let c = [
                        mean[0] / wsum - x[0],
                        mean[1] / wsum - x[1],
                        mean[2] / wsum - x[2],
                    ];
                    let radius = r * (wsum / dense).min(1.0).cbrt();
                    let d = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt() - radius;
                    *v = (d * h).clamp(-band, band);
                }
            }
        });
    out
}
