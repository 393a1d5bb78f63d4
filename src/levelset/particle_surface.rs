//! The level set of the particles (Zhu and Bridson 2005): at each cell, the distance to a ball of
//! radius r̄ around the kernel-weighted mean of the particles within R, shrunk where the
//! particles are a sheet thinner than the ball or spray (`BallRule`).
//!
//! A kernel cut off by a wall or an obstacle would pull the mean away from it and open a false
//! gap of air along every solid boundary (which the eroded grid surface of NB-FLIP then deepens
//! step after step). So the neighbourhood is mirrored at domain walls, and particles close to an
//! obstacle bring their mirror image across its surface: solids then look like more liquid, as a
//! Neumann condition should.

use crate::grid::{
    local_coord, neighbor_index, tile_origin, voxel_offset, Field, Sampler, Topology, NO_SLOT,
};
use crate::grid::{Domain, SubField};
use crate::particles::{ObstacleField, Particles, SurfaceOffset};
use crate::vec3::{dot, norm};
use rayon::prelude::*;

/// Kernel radius R in cells (Zhu and Bridson's 2Δx).
const KERNEL_RADIUS: f32 = 2.0;
/// The kernel weight Σk (read at the cell) below which the ball shrinks as (Σk / this)^⅓: where
/// few particles are in reach (spray), a sparse particle then stands for about its own volume
/// instead of a ball twenty times larger. At 8 particles per cell (and the default
/// `SurfaceOffset::HalfCell`) a flat surface sees Σk ≈ 7.5 where φ_p = 0 and still about 2 a cell
/// outside it, so the air side of a dense surface stays a distance. A threshold as high as 6
/// would shrink the radius within a cell of a flat surface, φ_p would rise faster than the
/// distance there (|∇φ| ≈ 1.4), and the zero crossing interpolated between cell centres would sit
/// up to 0.15 cells low or high depending on where the surface falls between them (a pool at rest
/// settling 2.4 % low or creeping up 1 %/s).
const DENSE_WEIGHT: f32 = 1.5;

/// Cells the kernel reaches on each side. The cells skipped per voxel (`COLUMNS`) are
/// those R or more away for R = 2; a different radius needs that rule rederived.
const REACH: i32 = KERNEL_RADIUS as i32;
const _: () = assert!(REACH == 2);
/// The halo columns a voxel's kernel reads, as (dx, dy, cells either side along z), x then y:
/// cells whose nearest point is R or more away hold no particle in reach, so with two offsets of
/// 2 (or one and dz = ±2) they are left out.
const COLUMNS: [(i32, i32, i32); 21] = {
    let mut out = [(0, 0, 0); 21];
    let (mut n, mut dx) = (0, -REACH);
    while dx <= REACH {
        let mut dy = -REACH;
        while dy <= REACH {
            let edge = (dx.abs() == REACH) as i32 + (dy.abs() == REACH) as i32;
            if edge < 2 {
                out[n] = (dx, dy, REACH - edge);
                n += 1;
            }
            dy += 1;
        }
        dx += 1;
    }
    assert!(n == 21);
    out
};
/// Partial sums of the kernel sum (one AVX register of f32).
const LANES: usize = 8;
/// Side of a tile with its halo of `REACH` cells.
const HALO: i32 = 8 + 2 * REACH;

/// The particles of one tile and a halo of `REACH` cells around it, copied once per tile so that
/// every voxel reads its neighbourhood as contiguous runs along z (cells in x, y, z order), with
/// the particles across closed walls already mirrored back inside. Reused across tiles.
#[derive(Default)]
struct Halo {
    /// Start of each halo cell's particles in `pos`, and the end.
    start: Vec<u32>,
    /// The particles' coordinates, one array per axis (so the kernel sum runs eight particles at
    /// a time), with `LANES` zeros after the last.
    pos: [Vec<f32>; 3],
    /// Obstacle images that can reach the tile.
    images: Vec<Image>,
    /// Per local (x, y) of the tile, bit z set where a particle or an image lies in a cell the
    /// kernel of voxel (x, y, z) reaches: the other voxels' sums are zero, and are skipped.
    reached: [[u16; 8]; 8],
}

