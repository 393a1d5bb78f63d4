//! Output-only smoothing of a level set: a few explicit steps of mean-curvature flow on the band
//! (OpenVDB's `LevelSetFilter::meanCurvature`), then one constant shift of the band that gives
//! back the liquid volume the flow took.
//!
//! Mean-curvature flow moves the surface only where it bends, at a speed set by the curvature:
//! a flat sheet of any thickness stays exactly where it is (both of its faces are flat), bumps a
//! few cells across decay within a few steps, and a drop of radius r cells shrinks by about
//! 2·(steps/6)/r cells. The shift spreads the volume the flow took over the whole surface, so the
//! written liquid keeps the simulated volume to a fraction of a per mille.

use crate::grid::{local_coord, tile_origin, Coord, Domain, Field, Halo, Topology, TILE_VOXELS};
use rayon::prelude::*;

/// The flow's step in cells²: explicit central differences are stable below 1/6 in 3-D.
const STEP: f32 = 1.0 / 6.0;

/// What a smoothing did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Smoothed {
    /// Liquid volume before (m³), as [`super::liquid_volume`] counts it.
    pub volume_before: f64,
    /// Liquid volume after the flow, before the shift (m³).
    pub volume_flowed: f64,
    /// Liquid volume written (m³).
    pub volume_after: f64,
    /// Steps of the flow taken: fewer than asked where another would move the surface more
    /// than a cell inward past a liquid cell, or no shift within a cell could give the volume
    /// back (the flow was erasing a thin sheet or small pieces: a 1.5-cell sheet falling
    /// vanishes by 16 steps, a drop of 2.2 cells' radius beside a pool is written empty at 20).
    pub steps: u32,
}

/// Smooths `phi` (signed distance in metres, clamped to ±`band`) by `steps` steps of
/// mean-curvature flow and restores its liquid volume. Across closed walls the stencil reads the
/// nearest cell inside (the surface meets a wall at a right angle); cells in `solid` count no
/// volume. Ghost tiles are refreshed before each step and on return. Collective.
pub fn smooth(
    topology: &Topology,
    domain: &Domain,
    phi: &mut Field<f32>,
    band: f32,
    solid: Option<&Field<f32>>,
    steps: u32,
    halo: &dyn Halo,
) -> Smoothed {
    let h = domain.h() as f32;
    halo.refresh(phi);
    let volume_before = volume_and_slope(topology, domain, phi, solid, 0.0, halo).0;
    if steps == 0 {
        return Smoothed {
            volume_before,
            volume_flowed: volume_before,
            volume_after: volume_before,
            steps: 0,
        };
    }
    // The liquid cells before the flow, and how deep: no step may leave one receded by more
    // than a cell, so no piece whose deepest cell is a cell inside is erased (half a cell
    // stopped the default two steps at a box's corners).
    let start: Vec<[f32; TILE_VOXELS]> = phi.tiles().to_vec();
    let mut taken = 0;
    for _ in 0..steps {
        let work: Vec<usize> = (0..topology.len())
            .into_par_iter()
            .filter(|&s| halo.owns(s) && phi.tile(s).iter().any(|v| v.abs() < band))
            .collect();
        let mut flowed: Vec<[f32; TILE_VOXELS]> = work
            .par_iter()
            .map(|&s| flow_tile(topology, domain, phi, s, band, h))
            .collect();
        for (&s, t) in work.iter().zip(flowed.iter_mut()) {
            std::mem::swap(phi.tile_mut(s), t);
        }
        halo.refresh(phi);
        let most = volume_and_slope(topology, domain, phi, solid, -h, halo).0;
        if most < volume_before || receded(topology, phi, &start, &work, solid, h, halo) {
            // Undone: `flowed` holds the tiles as they were.
            for (&s, t) in work.iter().zip(flowed.iter()) {
                *phi.tile_mut(s) = *t;
            }
            halo.refresh(phi);
            break;
        }
        taken += 1;
    }
    // The shift c with V(φ + c) = V₀, by Newton's method on the cell-fraction volume (piecewise
    // linear in c, so two or three iterations reach it to rounding).
    let volume_flowed = volume_and_slope(topology, domain, phi, solid, 0.0, halo).0;
    let mut shift = 0.0f32;
    for _ in 0..4 {
        let (v, slope) = volume_and_slope(topology, domain, phi, solid, shift, halo);
        if slope <= 0.0 || (v - volume_before).abs() <= 1e-9 * volume_before.abs() {
            break;
        }
        shift += ((v - volume_before) / slope) as f32;
        shift = shift.clamp(-h, h);
    }
    phi.tiles_mut().par_iter_mut().for_each(|t| {
        for v in t.iter_mut() {
            if v.abs() < band {
                *v = (*v + shift).clamp(-band, band);
            }
        }
    });
    halo.refresh(phi);
    let volume_after = volume_and_slope(topology, domain, phi, solid, 0.0, halo).0;
    Smoothed {
        volume_before,
        volume_flowed,
        volume_after,
        steps: taken,
    }
}

