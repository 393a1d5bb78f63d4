//! The simulation: parameters, state, the step as a list of stages, and statistics.

pub mod checkpoint;
pub mod domain;
pub mod footprint;
pub mod kinematic;
pub mod params;
mod simulation;
pub mod state;
pub mod stats;

pub use simulation::{BuildError, Simulation, StepError};
