//! The simulation: parameters, state, the step as a list of stages, and statistics.

pub mod checkpoint;
mod flows;
pub mod footprint;
pub mod kinematic;
pub mod ledger;
mod obstacles;
pub mod params;
pub mod plan;
mod setup;
mod simulation;
mod stages;
pub mod state;
pub mod stats;

pub use setup::Scene;
pub use simulation::{BuildError, FrameEnd, Simulation, StepError};