/// Whether a cell of the owned tiles `work` that was liquid in `start` lies more than a cell
/// further outside in `phi` (the flow is thinning a piece away). Cells in `solid` are not
/// liquid, as the volume does not count them: the level set extended into an obstacle has kinks
/// there that the flow moves fast, and counting them stopped every frame of the obstacle course
/// before its first step. Collective.
fn receded(
    topology: &Topology,
    phi: &Field<f32>,
    start: &[[f32; TILE_VOXELS]],
    work: &[usize],
    solid: Option<&Field<f32>>,
    h: f32,
    halo: &dyn Halo,
) -> bool {
    let mut count = vec![0.0f64; topology.len()];
    let found: Vec<(usize, f64)> = work
        .par_iter()
        .map(|&s| {
            let (before, after) = (&start[s], phi.tile(s));
            let nodes = solid.map(|f| f.neighborhood(topology, s));
            let n = (0..TILE_VOXELS)
                .filter(|&n| before[n] < 0.0 && after[n] > before[n] + h)
                .filter(|&n| !nodes.as_ref().is_some_and(|nb| super::cell_in_solid(nb, n)))
                .count();
            (s, n as f64)
        })
        .collect();
    for (s, n) in found {
        count[s] = n;
    }
    halo.sum(topology, &count) > 0.0
}

/// One step of φ ← φ + Δt·κ|∇φ| on tile `s` (in cell units), for the voxels inside the domain
/// and the band; the rest keep their values.
fn flow_tile(
    topology: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    s: usize,
    band: f32,
    h: f32,
) -> [f32; TILE_VOXELS] {
    let tile = topology.coord(s);
    let home = phi.tile(s);
    let nb = phi.neighborhood(topology, s);
    let mask = topology.active_mask(s);
    let origin = tile_origin(tile);
    let interior = domain.tile_is_interior(tile);
    let mut out = *home;
    for n in mask.iter_ones() {
        if home[n].abs() >= band {
            continue;
        }
        let l = local_coord(n);
        // φ/h at offset d, the stencil mirrored across closed walls.
        let at = |d: Coord| -> f32 {
            let mut c = [l[0] + d[0], l[1] + d[1], l[2] + d[2]];
            if !interior {
                let g = domain.clamp_walls([origin[0] + c[0], origin[1] + c[1], origin[2] + c[2]]);
                c = [g[0] - origin[0], g[1] - origin[1], g[2] - origin[2]];
            }
            nb.at(c[0], c[1], c[2]) / h
        };
        let c = home[n] / h;
        let unit = |a: usize, sign: i32| {
            let mut d = [0; 3];
            d[a] = sign;
            d
        };
        let mut grad = [0.0f32; 3];
        let mut second = [[0.0f32; 3]; 3];
        for a in 0..3 {
            let (p, m) = (at(unit(a, 1)), at(unit(a, -1)));
            grad[a] = 0.5 * (p - m);
            second[a][a] = p - 2.0 * c + m;
            for b in a + 1..3 {
                let mut pp = unit(a, 1);
                pp[b] = 1;
                let mut mm = unit(a, -1);
                mm[b] = -1;
                let mut pm = unit(a, 1);
                pm[b] = -1;
                let mut mp = unit(a, -1);
                mp[b] = 1;
                let v = 0.25 * (at(pp) + at(mm) - at(pm) - at(mp));
                second[a][b] = v;
                second[b][a] = v;
            }
        }
        let g2 = grad[0] * grad[0] + grad[1] * grad[1] + grad[2] * grad[2];
        // Where the gradient vanishes (the middle of a sheet, a kink) the normal is undefined:
        // the flow leaves the value alone.
        if g2 < 1e-6 {
            continue;
        }
        let mut num = 0.0f32;
        for a in 0..3 {
            for b in 0..3 {
                let delta = if a == b { g2 } else { 0.0 };
                num += (delta - grad[a] * grad[b]) * second[a][b];
            }
        }
        let speed = num / g2;
        out[n] = ((c + STEP * speed) * h).clamp(-band, band);
    }
    out
}

