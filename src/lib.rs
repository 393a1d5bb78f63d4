//! exnb: Extended Narrow Band FLIP (Sato, Wojtan, Thuerey, Igarashi, Ando 2018) on a sparse grid.
//!
//! The crate is layered like OpenVDB (`tree/` apart from `tools/`) and rapier (the step as a list of
//! stages over explicit data):
//!
//! - [`grid`], [`vec3`]: the sparse tiled block grid (data only, knows nothing of fluids) and the
//!   three-vector arithmetic everything shares;
//! - [`shapes`], [`solids`], [`sources`]: signed-distance primitives, static obstacles, and the
//!   sources and drains liquid enters and leaves by;
//! - [`advect`], [`levelset`], [`pressure`], [`velocity`]: solver stages as functions over the grid;
//! - [`sim`]: parameters, state, the time step, statistics;
//! - [`scene`]: the TOML scene description and its validation;
//! - [`io`], [`output`], [`driver`]: files at the edge (OpenVDB, statistics) and the run loop;
//!   [`rank_files`]: a distributed run's files as one part per rank, and their joining;
//! - [`ranks`]: one scene over several processes (MPI): tile ownership, ghost tiles, collectives;
//! - [`bench`], [`validation`]: what the solver costs and how far it is from outside references;
//! - [`fuzz`]: the readers of untrusted input, as the fuzz targets and their replay test call them.
#![warn(missing_docs)]

pub mod advect;
pub mod bench;
pub mod driver;
pub mod fuzz;
pub mod grid;
pub mod heap;
pub mod io;
pub mod levelset;
pub mod mesh;
pub mod output;
pub mod particles;
pub mod pressure;
pub mod rank_files;
pub mod ranks;
pub mod scene;
pub mod shapes;
pub mod sim;
pub mod solids;
pub mod sources;
pub mod transfer;
pub mod transition;
pub mod validation;
pub mod vec3;
pub mod velocity;
