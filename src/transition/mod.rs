//! EXNB-FLIP's transition function θ (section 3.3, Algorithm 2): a heat γ from high-passed
//! velocity and level set near the surface, propagated into the particle band, carried and cooled
//! by the particles, and rasterised back as θ = min(1, the hottest particle per cell).
//!
//! Everything runs over the active tiles; the Gaussian filters are separable passes whose taps
//! cross tile faces through the neighbour table, and stop at the domain's walls (clamped reads).

use crate::grid::Domain;
use crate::grid::{
    local_coord, tile_origin, Field, Halo, Sampler, SubField, Topology, Voxels, TILE_VOXELS,
};
use crate::particles::{local_cell, Particles};
use crate::vec3::add;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// `[exnb]`: the heat / transition function of the paper's section 3.3.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExnbParams {
    /// Gaussian width σ of the high-pass filters, in cells.
    pub sigma: f64,
    /// Velocity amplification A_u.
    pub amp_velocity: f64,
    /// Geometry amplification A_g.
    pub amp_geometry: f64,
    /// Velocity threshold T_u.
    pub threshold_velocity: f64,
    /// Geometry threshold T_g.
    pub threshold_geometry: f64,
    /// Cooling rate α of particle heat, per second.
    pub cooling: f64,
    /// Fictional time step Δτ of heat propagation, in cells.
    pub propagation_dtau: f64,
    /// Propagation iterations; 0 ties the count to the particle band width.
    pub propagation_iterations: u32,
    /// Seeds this close to the surface (in cells) are snapped along the normal onto the
    /// particles' own surface layer (0: no snapping).
    pub snap_distance: f64,
    /// Advection of the grid level set where θ < 1, where it enters the blend:
    /// `maccormack` (the default: Enright at 64 shape error 0.099 instead of 0.23, volume
    /// +1.9 % instead of −16 %) or `semi-lagrangian` (the paper's). Where θ = 1 (the particles
    /// alone make the surface) it is advected as `solver.levelset_advection` says.
    pub cold_advection: crate::advect::Scheme,
}

impl Default for ExnbParams {
    fn default() -> Self {
        ExnbParams {
            sigma: 1.0,
            amp_velocity: 5.0,
            amp_geometry: 5.0,
            threshold_velocity: 0.2,
            threshold_geometry: 1.0,
            cooling: 10.0,
            propagation_dtau: 0.75,
            propagation_iterations: 4,
            snap_distance: 0.75,
            cold_advection: crate::advect::Scheme::MacCormack,
        }
    }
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

/// Where each separable pass of a blur runs so that the result is exact on a set of target tiles:
/// the last pass (z) on the targets, each earlier pass one tile further along the later passes'
/// axes (the taps reach at most one tile), and the input one tile further along x. The heat is
/// wanted only in the cells just under the surface, so the blurs of a deep pool skip its interior.
struct BlurRegion {
    /// Per slot, whether the blurred field's input is needed there.
    input: Vec<bool>,
    /// Per slot and pass (x, y, z), whether the pass runs there.
    passes: [Vec<bool>; 3],
}

impl BlurRegion {
    /// Every tile.
    pub fn all(topo: &Topology) -> Self {
        let every = vec![true; topo.len()];
        BlurRegion {
            input: every.clone(),
            passes: [every.clone(), every.clone(), every],
        }
    }

    /// Exact on the tiles where `target` is set.
    pub fn around(topo: &Topology, target: Vec<bool>) -> Self {
        let grow = |set: &[bool], axis: usize| -> Vec<bool> {
            let mut out = set.to_vec();
            for (s, _) in set.iter().enumerate().filter(|e| *e.1) {
                for side in [-1, 1] {
                    let mut d = [0; 3];
                    d[axis] = side;
                    if let Some(n) = topo.neighbor(s, d) {
                        out[n] = true;
                    }
                }
            }
            out
        };
        let y = grow(&target, 2);
        let x = grow(&y, 1);
        BlurRegion {
            input: grow(&x, 0),
            passes: [x, y, target],
        }
    }

