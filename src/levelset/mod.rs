//! The liquid level set: building it from shapes, reinitialising it to a distance, and measuring the
//! liquid it encloses.

mod band;
mod init;
mod particle_surface;
mod reinit;

pub use band::band_tiles;
pub use init::{initial_tiles, initial_velocity, liquid_sdf_tile};
pub use particle_surface::particle_level_set;
pub use reinit::{reinitialize, Interface, ReinitStats};

use crate::grid::{local_coord, Field, Topology};
use crate::sim::domain::Domain;
use rayon::prelude::*;

/// Fraction of a cell filled with liquid from the level set at its centre: exact for planes aligned
/// with the grid, and a smooth, monotone estimate otherwise.
#[inline]
pub fn cell_fraction(phi: f32, h: f32) -> f32 {
    (0.5 - phi / h).clamp(0.0, 1.0)
}

/// Liquid volume in m³ inside the domain and outside obstacles (f64 accumulation, slot order).
pub fn liquid_volume(
    topology: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    solid: Option<&Field<f32>>,
) -> f64 {
    let h = domain.h() as f32;
    let cell = domain.h().powi(3);
    let parts: Vec<f64> = (0..topology.len())
        .into_par_iter()
        .map(|s| {
            let mask = topology.active_mask(s);
            let t = phi.tile(s);
            let nb = solid.map(|f| f.neighborhood(topology, s));
            let mut sum = 0.0f64;
            for n in mask.iter_ones() {
                if let Some(nb) = &nb {
                    if cell_in_solid(nb, n) {
                        continue;
                    }
                }
                sum += cell_fraction(t[n], h) as f64;
            }
            sum * cell
        })
        .collect();
    parts.into_iter().sum()
}

/// Whether a cell's centre lies inside an obstacle, from the mean of its eight corner distances.
#[inline]
pub fn cell_in_solid(nodes: &crate::grid::Neighborhood<f32>, n: usize) -> bool {
    let l = local_coord(n);
    let mut sum = 0.0f32;
    for c in 0..8 {
        sum += nodes.at(l[0] + ((c >> 2) & 1), l[1] + ((c >> 1) & 1), l[2] + (c & 1));
    }
    sum < 0.0
}

/// φ ← min(φ + h, φ_p): the grid surface eroded by one cell and united with the particles'
/// (NB-FLIP's surface), clamped to the band.
pub fn unite_eroded(phi: &mut Field<f32>, phi_p: &Field<f32>, h: f32, band: f32) {
    phi.tiles_mut()
        .par_iter_mut()
        .zip(phi_p.tiles().par_iter())
        .for_each(|(g, p)| {
            for n in 0..crate::grid::TILE_VOXELS {
                g[n] = (g[n] + h).min(p[n]).clamp(-band, band);
            }
        });
}

/// EXNB-FLIP's step 6 surface: φ ← θ·min(φ_g + h, φ_p) + (1 − θ)·φ_g, per cell.
pub fn blend_eroded(
    phi: &mut Field<f32>,
    phi_p: &Field<f32>,
    theta: &Field<f32>,
    h: f32,
    band: f32,
) {
    phi.tiles_mut()
        .par_iter_mut()
        .zip(phi_p.tiles().par_iter())
        .zip(theta.tiles().par_iter())
        .for_each(|((g, p), th)| {
            for n in 0..crate::grid::TILE_VOXELS {
                let nb = (g[n] + h).min(p[n]);
                g[n] = (th[n] * nb + (1.0 - th[n]) * g[n]).clamp(-band, band);
            }
        });
}
