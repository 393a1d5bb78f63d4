//! EXNB-FLIP's transition function θ (section 3.3, Algorithm 2): a heat γ from high-passed
//! velocity and level set near the surface, propagated into the particle band, carried and cooled
//! by the particles, and rasterised back as θ = min(1, the hottest particle per cell).
//!
//! Everything runs over the active tiles; the Gaussian filters are separable passes whose taps
//! cross tile faces through the neighbour table, and stop at the domain's walls (clamped reads).

use crate::grid::{local_coord, tile_origin, Field, Sampler, Topology, TILE_VOXELS};
use crate::particles::{local_cell, Particles};
use crate::sim::domain::Domain;
use rayon::prelude::*;

/// The heat function's parameters (equations 3–6), σ in cells.
#[derive(Clone, Copy, Debug)]
pub struct HeatParams {
    /// Gaussian width σ in cells.
    pub sigma: f32,
    /// A_u.
    pub amp_velocity: f32,
    /// A_g.
    pub amp_geometry: f32,
    /// T_u.
    pub threshold_velocity: f32,
    /// T_g.
    pub threshold_geometry: f32,
}

/// Normalised 1-D Gaussian taps for offsets −K..=K, K = ⌈3σ⌉ (at most 8, one tile).
fn taps(sigma: f32) -> Vec<f32> {
    let k = ((3.0 * sigma).ceil() as i32).clamp(1, 8);
    let w: Vec<f64> = (-k..=k)
        .map(|i| (-(i * i) as f64 / (2.0 * (sigma as f64).powi(2))).exp())
        .collect();
    let sum: f64 = w.iter().sum();
    w.iter().map(|v| (v / sum) as f32).collect()
}

/// One separable Gaussian pass along `axis` over every active voxel. Reads beyond a closed wall
/// take the wall cell's value, so a field flat along the wall stays flat.
fn blur_axis(
    topo: &Topology,
    domain: &Domain,
    src: &Field<f32>,
    axis: usize,
    w: &[f32],
) -> Field<f32> {
    let k = (w.len() / 2) as i32;
    let mut out = Field::new(topo, src.background());
    out.tiles_mut()
        .par_iter_mut()
        .enumerate()
        .for_each(|(s, t)| {
            let nb = src.neighborhood(topo, s);
            let o = tile_origin(topo.coord(s));
            let interior = domain.tile_is_interior(topo.coord(s));
            for (n, v) in t.iter_mut().enumerate() {
                let l = local_coord(n);
                let mut acc = 0.0f32;
                for (j, wj) in w.iter().enumerate() {
                    let mut q = l;
                    q[axis] += j as i32 - k;
                    if !interior {
                        let g = domain.clamp_walls([o[0] + q[0], o[1] + q[1], o[2] + q[2]]);
                        q = [g[0] - o[0], g[1] - o[1], g[2] - o[2]];
                    }
                    acc += wj * nb.at(q[0], q[1], q[2]);
                }
                *v = acc;
            }
        });
    out
}

/// G(σ) ∗ f by three separable passes.
pub fn gaussian(topo: &Topology, domain: &Domain, f: &Field<f32>, sigma: f32) -> Field<f32> {
    let w = taps(sigma);
    let a = blur_axis(topo, domain, f, 0, &w);
    let b = blur_axis(topo, domain, &a, 1, &w);
    blur_axis(topo, domain, &b, 2, &w)
}

/// The cell-centred velocity components (mean of each cell's two faces).
fn cell_velocity(topo: &Topology, vel: &[Field<f32>; 3]) -> [Field<f32>; 3] {
    std::array::from_fn(|a| {
        let mut out = Field::new(topo, 0.0f32);
        out.tiles_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, t)| {
                let nb = vel[a].neighborhood(topo, s);
                for (n, v) in t.iter_mut().enumerate() {
                    let mut hi = local_coord(n);
                    hi[a] += 1;
                    *v = 0.5 * (nb.home()[n] + nb.at(hi[0], hi[1], hi[2]));
                }
            });
        out
    })
}

/// |q| (equation 3): the speed of the velocity's high-pass u − G ∗ u, per cell (m/s). Zero for a
/// uniform translation.
pub fn velocity_highpass(
    topo: &Topology,
    domain: &Domain,
    vel: &[Field<f32>; 3],
    sigma: f32,
) -> Field<f32> {
    let u = cell_velocity(topo, vel);
    let smooth: Vec<Field<f32>> = u.iter().map(|c| gaussian(topo, domain, c, sigma)).collect();
    let mut out = Field::new(topo, 0.0f32);
    out.tiles_mut()
        .par_iter_mut()
        .enumerate()
        .for_each(|(s, t)| {
            for (n, v) in t.iter_mut().enumerate() {
                let mut sq = 0.0f32;
                for a in 0..3 {
                    let d = u[a].tile(s)[n] - smooth[a].tile(s)[n];
                    sq += d * d;
                }
                *v = sq.sqrt();
            }
        });
    out
}

