//! The simulation state on the sparse grid: the topology and the fields that live on it.

use crate::grid::Domain;
use crate::grid::{Coord, Field, Remap, Topology};
use crate::ranks::{Carried, Decomposition, Relocation};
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

    /// Moves every field onto this rank's share of the run's tiles `global` (see
    /// [`Decomposition::relocate`]); solid distances of tiles it did not hold are evaluated from
    /// the obstacles. Collective.
    pub fn relocate(
        &mut self,
        d: &mut Decomposition,
        global: Vec<Coord>,
        ring: i32,
        domain: &Domain,
        solids: &Solids,
        carried: Option<Carried>,
    ) -> Relocation {
        let FluidGrid {
            topology,
            phi,
            vel: [u, v, w],
            pressure,
            ..
        } = self;
        let mut channels = [phi, u, v, w, pressure];
        let r = d.relocate(topology, &mut channels, carried, global, ring, |t| {
            domain.cell_mask(t)
        });
        let topology = &self.topology;
        if let Some(s) = &mut self.solid {
            s.remap_with(&r.remap, |slot| {
                Some(solids.node_tile(domain, topology.coord(slot)))
            });
        }
        r
    }

    /// The fields of a rank's owned tiles in the run's layout, with `extra` (another field on
    /// the tiles, background 0: θ) alongside (on rank 0; `None` elsewhere). Collective.
    pub fn gather(
        &self,
        d: &Decomposition,
        domain: &Domain,
        solids: &Solids,
        extra: Option<&Field<f32>>,
    ) -> Option<(FluidGrid, Option<Field<f32>>)> {
        let mut channels = vec![
            &self.phi,
            &self.vel[0],
            &self.vel[1],
            &self.vel[2],
            &self.pressure,
        ];
        channels.extend(extra);
        let mut whole = FluidGrid::new(self.band, self.solid.is_some());
        let root = d.comm().rank() == 0;
        if root {
            whole.set_tiles(d.global_tiles().to_vec(), domain, solids);
        }
        let mut extra_whole = extra.map(|_| Field::new(&whole.topology, 0.0f32));
        let [u, v, w] = &mut whole.vel;
        let mut fields = vec![&mut whole.phi, u, v, w, &mut whole.pressure];
        fields.extend(extra_whole.as_mut());
        d.gather(&self.topology, &channels, &whole.topology, &mut fields);
        root.then_some((whole, extra_whole))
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
