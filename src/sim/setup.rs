//! What a simulation is built from: a scene as validated, in SI units, every stage's parameters
//! with their defaults filled in. `crate::scene` reads it from a TOML file (and owns its
//! constructors, `Scene::parse` and `Scene::load`, beside the schema they read); nothing here
//! knows the file format.

use crate::grid::Domain;
use crate::levelset::LiquidBody;
use crate::particles::ParticleParams;
use crate::pressure::PressureParams;
use crate::sim::params::{KinematicParams, OutputParams, PhysicsParams, SolverParams, TimeParams};
use crate::solids::Obstacle;
use crate::transition::ExnbParams;

/// A validated scene: everything a simulation needs, in SI units.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Scene name.
    pub name: String,
    /// Where it came from (a path or the embedded default), for messages.
    pub source: String,
    /// The simulation box.
    pub domain: Domain,
    /// `[time]`.
    pub time: TimeParams,
    /// `[physics]`.
    pub physics: PhysicsParams,
    /// `[solver]`.
    pub solver: SolverParams,
    /// `[pressure]`.
    pub pressure: PressureParams,
    /// `[particles]`.
    pub particles: ParticleParams,
    /// `[exnb]`.
    pub exnb: ExnbParams,
    /// `[output]`.
    pub output: OutputParams,
    /// `[kinematic]`.
    pub kinematic: KinematicParams,
    /// Initial liquid.
    pub liquids: Vec<LiquidBody>,
    /// Static solids.
    pub obstacles: Vec<Obstacle>,
    /// Where liquid enters (`[[source]]`).
    pub sources: Vec<crate::sources::Source>,
    /// Where liquid leaves (`[[drain]]`).
    pub drains: Vec<crate::sources::Drain>,
    /// Every setting as finally applied (after overrides, defaults filled in), for checkpoints.
    pub resolved_toml: String,
    /// What the scene will do that its author may not expect (printed before a run).
    pub warnings: Vec<String>,
}