impl Halo {
    /// Σk and Σk·p over the particles (and obstacle images) within the kernel's reach of cell
    /// `n` of the tile at `origin`, from the gathered halo.
    fn kernel_sum(&self, origin: [i32; 3], n: usize) -> (f32, [f32; 3]) {
        let inv_r2 = 1.0 / (KERNEL_RADIUS * KERNEL_RADIUS);
        let l = local_coord(n);
        let x = crate::grid::index_position(crate::grid::voxel_coord(origin, n));
        // Σk and Σk·p in `LANES` partial sums, particle i of a column in lane i mod LANES, added
        // up in a fixed order at the end. Branch-free: a particle beyond R weighs
        // (max(0, 1 − s²))³ = 0, and the lanes past a column's end weigh 0, so every lane runs
        // the same arithmetic and the loop vectorizes.
        let mut acc = [[0.0f32; LANES]; 4];
        let [px, py, pz] = &self.pos;
        for &(dx, dy, dz) in &COLUMNS {
            let run = self.column(l[0] + dx, l[1] + dy, l[2] - dz, l[2] + dz);
            let mut i = run.start;
            while i < run.end {
                let (cx, cy, cz) = (&px[i..i + LANES], &py[i..i + LANES], &pz[i..i + LANES]);
                for j in 0..LANES {
                    let e = [cx[j] - x[0], cy[j] - x[1], cz[j] - x[2]];
                    let t = (1.0 - dot(e, e) * inv_r2).max(0.0);
                    let k = t * t * t * ((i + j < run.end) as u32 as f32);
                    acc[0][j] += k;
                    acc[1][j] += k * cx[j];
                    acc[2][j] += k * cy[j];
                    acc[3][j] += k * cz[j];
                }
                i += LANES;
            }
        }
        let [mut wsum, mut sx, mut sy, mut sz] = acc.map(|lanes| {
            let pairs: [f32; 4] = std::array::from_fn(|j| lanes[2 * j] + lanes[2 * j + 1]);
            (pairs[0] + pairs[1]) + (pairs[2] + pairs[3])
        });
        for &(p, c, u) in &self.images {
            let side = (x[0] - c[0]) * u[0] + (x[1] - c[1]) * u[1] + (x[2] - c[2]) * u[2];
            if side >= -0.5 {
                let e = [p[0] - x[0], p[1] - x[1], p[2] - x[2]];
                let t = (1.0 - dot(e, e) * inv_r2).max(0.0);
                let k = t * t * t;
                wsum += k;
                sx += k * p[0];
                sy += k * p[1];
                sz += k * p[2];
            }
        }
        (wsum, [sx, sy, sz])
    }

    fn gather(
        &mut self,
        o: [i32; 3],
        row: &[u32; 27],
        buckets: &[crate::particles::Bucket],
        domain: &Domain,
        walls: &[[Option<f32>; 2]; 3],
    ) {
        self.start.clear();
        for v in &mut self.pos {
            v.clear();
        }
        for x in -REACH..8 + REACH {
            for y in -REACH..8 + REACH {
                for z in -REACH..8 + REACH {
                    self.start.push(self.pos[0].len() as u32);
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
                        for (v, c) in self.pos.iter_mut().zip(p) {
                            v.push(c);
                        }
                    }
                }
            }
        }
        self.start.push(self.pos[0].len() as u32);
        for v in &mut self.pos {
            v.extend([0.0; LANES]);
        }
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

    /// Fills `reached` from the gathered particles and images (of the tile at `o`).
    fn mark_reach(&mut self, o: [i32; 3]) {
        const SIDE: usize = HALO as usize;
        // Per halo column, its occupied cells as bits along z.
        let mut occupied = [0u16; SIDE * SIDE];
        for (c, w) in self.start.windows(2).enumerate() {
            if w[1] > w[0] {
                occupied[c / SIDE] |= 1 << (c % SIDE);
            }
        }
        for im in &self.images {
            let c = crate::particles::cell_of(im.0);
            let l: [i32; 3] = std::array::from_fn(|a| c[a] - o[a] + REACH);
            if l.iter().all(|&v| (0..HALO).contains(&v)) {
                occupied[l[0] as usize * SIDE + l[1] as usize] |= 1 << l[2];
            }
        }
        let within = |bits: u16, dz: i32| (-dz..=dz).fold(0u16, |m, d| m | shift(bits, d));
        for x in 0..8 {
            for y in 0..8 {
                let mut m = 0u16;
                for &(dx, dy, dz) in &COLUMNS {
                    let c = (x + dx + REACH) as usize * SIDE + (y + dy + REACH) as usize;
                    m |= within(occupied[c], dz);
                }
                self.reached[x as usize][y as usize] = m >> REACH;
            }
        }
    }

