//! The sparse tiled block grid. It is a data structure only and knows nothing of fluids.
//!
//! Voxels live in an unbounded `i32` index space, grouped into 8×8×8 tiles (the size of an OpenVDB
//! leaf, so a tile is written as one leaf). A [`Topology`] maps tile coordinates to dense slots with a
//! hashbrown map and keeps, per slot, the 27 neighbouring slots so that stencils cross tile faces
//! without hashing. Every [`Field`] (channel) stores one 512-value block per slot and shares the
//! topology of its siblings; voxels outside active tiles read the field's background value.
//!
//! Work is done per tile, in parallel with rayon; tiles are the unit of work and of ownership. A
//! [`Domain`] is the nominal box the tiles may occupy, with what each of its faces does.

mod coord;
mod domain;
mod extend;
mod field;
mod halo;
mod mask;
mod neighborhood;
pub mod par;
mod sample;
mod subfield;
mod topology;
mod transform;

pub use coord::{
    index_position, local_coord, tile_of, tile_origin, tile_voxels, voxel_coord, voxel_offset,
    Coord, TILE_DIM, TILE_LOG2, TILE_VOXELS,
};
pub use domain::{Boundary, Domain};
pub use extend::{extend, BLOCKED};
pub use field::{Field, FieldMemory, TileMinima};
pub use halo::{Decode, Deep, Encode, Halo, Owners, Plain, WholeGrid};
pub use mask::Mask;
pub use neighborhood::{neighbor_index, Neighborhood};
pub use sample::{central_gradient, floor_i32, Padded, Sampler};
pub use subfield::{SubField, Voxels};
pub use topology::{Remap, Topology, TopologyMemory, NO_SLOT};
pub use transform::Transform;
