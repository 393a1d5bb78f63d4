//! The liquid level set: building it from shapes, reinitialising it to a distance, and measuring the
//! liquid it encloses.

mod band;
mod init;
mod particle_surface;
mod reinit;
mod smooth;

pub use band::{band_tiles, reach_tiles, MAX_REACH_RINGS};
pub use init::{initial_tiles, initial_velocity, liquid_sdf_tile, LiquidBody};
pub use particle_surface::particle_level_set;
pub use reinit::{reinitialize, Interface, ReinitStats};
pub use smooth::{smooth, Smoothed};

use crate::grid::{local_coord, Domain, Field, SubField, Topology};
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
    liquid_volume_parts(topology, domain, phi, solid, false)
        .into_iter()
        .sum()
}

/// The liquid volume of each tile (m³), in slot order. A cell whose centre lies in an obstacle
/// counts nothing; with `partial`, a cell the solid cuts counts at most its open part,
/// (0.5 + d/h) from the solid's distance d at its centre. Moving obstacles need that: the
/// all-or-nothing rule makes the count jump by a layer of cells each time a wall passes a cell
/// centre (±3 % in a sealed moving box at 32 cells), where for a still obstacle it is a fixed
/// offset the volume controller's target shares.
pub fn liquid_volume_parts(
    topology: &Topology,
    domain: &Domain,
    phi: &Field<f32>,
    solid: Option<&Field<f32>>,
    partial: bool,
) -> Vec<f64> {
    let h = domain.h() as f32;
    let cell = domain.h().powi(3);
    (0..topology.len())
        .into_par_iter()
        .map(|s| {
            let mask = topology.active_mask(s);
            let t = phi.tile(s);
            let nb = solid.map(|f| f.neighborhood(topology, s));
            let mut sum = 0.0f64;
            for n in mask.iter_ones() {
                let mut open = 1.0f32;
                if let Some(nb) = &nb {
                    if partial {
                        open = (0.5 + cell_solid_distance(nb, n) / h).clamp(0.0, 1.0);
                    } else if cell_in_solid(nb, n) {
                        continue;
                    }
                }
                sum += cell_fraction(t[n], h).min(open) as f64;
            }
            sum * cell
        })
        .collect()
}

/// Whether a cell's centre lies inside an obstacle, from the mean of its eight corner distances.
#[inline]
pub fn cell_in_solid(nodes: &crate::grid::Neighborhood<f32>, n: usize) -> bool {
    cell_solid_distance(nodes, n) < 0.0
}

/// An obstacle's signed distance at a cell's centre, as the mean of its eight corner distances.
#[inline]
pub fn cell_solid_distance(nodes: &crate::grid::Neighborhood<f32>, n: usize) -> f32 {
    let l = local_coord(n);
    let mut sum = 0.0f32;
    for c in 0..8 {
        sum += nodes.at(l[0] + ((c >> 2) & 1), l[1] + ((c >> 1) & 1), l[2] + (c & 1));
    }
    0.125 * sum
}

/// Step 6's surface: φ_nb = min(φ_g + h, φ_p), the grid surface eroded by a cell and united with
/// the particles' (NB-FLIP's surface), blended as φ ← w·φ_nb + (1 − w)·φ_g and clamped to the
/// band. The weight w is θ for EXNB-FLIP and 1 for NB-FLIP, and near obstacles at most a ramp
/// from 0 within a cell of the solid to 1 at two cells: there the particles' kernel is cut by the
/// solid and particles cannot be seeded inside it, so φ_p sits a fraction of a cell low along the
/// contact line, and the hydrostatic imbalance that makes drives a jet down the obstacle that
/// never settles (a half-submerged ball at rest: 0.5 m/s). The grid's surface holds the contact
/// line instead; the particles still carry the velocity there.
pub fn unite_eroded(
    topology: &Topology,
    phi: &mut Field<f32>,
    phi_p: &SubField<f32>,
    theta: Option<&Field<f32>>,
    solid: Option<&Field<f32>>,
    h: f32,
    band: f32,
) {
    phi.tiles_mut()
        .par_iter_mut()
        .enumerate()
        .for_each(|(s, g)| {
            let p = phi_p.tile(s);
            let th = theta.map(|f| f.tile(s));
            let nodes = solid.map(|f| f.neighborhood(topology, s));
            for n in 0..crate::grid::TILE_VOXELS {
                let mut w = th.map_or(1.0, |t| t[n]);
                // (Most of an EXNB-FLIP band is cold, w = 0: no obstacle distance needed there.)
                if let Some(nodes) = nodes.as_ref().filter(|_| w > 0.0) {
                    w = w.min((cell_solid_distance(nodes, n) / h - 1.0).clamp(0.0, 1.0));
                }
                let nb = (g[n] + h).min(p[n]);
                g[n] = (w * nb + (1.0 - w) * g[n]).clamp(-band, band);
            }
        });
}