    /// Whether any particle or image lies in a cell the kernel of local voxel `n` reaches.
    #[inline]
    fn reaches(&self, n: usize) -> bool {
        self.reached[n >> 6][(n >> 3) & 7] >> (n & 7) & 1 != 0
    }

    /// The indices of the particles of the halo cells (x, y, z0..=z1), in tile-local cell
    /// coordinates.
    #[inline]
    fn column(&self, x: i32, y: i32, z0: i32, z1: i32) -> std::ops::Range<usize> {
        let cell = |z: i32| (((x + REACH) * HALO + y + REACH) * HALO + z + REACH) as usize;
        self.start[cell(z0)] as usize..self.start[cell(z1) + 1] as usize
    }
}

/// `bits` moved `d` places up (down for negative `d`).
#[inline]
fn shift(bits: u16, d: i32) -> u16 {
    if d >= 0 {
        bits << d
    } else {
        bits >> -d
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
    walls: &crate::advect::PositionClamp,
    h: f32,
) -> Vec<Vec<Image>> {
    let obstacles = ObstacleField::new(solid);
    particles
        .buckets
        .par_iter()
        .enumerate()
        .map(|(s, b)| {
            let mut out = Vec::new();
            if b.is_empty() {
                return out;
            }
            let ob = obstacles.around(topology, s);
            for &p in &b.pos {
                // Node distances sit at cell corners: cell-centred position + ½.
                let q = [p[0] + 0.5, p[1] + 0.5, p[2] + 0.5];
                let qn = walls.solid_nodes(q);
                // Beyond R for certain: a cell past R in the bound leaves room for rounding.
                if ob.surely_at_least(qn, (KERNEL_RADIUS + 1.0) * h) {
                    continue;
                }
                let d = ob.distance(qn) / h;
                if !(0.0..KERNEL_RADIUS).contains(&d) {
                    continue;
                }
                let mut g = [0.0f32; 3];
                for a in 0..3 {
                    let (mut hi, mut lo) = (q, q);
                    hi[a] += 0.25;
                    lo[a] -= 0.25;
                    let (hi, lo) = (walls.solid_nodes(hi), walls.solid_nodes(lo));
                    g[a] = (ob.distance(hi) - ob.distance(lo)) / (0.5 * h);
                }
                let n = norm(g);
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
///
/// Two passes over the tiles: the first finds each cell's kernel-weighted mean x̄ and weight Σk,
/// the second reads Σk back at x̄ (trilinearly, from the first pass's cells) to size the ball
/// there (`BallRule`).
pub fn particle_level_set(
    topology: &Topology,
    domain: &Domain,
    particles: &Particles,
    phi_grid: &Field<f32>,
    solid: Option<&Field<f32>>,
    band: f32,
    offset: SurfaceOffset,
) -> SubField<f32> {
    let h = domain.h() as f32;
    let skip_below = -(offset.radius() + 1.0) * h;
    let (weight, mean) = kernel_moments(topology, domain, particles, phi_grid, solid, skip_below);
    let ball = BallRule::new(offset, particles.per_cell_density());
    ball_distances(topology, &weight, &mean, &ball, band, h)
}

/// The first pass: Σk of each cell (0: no particle in reach; `DEEP`: below `skip_below`, where the
/// liquid is bulk) and the kernel-weighted mean x̄ (cell-centred index coordinates).
fn kernel_moments(
    topology: &Topology,
    domain: &Domain,
    particles: &Particles,
    phi_grid: &Field<f32>,
    solid: Option<&Field<f32>>,
    skip_below: f32,
) -> (SubField<f32>, SubField<[f32; 3]>) {
    let h = domain.h() as f32;
    let buckets = &particles.buckets;
    let walls = crate::advect::PositionClamp::new(domain);
    let images = solid.map(|f| obstacle_images(topology, particles, f, &walls, h));
    // Mirror planes of the walls, in cell-centred coordinates (−½ and n − ½).
    let walls: [[Option<f32>; 2]; 3] = std::array::from_fn(|a| {
        [
            (!domain.is_open(a, 0)).then_some(-0.5),
            (!domain.is_open(a, 1)).then_some(domain.cells[a] as f32 - 0.5),
        ]
    });
    // Only tiles with particles in reach hold moments.
    let reached = |s: usize| {
        topology
            .neighbors(s)
            .iter()
            .any(|&n| n != NO_SLOT && !buckets[n as usize].is_empty())
    };
    let mut weight = SubField::new(topology, 0.0f32, reached);
    let mut mean = SubField::new(topology, [0.0f32; 3], reached);
    weight
        .par_tiles_mut()
        .zip(mean.par_tiles_mut())
        .for_each_init(Halo::default, |halo, ((s, wt), (_, mt))| {
            let row = topology.neighbors(s);
            let g = phi_grid.tile(s);
            // A tile wholly below the union's reach keeps the grid's value: nothing to gather.
            if g.iter().all(|&v| v < skip_below) {
                wt.fill(DEEP);
                return;
            }
            let o = tile_origin(topology.coord(s));
            halo.gather(o, row, buckets, domain, &walls);
            if let Some(im) = &images {
                halo.gather_images(o, row, im);
            }
            halo.mark_reach(o);
            for n in 0..crate::grid::TILE_VOXELS {
                if g[n] < skip_below {
                    wt[n] = DEEP;
                    continue;
                }
                if !halo.reaches(n) {
                    continue;
                }
                let (wsum, sum) = halo.kernel_sum(o, n);
                if wsum > 0.0 {
                    wt[n] = wsum;
                    mt[n] = [sum[0] / wsum, sum[1] / wsum, sum[2] / wsum];
                }
            }
        });
    (weight, mean)
}

/// The second pass: φ_p (metres, clamped to ±band) from each cell's distance to x̄ less the
/// ball's radius, Σk read back at x̄ (trilinearly) to size the ball there.
fn ball_distances(
    topology: &Topology,
    weight: &SubField<f32>,
    mean: &SubField<[f32; 3]>,
    ball: &BallRule,
    band: f32,
    h: f32,
) -> SubField<f32> {
    let mut out = SubField::new(topology, band, |s| {
        weight.has(s) && weight.tile(s).iter().any(|&v| v != 0.0 && v != DEEP)
    });
    out.par_tiles_mut().for_each(|(s, t)| {
        let (w, m) = (weight.tile(s), mean.tile(s));
        let at_mean = Sampler::new(weight, topology, s);
        let o = tile_origin(topology.coord(s));
        for n in 0..crate::grid::TILE_VOXELS {
            if w[n] == 0.0 || w[n] == DEEP {
                continue;
            }
            let l = local_coord(n);
            let e = std::array::from_fn::<f32, 3, _>(|a| m[n][a] - (o[a] + l[a]) as f32);
            let dist = norm(e);
            let radius = ball.radius(w[n], at_mean.trilinear(m[n]), || {
                // Σk further along the line from the cell through x̄: a sheet's mid-plane
                // (its x̄) is its largest; past the x̄ of a flat or convex surface it grows.
                let mut most = 0.0f32;
                if dist > 1e-3 {
                    for step in [0.5, 1.0] {
                        let q = std::array::from_fn(|a| m[n][a] + step * e[a] / dist);
                        most = most.max(at_mean.trilinear(q));
                    }
                }
                most
            });
            let d = dist - radius;
            t[n] = (d * h).clamp(-band, band);
        }
    });
    out
}

/// The weight standing for "bulk liquid below the union's reach": never a reason to shrink.
const DEEP: f32 = f32::MAX;

/// How big the ball around x̄ is. Its full radius r̄ suits a dense surface; two readings of Σk
/// shrink it where the particles hold less liquid than a ball of r̄ would claim:
/// - Σk at the cell, below `DENSE_WEIGHT`: spray, whose particles are few in reach;
/// - Σk at a sheet's mid-plane, below that of a slab 2(r̄ − skin) thick: a sheet. Seen from a
///   cell beside a thin sheet, x̄ lies on the mid-plane, where Σk is the kernel integrated
///   across the sheet: it gives the sheet's thickness t whichever cell reads it, and the ball
///   becomes t/2 + skin. Σk is read at x̄ and half a cell and a cell further along the line
///   from the cell through x̄, and the largest counts: a sheet's mid-plane is its maximum,
///   while past the x̄ of a flat or convex surface Σk only grows, so those keep r̄ (read at x̄
///   alone, a cube lost 2.4 % instead of 0.6 % in its first step, and a spinning ball 1.5 % of
///   its angular momentum). Read at the cell, a dense surface would look thin from outside.
///   Without this reading every sheet would be 2r̄ thick whatever its particles held, and
///   splashes would gain volume with their area (+49 % on the obstacle course at 64 in 0.4 s).
///
/// A sheet's ball is never smaller than one particle's own volume ((3/4πn)^⅓ cells): a thin
/// filament or a lone drop is not a slab, and the slab reading would make it vanish.
struct BallRule {
    full: f32,
    dense: f32,
    density: f32,
    skin: f32,
    least: f32,
    /// Σk at x̄ from which the full radius holds.
    slab: f32,
}

impl BallRule {
    fn new(offset: SurfaceOffset, density: f32) -> Self {
        let full = offset.radius();
        let skin = offset.sheet_skin();
        BallRule {
            full,
            // Σk scales with the particle density; the reference is for 8 per cell.
            dense: DENSE_WEIGHT * density / 8.0,
            density,
            skin,
            least: (3.0 / (4.0 * std::f32::consts::PI * density)).cbrt(),
            slab: slab_weight(2.0 * (full - skin)) * density,
        }
    }

    /// The radius in cells, from Σk at the cell, at its mean x̄, and (asked for only where that
    /// leaves the full radius in doubt) the most Σk deeper along the line through x̄.
    #[inline]
    fn radius(&self, at_cell: f32, at_mean: f32, deeper: impl FnOnce() -> f32) -> f32 {
        let spray = self.full * (at_cell / self.dense).min(1.0).cbrt();
        if at_mean >= self.slab {
            return spray;
        }
        let at_mean = at_mean.max(deeper());
        if at_mean >= self.slab {
            return spray;
        }
        let sheet = 0.5 * slab_thickness(at_mean / self.density) + self.skin;
        spray.min(sheet.max(self.least))
    }
}

/// Σk per unit particle density at the mid-plane of a uniform slab `t` cells thick: 2π∫₀^{t/2}
/// (1 − z²/R²)⁴ dz for R = 2 (the kernel integrated over the plane).
fn slab_weight(t: f32) -> f32 {
    let u = (0.5 * t).min(KERNEL_RADIUS);
    let u2 = u * u;
    std::f32::consts::TAU
        * u
        * (1.0 - u2 / 3.0 + u2 * u2 * (3.0 / 40.0) - u2 * u2 * u2 / 112.0
            + u2 * u2 * u2 * u2 / 2304.0)
}

/// The slab thickness whose mid-plane weight is `s` (Newton from below; `slab_weight` is concave).
fn slab_thickness(s: f32) -> f32 {
    let mut t = s / std::f32::consts::PI;
    for _ in 0..5 {
        let q = 1.0 - t * t / 16.0;
        let d = std::f32::consts::PI * q * q * q * q;
        t += (s - slab_weight(t)) / d.max(1e-6);
    }
    t.min(2.0 * KERNEL_RADIUS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::{tile_of, TILE_DIM};
    use nalgebra::Matrix3;

    /// A closed 32³ box of unit cells, every tile active, a flat grid level set (nothing skipped),
    /// and particles at 8 per cell on a regular lattice filling `y` in [lo, hi) across the box.
    fn slab(lo: f32, hi: f32, offset: SurfaceOffset) -> (Topology, SubField<f32>) {
        let domain = Domain::walled_unit_cells([32; 3]);
        let n = 32 / TILE_DIM;
        let topology = Topology::from_tiles(
            (0..n).flat_map(|x| (0..n).flat_map(move |y| (0..n).map(move |z| [x, y, z]))),
        );
        let mut particles = Particles::new(&topology, Default::default(), 8);
        let layers = ((hi - lo) / 0.5).round() as i32;
        for i in 0..64 {
            for k in 0..64 {
                for j in 0..layers {
                    // Cell-centred coordinates: cell c spans [c − ½, c + ½).
                    let p = [
                        0.25 + 0.5 * i as f32 - 0.5,
                        lo + 0.25 + 0.5 * j as f32 - 0.5,
                        0.25 + 0.5 * k as f32 - 0.5,
                    ];
                    let c = crate::particles::cell_of(p);
                    let s = topology.slot(tile_of(c)).unwrap();
                    particles.buckets[s].push(p, [0.0; 3], Matrix3::zeros(), None, None);
                }
            }
        }
        particles.sort_buckets(&topology);
        let flat = Field::new(&topology, 0.0);
        let phi = particle_level_set(&topology, &domain, &particles, &flat, None, 8.0, offset);
        (topology, phi)
    }

    /// The liquid the solver counts in the column x = z = 16 (cells), and where φ crosses zero
    /// going up and down it (cell-corner coordinates, as a slab's `lo` and `hi` are).
    fn column(topology: &Topology, phi: &SubField<f32>) -> (f32, f32, f32) {
        let at = |y: i32| crate::grid::Voxels::voxel(phi, topology, [16, y, 16]);
        let volume = (0..32)
            .map(|y| super::super::cell_fraction(at(y), 1.0))
            .sum();
        let (mut bottom, mut top) = (f32::NAN, f32::NAN);
        for y in 0..31 {
            let (a, b) = (at(y), at(y + 1));
            let z = y as f32 + a / (a - b) + 0.5;
            if a > 0.0 && b <= 0.0 {
                bottom = z;
            }
            if a <= 0.0 && b > 0.0 {
                top = z;
            }
        }
        (volume, bottom, top)
    }

    #[test]
    fn a_sheet_holds_what_its_particles_hold() {
        // Sheets of one and two particle layers (half a cell and a cell of liquid), measured as
        // the solver measures volume (cell fractions; a sheet under a cell thick cannot be
        // resolved by the cells, so the sheets are placed where they count it exactly). The
        // surface on the particles should hold their own volume, down to the floor of one
        // particle's own ball (0.31 cells at 8 per cell: a single layer holds 0.62); the
        // half-cell calibration adds its quarter-cell skin on each side. Cells off the sheet see
        // its mean lean towards them (the nearer layer weighs more), which adds up to 0.1 cells
        // a side. Before the sheet reading, both calibrations made every thin sheet 2r̄ thick
        // whatever it held, so an added layer hardly added volume (0.2 cells for 0.5).
        for (offset, want) in [
            (SurfaceOffset::None, [0.62, 1.0]),
            (SurfaceOffset::HalfCell, [1.0, 1.5]),
        ] {
            let held = [0.5, 1.0].map(|t| {
                let (topology, phi) = slab(16.0, 16.0 + t, offset);
                column(&topology, &phi).0
            });
            for (got, want) in held.into_iter().zip(want) {
                assert!(
                    got > want - 0.1 && got < want + 0.22,
                    "{offset:?}: a sheet that should hold {want} holds {got:.3}"
                );
            }
            let layer = held[1] - held[0];
            assert!(
                (0.4..0.85).contains(&layer),
                "{offset:?}: a second layer of particles (0.5 cells) added {layer:.3}"
            );
        }
    }

    #[test]
    fn a_thick_layer_keeps_its_calibrated_surface() {
        // Ten cells of liquid: far thicker than the slab reading's reach, so the sheet rule must
        // leave each calibration's offset alone: the surface on the particles' boundary for the
        // 0.53 radius, about 0.57 cells beyond it for the half-cell ball (the continuum offsets
        // of a half-space).
        for (offset, lift) in [(SurfaceOffset::None, 0.0), (SurfaceOffset::HalfCell, 0.57)] {
            let (topology, phi) = slab(11.0, 21.0, offset);
            let (_, bottom, top) = column(&topology, &phi);
            for (side, got) in [("top", top - 21.0), ("bottom", 11.0 - bottom)] {
                assert!(
                    (got - lift).abs() < 0.1,
                    "{offset:?}: the {side} surface sits {got:.3} cells out"
                );
            }
        }
    }
}