/// The liquid volume of φ + `shift` (m³) and its derivative with respect to `shift` (m²,
/// negative: raising φ shrinks the liquid), over every process's owned tiles. Collective.
fn volume_and_slope(
    topology: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    solid: Option<&Field<f32>>,
    shift: f32,
    halo: &dyn Halo,
) -> (f64, f64) {
    let h = domain.h() as f32;
    let cell = domain.h().powi(3);
    let parts: Vec<(f64, f64)> = (0..topology.len())
        .into_par_iter()
        .map(|s| {
            let t = phi.tile(s);
            let nodes = solid.map(|f| f.neighborhood(topology, s));
            let (mut volume, mut linear) = (0.0f64, 0u32);
            for n in topology.active_mask(s).iter_ones() {
                if nodes.as_ref().is_some_and(|nb| super::cell_in_solid(nb, n)) {
                    continue;
                }
                let f = super::cell_fraction(t[n] + shift, h);
                volume += f as f64;
                linear += (f > 0.0 && f < 1.0) as u32;
            }
            (volume * cell, linear as f64 * cell / h as f64)
        })
        .collect();
    let (v, d): (Vec<f64>, Vec<f64>) = parts.into_iter().unzip();
    (halo.sum(topology, &v), halo.sum(topology, &d))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::{Boundary, Transform, WholeGrid, TILE_DIM};

    const N: i32 = 48;

    /// A closed N³ box of unit cells with every tile present, and φ sampled from `sdf` (cell
    /// centres at integer coordinates), clamped to ±`BAND`.
    fn field(sdf: impl Fn([f32; 3]) -> f32 + Sync) -> (Topology, Domain, Field<f32>) {
        let domain = Domain {
            transform: Transform {
                origin: [-0.5; 3],
                voxel_size: 1.0,
            },
            cells: [N; 3],
            boundary: [[Boundary::Wall; 2]; 3],
        };
        let t = N / TILE_DIM;
        let topology = Topology::from_tiles(
            (0..t).flat_map(|x| (0..t).flat_map(move |y| (0..t).map(move |z| [x, y, z]))),
        );
        let mut phi = Field::new(&topology, BAND);
        for s in 0..topology.len() {
            let o = tile_origin(topology.coord(s));
            for (n, v) in phi.tile_mut(s).iter_mut().enumerate() {
                let l = local_coord(n);
                let p = [
                    (o[0] + l[0]) as f32,
                    (o[1] + l[1]) as f32,
                    (o[2] + l[2]) as f32,
                ];
                *v = sdf(p).clamp(-BAND, BAND);
            }
        }
        (topology, domain, phi)
    }

    const BAND: f32 = 4.0;

    fn sphere(r: f32, bumps: f32) -> impl Fn([f32; 3]) -> f32 + Sync {
        move |p| {
            let d = [p[0] - 23.7, p[1] - 24.2, p[2] - 23.9];
            let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            // A bump pattern about four cells across on a sphere of radius 12.
            let wave = (1.6 * d[0]).sin() * (1.6 * d[1]).sin() * (1.6 * d[2]).sin();
            len - r - bumps * wave
        }
    }

    /// Root-mean-square distance from `r` of the zero crossings along the grid's x edges,
    /// measured from the sphere's centre.
    fn roughness(topology: &Topology, phi: &Field<f32>, r: f32) -> f64 {
        let at = |c: Coord| crate::grid::Voxels::voxel(phi, topology, c);
        let (mut sum, mut count) = (0.0f64, 0u32);
        for x in 0..N - 1 {
            for y in 0..N {
                for z in 0..N {
                    let (a, b) = (at([x, y, z]), at([x + 1, y, z]));
                    if (a < 0.0) != (b < 0.0) {
                        let px = x as f32 + a / (a - b);
                        let d = [px - 23.7, y as f32 - 24.2, z as f32 - 23.9];
                        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                        sum += ((len - r) as f64).powi(2);
                        count += 1;
                    }
                }
            }
        }
        (sum / count as f64).sqrt()
    }

    #[test]
    fn a_sphere_keeps_its_volume_and_a_noisy_one_loses_its_bumps() {
        let r = 12.0;
        let (topo, domain, mut phi) = field(sphere(r, 0.0));
        let before = smooth(&topo, &domain, &mut phi, BAND, None, 0, &WholeGrid);
        let exact = 4.0 / 3.0 * std::f64::consts::PI * (r as f64).powi(3);
        assert!((before.volume_before / exact - 1.0).abs() < 0.01);
        let done = smooth(&topo, &domain, &mut phi, BAND, None, 4, &WholeGrid);
        let change = done.volume_after / done.volume_before - 1.0;
        assert!(change.abs() < 1e-3, "volume change {change}");
        // The flow alone shrinks it (the shift has work to do).
        assert!(done.volume_flowed < done.volume_before);

        let (topo, domain, mut phi) = field(sphere(r, 0.6));
        let rough = roughness(&topo, &phi, r);
        let done = smooth(&topo, &domain, &mut phi, BAND, None, 4, &WholeGrid);
        let smoothed = roughness(&topo, &phi, r);
        assert!(
            smoothed < rough / 3.0,
            "roughness {rough:.3} → {smoothed:.3} cells"
        );
        let change = done.volume_after / done.volume_before - 1.0;
        assert!(change.abs() < 1e-3, "volume change {change}");
    }

    #[test]
    fn a_sheet_one_and_a_half_cells_thick_survives() {
        // A square sheet 30 cells across, 1.5 cells thick, off the grid's cell centres.
        let sheet = |p: [f32; 3]| {
            let across = (p[0] - 24.0).abs().max((p[2] - 24.0).abs()) - 15.0;
            let through = (p[1] - 24.3).abs() - 0.75;
            if across > 0.0 && through > 0.0 {
                (across * across + through * through).sqrt()
            } else {
                across.max(through)
            }
        };
        let (topo, domain, mut phi) = field(sheet);
        let at = |phi: &Field<f32>, c: Coord| crate::grid::Voxels::voxel(phi, &topo, c);
        let thickness = |phi: &Field<f32>, x: i32| -> f32 {
            (20..29)
                .map(|y| super::super::cell_fraction(at(phi, [x, y, 24]), 1.0))
                .sum()
        };
        let middle = thickness(&phi, 24);
        let done = smooth(&topo, &domain, &mut phi, BAND, None, 4, &WholeGrid);
        // The flat middle never thins; it thickens by the shift that gives back what its
        // retracting edges lost (0.23 cells here, on a sheet this small), and liquid still spans
        // the sheet well inside its edges.
        let after = thickness(&phi, 24);
        assert!(
            after >= middle && after < middle + 0.3,
            "{middle} → {after}"
        );
        for x in 12..37 {
            assert!(thickness(&phi, x) > 1.2, "x = {x}: {}", thickness(&phi, x));
        }
        let change = done.volume_after / done.volume_before - 1.0;
        assert!(change.abs() < 1e-3, "volume change {change}");
    }

    #[test]
    fn a_still_pool_against_the_walls_is_left_flat() {
        let (topo, domain, mut phi) = field(|p| p[1] - 20.3);
        let before = phi.clone();
        smooth(&topo, &domain, &mut phi, BAND, None, 4, &WholeGrid);
        for s in 0..topo.len() {
            for (a, b) in phi.tile(s).iter().zip(before.tile(s)) {
                assert!((a - b).abs() < 1e-5);
            }
        }
    }
}