    /// Whether the blur is wanted on tile `s`.
    pub fn target(&self, s: usize) -> bool {
        self.passes[2][s]
    }
}

/// One separable Gaussian pass along `axis` over every voxel of the tiles in `region` (elsewhere
/// the background). Reads beyond a closed wall take the wall cell's value, so a field
/// flat along the wall stays flat.
fn blur_axis(
    topo: &Topology,
    domain: &Domain,
    src: &(impl Voxels + Sync),
    axis: usize,
    w: &[f32],
    region: &[bool],
) -> SubField<f32> {
    let k = (w.len() / 2) as i32;
    let reach = 8 + 2 * k as usize;
    let mut out = SubField::new(topo, src.background(), |s| region[s]);
    out.par_tiles_mut().for_each(|(s, t)| {
        let nb = src.neighborhood(topo, s);
        let o = tile_origin(topo.coord(s));
        let interior = domain.tile_is_interior(topo.coord(s));
        let (b, c) = ((axis + 1) % 3, (axis + 2) % 3);
        // One row along `axis` at a time: its 8 + 2K inputs gathered once, then convolved.
        let mut line = [0.0f32; 8 + 16];
        for u in 0..8 {
            for v in 0..8 {
                let mut q = [0i32; 3];
                q[b] = u;
                q[c] = v;
                for (i, slot) in line[..reach].iter_mut().enumerate() {
                    q[axis] = i as i32 - k;
                    let r = if interior {
                        q
                    } else {
                        let g = domain.clamp_walls(add(o, q));
                        [g[0] - o[0], g[1] - o[1], g[2] - o[2]]
                    };
                    *slot = nb.at(r[0], r[1], r[2]);
                }
                for i in 0..8 {
                    let mut acc = 0.0f32;
                    for (j, wj) in w.iter().enumerate() {
                        acc += wj * line[i + j];
                    }
                    q[axis] = i as i32;
                    t[((q[0] << 6) | (q[1] << 3) | q[2]) as usize] = acc;
                }
            }
        }
    });
    out
}

/// G(σ) ∗ f by three separable passes.
pub fn gaussian(topo: &Topology, domain: &Domain, f: &Field<f32>, sigma: f32) -> SubField<f32> {
    gaussian_in(topo, domain, f, sigma, &BlurRegion::all(topo))
}

/// G(σ) ∗ f, exact on the target tiles of `region` (and held only on the tiles each pass needs).
fn gaussian_in(
    topo: &Topology,
    domain: &Domain,
    f: &(impl Voxels + Sync),
    sigma: f32,
    region: &BlurRegion,
) -> SubField<f32> {
    let w = taps(sigma);
    let a = blur_axis(topo, domain, f, 0, &w, &region.passes[0]);
    let b = blur_axis(topo, domain, &a, 1, &w, &region.passes[1]);
    blur_axis(topo, domain, &b, 2, &w, &region.passes[2])
}

/// The cell-centred velocity components (mean of each cell's two faces) on the tiles marked in
/// `region`.
fn cell_velocity(topo: &Topology, vel: &[Field<f32>; 3], region: &[bool]) -> [SubField<f32>; 3] {
    std::array::from_fn(|a| {
        let mut out = SubField::new(topo, 0.0f32, |s| region[s]);
        out.par_tiles_mut().for_each(|(s, t)| {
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
) -> SubField<f32> {
    velocity_highpass_in(topo, domain, vel, sigma, &BlurRegion::all(topo))
}

/// |q| on the target tiles of `region` (zero elsewhere).
fn velocity_highpass_in(
    topo: &Topology,
    domain: &Domain,
    vel: &[Field<f32>; 3],
    sigma: f32,
    region: &BlurRegion,
) -> SubField<f32> {
    let u = cell_velocity(topo, vel, &region.input);
    let smooth: Vec<SubField<f32>> = u
        .iter()
        .map(|c| gaussian_in(topo, domain, c, sigma, region))
        .collect();
    let mut out = SubField::new(topo, 0.0f32, |s| region.target(s));
    out.par_tiles_mut().for_each(|(s, t)| {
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
) -> SubField<f32> {
    pseudo_curvature_in(topo, domain, phi, sigma, &BlurRegion::all(topo))
}

/// c on the target tiles of `region` (zero elsewhere).
fn pseudo_curvature_in(
    topo: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    sigma: f32,
    region: &BlurRegion,
) -> SubField<f32> {
    let smooth = gaussian_in(topo, domain, phi, sigma, region);
    let mut out = SubField::new(topo, 0.0f32, |s| region.target(s));
    out.par_tiles_mut().for_each(|(s, t)| {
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
    p: &ExnbParams,
) -> SubField<f32> {
    let h = domain.h() as f32;
    let heated = |v: f32| v < 0.0 && v >= -h;
    let surface: Vec<bool> = (0..topo.len())
        .into_par_iter()
        .map(|s| {
            let ph = phi.tile(s);
            topo.active_mask(s).iter_ones().any(|n| heated(ph[n]))
        })
        .collect();
    let region = BlurRegion::around(topo, surface);
    let q = (p.amp_velocity > 0.0)
        .then(|| velocity_highpass_in(topo, domain, vel, p.sigma as f32, &region));
    let c = (p.amp_geometry > 0.0)
        .then(|| pseudo_curvature_in(topo, domain, phi, p.sigma as f32, &region));
    let mut out = SubField::new(topo, 0.0f32, |s| region.target(s));
    out.par_tiles_mut().for_each(|(s, t)| {
        let ph = phi.tile(s);
        for n in topo.active_mask(s).iter_ones() {
            if !heated(ph[n]) {
                continue;
            }
            let gu = q.as_ref().map_or(0.0, |q| {
                (p.amp_velocity as f32 * q.tile(s)[n].min(1.0) - p.threshold_velocity as f32)
                    .max(0.0)
            });
            let gg = c.as_ref().map_or(0.0, |c| {
                (p.amp_geometry as f32 * c.tile(s)[n].abs() / h - p.threshold_geometry as f32)
                    .max(0.0)
            });
            t[n] = gu.max(gg);
        }
    });
    out
}

/// γ → γ*: `iterations` explicit steps of ∂γ/∂τ = |∇γ| (first-order upwind, Δτ in cells) over
/// the liquid down to `depth` below the surface. Each cell moves towards its larger neighbours and
/// never past the largest, so local maxima stay fixed and heat fades as it travels inwards. Held
/// on the tiles that reach that deep only (γ's tiles are among them): elsewhere it stays zero.
/// `halo`'s ghosts are refreshed from γ and after every step (γ must be exact on the owned tiles,
/// φ fresh on the ghosts, so that both sides agree on which ghosts have blocks).
#[allow(clippy::too_many_arguments)]
pub fn propagate(
    topo: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    gamma: SubField<f32>,
    depth: f32,
    dtau: f32,
    iterations: u32,
    halo: &dyn Halo,
) -> SubField<f32> {
    let within = |v: f32| v < 0.0 && v >= -depth;
    let mut g = SubField::new(topo, gamma.background(), |s| {
        gamma.has(s)
            || topo
                .active_mask(s)
                .iter_ones()
                .any(|n| within(phi.tile(s)[n]))
    });
    g.par_tiles_mut().for_each(|(s, t)| *t = *gamma.tile(s));
    drop(gamma);
    halo.refresh_sub(&mut g);
    for _ in 0..iterations {
        let mut next = g.clone();
        next.par_tiles_mut().for_each(|(s, t)| {
            let nb = g.neighborhood(topo, s);
            let ph = phi.tile(s);
            let o = tile_origin(topo.coord(s));
            for n in topo.active_mask(s).iter_ones() {
                if !within(ph[n]) {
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
                        let c = add(o, q);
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
        halo.refresh_sub(&mut next);
        g = next;
    }
    g
}

/// Algorithm 2, steps 4–5, and the removals of section 3.3.3: liquid particles cool by `cool`
/// (α Δt), then take the larger of their heat and γ* where they were when γ* was computed (a
/// step's travel back, `pos − vel·back`, `back` = Δt/Δx: γ* is the step's start, and a feature
/// moving a cell a step would otherwise never be reheated); those left with no heat are removed.
/// Ballistic particles keep their heat. Returns how many were removed.
pub fn cool_and_heat(
    topo: &Topology,
    particles: &mut Particles,
    gamma_star: &SubField<f32>,
    cool: f32,
    back: f32,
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
                let (p, v) = (b.pos[i], b.vel[i]);
                let was = std::array::from_fn(|a| p[a] - v[a] * back);
                b.heat[i] = (b.heat[i] - cool).max(sm.trilinear(was));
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
/// The owned tiles from their particles, the near ghosts refreshed from their owners.
pub fn rasterize(topo: &Topology, particles: &Particles, halo: &dyn Halo) -> Field<f32> {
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
    halo.refresh(&mut theta);
    theta
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A restricted blur is the full blur, bit for bit, on its target tiles: the tiles of a
    /// 32×24×16 box (walls on every side, so the clamped reads are exercised too), with one target
    /// tile in a corner and one inside, and an irregular field.
    #[test]
    fn a_restricted_blur_is_exact_on_its_targets() {
        let domain = Domain::walled_unit_cells([32, 24, 16]);
        let topo = Topology::from_tiles(
            (0..4).flat_map(|x| (0..3).flat_map(move |y| (0..2).map(move |z| [x, y, z]))),
        );
        let mut f = Field::new(&topo, 0.0f32);
        for (s, t) in f.tiles_mut().iter_mut().enumerate() {
            for (n, v) in t.iter_mut().enumerate() {
                *v = ((s * 7919 + n * 104729) % 1000) as f32 / 1000.0 - 0.5;
            }
        }
        let mut target = vec![false; topo.len()];
        for t in [[0, 0, 0], [2, 1, 1]] {
            target[topo.slot(t).unwrap()] = true;
        }
        let region = BlurRegion::around(&topo, target.clone());
        let some = gaussian_in(&topo, &domain, &f, 1.5, &region);
        let all = gaussian(&topo, &domain, &f, 1.5);
        for (s, wanted) in target.iter().enumerate() {
            if *wanted {
                assert_eq!(some.tile(s), all.tile(s), "tile {:?}", topo.coord(s));
            }
        }
        // The region stays local: a far tile is never blurred.
        assert!(!region.passes[0][topo.slot([3, 2, 0]).unwrap()]);
    }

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