/// c (equation 4): the pseudo-curvature φ − G ∗ φ, per cell (m). Zero on a flat surface.
pub fn pseudo_curvature(
    topo: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    sigma: f32,
) -> Field<f32> {
    let smooth = gaussian(topo, domain, phi, sigma);
    let mut out = Field::new(topo, 0.0f32);
    out.tiles_mut()
        .par_iter_mut()
        .enumerate()
        .for_each(|(s, t)| {
            let (p, g) = (phi.tile(s), smooth.tile(s));
            for n in 0..TILE_VOXELS {
                t[n] = p[n] - g[n];
            }
        });
    out
}

/// γ (equations 5–6) in the liquid cells within one cell of the surface; zero elsewhere.
pub fn heat(
    topo: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    vel: &[Field<f32>; 3],
    p: &HeatParams,
) -> Field<f32> {
    let h = domain.h() as f32;
    let q = (p.amp_velocity > 0.0).then(|| velocity_highpass(topo, domain, vel, p.sigma));
    let c = (p.amp_geometry > 0.0).then(|| pseudo_curvature(topo, domain, phi, p.sigma));
    let mut out = Field::new(topo, 0.0f32);
    out.tiles_mut()
        .par_iter_mut()
        .enumerate()
        .for_each(|(s, t)| {
            let ph = phi.tile(s);
            for n in topo.active_mask(s).iter_ones() {
                if !(ph[n] < 0.0 && ph[n] >= -h) {
                    continue;
                }
                let gu = q.as_ref().map_or(0.0, |q| {
                    (p.amp_velocity * q.tile(s)[n].min(1.0) - p.threshold_velocity).max(0.0)
                });
                let gg = c.as_ref().map_or(0.0, |c| {
                    (p.amp_geometry * c.tile(s)[n].abs() / h - p.threshold_geometry).max(0.0)
                });
                t[n] = gu.max(gg);
            }
        });
    out
}

/// γ → γ*: `iterations` explicit steps of ∂γ/∂τ = |∇γ| (first-order upwind, Δτ in cells) over
/// the liquid down to `depth` below the surface. Each cell moves towards its larger neighbours and
/// never past the largest, so local maxima stay fixed and heat fades as it travels inwards.
pub fn propagate(
    topo: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    gamma: Field<f32>,
    depth: f32,
    dtau: f32,
    iterations: u32,
) -> Field<f32> {
    let mut g = gamma;
    for _ in 0..iterations {
        let mut next = g.clone();
        next.tiles_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(s, t)| {
                let nb = g.neighborhood(topo, s);
                let ph = phi.tile(s);
                let o = tile_origin(topo.coord(s));
                for n in topo.active_mask(s).iter_ones() {
                    if !(ph[n] < 0.0 && ph[n] >= -depth) {
                        continue;
                    }
                    let l = local_coord(n);
                    let here = nb.home()[n];
                    let (mut sq, mut top) = (0.0f32, here);
                    for a in 0..3 {
                        let mut up = 0.0f32;
                        for side in [-1, 1] {
                            let mut q = l;
                            q[a] += side;
                            let c = [o[0] + q[0], o[1] + q[1], o[2] + q[2]];
                            if !domain.contains(c) {
                                continue;
                            }
                            let v = nb.at(q[0], q[1], q[2]);
                            up = up.max(v - here);
                            top = top.max(v);
                        }
                        sq += up * up;
                    }
                    if sq > 0.0 {
                        t[n] = (here + dtau * sq.sqrt()).min(top);
                    }
                }
            });
        g = next;
    }
    g
}

/// Algorithm 2, steps 4–5, and the removals of section 3.3.3: liquid particles cool by `cool`
/// (α Δt), then take the larger of their heat and γ* where they are; those left with no heat are
/// removed. Ballistic particles keep their heat. Returns how many were removed.
pub fn cool_and_heat(
    topo: &Topology,
    particles: &mut Particles,
    gamma_star: &Field<f32>,
    cool: f32,
) -> usize {
    particles
        .buckets
        .par_iter_mut()
        .enumerate()
        .map(|(s, b)| {
            if b.is_empty() {
                return 0;
            }
            let sm = Sampler::new(gamma_star, topo, s);
            for i in 0..b.len() {
                b.heat[i] = (b.heat[i] - cool).max(sm.trilinear(b.pos[i]));
            }
            let before = b.len();
            let heat = b.heat.clone();
            b.retain_indices(|i| heat[i] > 0.0);
            b.sort_by_cell(tile_origin(topo.coord(s)));
            before - b.len()
        })
        .sum()
}

/// θ (section 3.3.4): per cell the hottest liquid particle's heat, clamped to 1; 0 without one.
pub fn rasterize(topo: &Topology, particles: &Particles) -> Field<f32> {
    let mut theta = Field::new(topo, 0.0f32);
    theta
        .tiles_mut()
        .par_iter_mut()
        .enumerate()
        .for_each(|(s, t)| {
            let b = &particles.buckets[s];
            let o = tile_origin(topo.coord(s));
            for i in 0..b.len() {
                let c = local_cell(b.pos[i], o);
                t[c] = t[c].max(b.heat[i].min(1.0));
            }
        });
    theta
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taps_are_normalised_and_symmetric() {
        let w = taps(1.0);
        assert_eq!(w.len(), 7);
        let sum: f32 = w.iter().sum();
        assert!((sum - 1.0).abs() < 1e-6);
        for i in 0..3 {
            assert_eq!(w[i], w[6 - i]);
        }
        assert!(w[3] > w[2] && w[2] > w[1]);
    }
}
