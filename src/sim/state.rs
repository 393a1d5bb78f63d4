//! The simulation state on the sparse grid: the topology and the fields that live on it.

use crate::grid::Domain;
use crate::grid::{Coord, Field, Remap, Topology};
use crate::solids::Solids;

/// Every grid field of the liquid, all on one topology.
///
/// Velocity is staggered (MAC): component `a` stored at voxel v is the velocity through the face
/// between cells `v − e_a` and `v`, in m/s. The level set φ is in metres, negative in the liquid,
/// clamped to ±`band` beyond the narrow band.
#[derive(Clone, Debug)]
pub struct FluidGrid {
    /// Active tiles.
    pub topology: Topology,
    /// Liquid level set φ (m).
    pub phi: Field<f32>,
    /// MAC velocity components (m/s).
    pub vel: [Field<f32>; 3],
    /// The last projection's pressure (Pa), the next solve's warm start (and its solution vector:
    /// the solve runs in place, in the solver's units Δt·p / (ρ·h)).
    pub pressure: Field<f32>,
    /// Obstacle signed distance at cell corners; `None` when the scene has no obstacles.
    pub solid: Option<Field<f32>>,
    /// Band half-width in metres: |φ| never exceeds it and it is φ's background.
    pub band: f32,
}

impl FluidGrid {
    /// An empty state.
    pub fn new(band: f32, with_solid: bool) -> Self {
        let topology = Topology::empty();
        FluidGrid {
            phi: Field::new(&topology, band),
            vel: [
                Field::new(&topology, 0.0),
                Field::new(&topology, 0.0),
                Field::new(&topology, 0.0),
            ],
            pressure: Field::new(&topology, 0.0),
            solid: with_solid.then(|| Field::new(&topology, f32::MAX)),
            topology,
            band,
        }
    }

    /// Moves every field onto a topology holding `tiles`. New tiles start as air (φ = +band) at
    /// rest; their solid distances are evaluated from the obstacles. Returns the remap.
    pub fn set_tiles(&mut self, tiles: Vec<Coord>, domain: &Domain, solids: &Solids) -> Remap {
        let (next, remap) = self.topology.rebuild(tiles, |t| domain.cell_mask(t));
        self.phi.remap(&remap);
        for v in &mut self.vel {
            v.remap(&remap);
        }
        self.pressure.remap(&remap);
        if let Some(s) = &mut self.solid {
            s.remap_with(&remap, |slot| {
                Some(solids.node_tile(domain, next.coord(slot)))
            });
        }
        self.topology = next;
        remap
    }

    /// Bytes held by the topology and every field.
    pub fn memory_bytes(&self) -> usize {
        let mut b = self.topology.memory().total() + self.phi.memory().bytes;
        b += self.vel.iter().map(|v| v.memory().bytes).sum::<usize>();
        b += self.pressure.memory().bytes;
        if let Some(s) = &self.solid {
            b += s.memory().bytes;
        }
        b
    }
}
