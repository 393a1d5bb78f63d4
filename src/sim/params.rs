//! The parameters the step and the run read (the method, time stepping, forces, the solver's
//! rules, prescribed flows and what each frame writes), each with the defaults a scene file starts from. Each stage's own parameters
//! live with the stage (`pressure::PressureParams`, `particles::ParticleParams`,
//! `transition::ExnbParams`). They are also the scene file's tables.

use crate::advect::Scheme;
use crate::io::vdb::Compression;
use serde::{Deserialize, Serialize};

/// How the liquid surface and its advection are represented.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Pure Eulerian level set (the paper's "Levelset" rows).
    Levelset,
    /// Narrow-band FLIP (Ferstl et al. 2016): APIC particles in a band below the surface.
    Nbflip,
    /// Extended narrow-band FLIP (Sato et al. 2018): particles only where θ says the flow is dynamic.
    #[default]
    Exnb,
    /// APIC particles everywhere in the liquid: the full-domain reference row.
    Flip,
}

impl Method {
    /// The name used in scene files, statistics and file metadata.
    pub fn name(self) -> &'static str {
        match self {
            Method::Levelset => "levelset",
            Method::Nbflip => "nbflip",
            Method::Exnb => "exnb",
            Method::Flip => "flip",
        }
    }
}

/// `[time]`: output frames and time-step limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TimeParams {
    /// Output frames per simulated second.
    pub fps: f64,
    /// Number of output frames to simulate (the command line's `--frames` overrides it).
    pub frames: u32,
    /// Largest time step in seconds, whatever the CFL number allows.
    pub max_dt: f64,
    /// A frame whose time step would need more steps than this stops the run with a message
    /// (a speed or setting that would otherwise run for ever).
    pub max_steps_per_frame: u32,
    /// The floor on the step, as steps per frame (Houdini's name): the step never falls below
    /// 1/(fps · max_substeps) for the CFL number's sake, so one outlier (a jet, an impact's
    /// spike) cannot set the whole shot's step. Liquid faster than the CFL number allows then
    /// travels further per step, and says so in `stats.jsonl` (`max_local_cfl`, `over_cfl`);
    /// particles and back-traces take substeps. `max_dt` and a moving obstacle's one cell per
    /// step still shorten it. 0: no floor.
    pub max_substeps: u32,
    /// How the CFL limit allows for gravity's acceleration over the step. Left out of the
    /// resolved scene when it is the default, so scenes (and checkpoints) from before it existed
    /// stay the same scene.
    #[serde(skip_serializing_if = "LookAhead::is_default")]
    pub look_ahead: LookAhead,
}

/// How a step's CFL limit looks ahead to gravity.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LookAhead {
    /// Bridson's: the speed is taken as max |u| + √(5h|g|). Its margin (a sixth of the step at
    /// 3 m/s in 1/128 m cells) also absorbs what gravity does not explain, such as the pressure
    /// impulse of an impact: the paper's dam break at CFL 2 keeps its splash off the cylinders
    /// at 5.6 m/s, against 11.8 m/s with `gravity`.
    #[default]
    Bridson,
    /// Gravity over the whole step: the longest Δt with (max |u| + |g|·Δt)·Δt ≤ cfl·h. The same
    /// step from rest; once the flow moves, steps that travel close to the CFL number.
    Gravity,
}

impl LookAhead {
    fn is_default(&self) -> bool {
        *self == LookAhead::default()
    }
}

impl Default for TimeParams {
    fn default() -> Self {
        TimeParams {
            fps: 30.0,
            frames: 30,
            max_dt: 1.0 / 120.0,
            max_steps_per_frame: 10_000,
            max_substeps: 100,
            look_ahead: LookAhead::default(),
        }
    }
}

/// `[physics]`: external forces and material.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PhysicsParams {
    /// Gravitational acceleration in m/s².
    pub gravity: [f64; 3],
    /// Liquid density in kg/m³ (used for pressure and kinetic energy).
    pub density: f64,
}

impl Default for PhysicsParams {
    fn default() -> Self {
        PhysicsParams {
            gravity: [0.0, -9.8, 0.0],
            density: 1000.0,
        }
    }
}

/// `[solver]`: the method and the time-step rule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolverParams {
    /// `levelset`, `nbflip`, `exnb` or `flip` (the command line's `--method` overrides it).
    pub method: Method,
    /// CFL number: the largest distance, in cells, that the liquid may travel in one step.
    pub cfl: f64,
    /// Extra cells of level-set band beyond two cells' travel (reinitialisation and
    /// extrapolation margin).
    pub band_margin: u32,
    /// Velocity advection: `maccormack` (with the Selle et al. 2008 clamp, the paper's choice) or
    /// `semi-lagrangian`.
    pub velocity_advection: Scheme,
    /// Level-set advection: `semi-lagrangian` (the paper's choice) or `maccormack` (far less
    /// volume loss on small features, at about twice the cost).
    pub levelset_advection: Scheme,
    /// Upper bound on reinitialisation sweeps per step (the sweep stops earlier once converged).
    pub reinit_sweeps: u32,
    /// Reinitialise the level set every this many steps (0: never; the band is still maintained).
    pub reinit_every: u32,
    /// Hold the liquid volume at its initial value with a proportional-integral controller that
    /// adds a uniform divergence to the liquid (Kim et al. 2007; the authors' framework does this
    /// by default). On by default, as there: particle surfaces gain volume where the flow stretches
    /// them, the level set loses it in thin sheets. Turn it off to measure a method's own drift.
    pub volume_correction: bool,
    /// Time constant of the volume controller in seconds (its proportional gain is 1/τ, τ at
    /// least two steps, so at the default it is two steps in most scenes). 0.005 s holds the
    /// obstacle course's splashes within 2.1 % over 2 s at CFL 5; at CFL 2, 0.025 s let them
    /// reach 2.7 %.
    pub volume_correction_time: f64,
}

impl Default for SolverParams {
    fn default() -> Self {
        SolverParams {
            method: Method::default(),
            cfl: 2.0,
            band_margin: 3,
            velocity_advection: Scheme::MacCormack,
            levelset_advection: Scheme::SemiLagrangian,
            reinit_sweeps: 24,
            reinit_every: 1,
            volume_correction: true,
            volume_correction_time: 0.005,
        }
    }
}

impl SolverParams {
    /// Half-width of the level-set band in cells: up to two cells' travel plus the margin, and
    /// the particle band's depth plus two. It does not grow with larger CFL numbers: a back-trace
    /// that crosses more cells lands near the old surface, where φ is a distance anyway, and what
    /// a fast front needs beyond the band (tiles to move into, velocity to move along) is given
    /// per step where the liquid is fast (`levelset::band_tiles`' reach, the extrapolation's
    /// layers), not to the whole surface.
    pub fn band_cells(&self, particle_band: u32) -> u32 {
        let advect = self.cfl.ceil().clamp(1.0, 2.0) as u32 + self.band_margin;
        advect.max(particle_band + 2).max(3)
    }
}

/// A prescribed velocity field for transport tests: the surface is carried, nothing is solved.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Flow {
    /// The liquid moves under its own dynamics (the normal case).
    #[default]
    Dynamic,
    /// Rigid rotation about `kinematic.axis` through `kinematic.center`, one turn per `period`.
    Rotation,
    /// Enright et al. 2002's deformation field on the unit cube, reversed at half `period`.
    Enright,
    /// Uniform translation at `kinematic.velocity`.
    Translation,
}

/// `[kinematic]`: prescribed flows for level-set transport tests (Zalesak, Enright).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KinematicParams {
    /// `dynamic` (simulate), `rotation` or `enright`.
    pub flow: Flow,
    /// Rotation: seconds per turn. Enright: the period T (the flow reverses at T/2).
    pub period: f64,
    /// Rotation axis (normalised).
    pub axis: [f64; 3],
    /// Rotation centre in metres (default: the domain's centre).
    pub center: Option<[f64; 3]>,
    /// Translation: the velocity in m/s.
    pub velocity: [f64; 3],
}

impl Default for KinematicParams {
    fn default() -> Self {
        KinematicParams {
            flow: Flow::Dynamic,
            period: 1.0,
            axis: [0.0, 0.0, 1.0],
            center: None,
            velocity: [0.0; 3],
        }
    }
}

/// `[output]`: what each frame writes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OutputParams {
    /// Write an OpenVDB file per frame.
    pub vdb: bool,
    /// Grids to write: any of `surface`, `vel`, `theta`, `pressure`, `heat`, `collision`.
    pub grids: Vec<String>,
    /// `zip` or `none`.
    pub compression: Compression,
    /// Save float values as half precision.
    pub half: bool,
    /// Write a binary PLY triangle mesh of the surface per frame.
    pub mesh: bool,
    /// Mesh sampling: 1 = simulation resolution, 2 = twice as fine.
    pub mesh_resolution: u32,
    /// Rounds of λ|μ smoothing of the mesh's vertices, held within a quarter cell of the
    /// surface (0: vertices on the lattice's edges). Left out of the resolved scene when it is
    /// the default.
    #[serde(skip_serializing_if = "is_default_mesh_relax")]
    pub mesh_relax: u32,
    /// Closed mesh pieces enclosing less than this many cells³ are left out of the mesh (specks
    /// the grid cannot hold, which blink from frame to frame; the particles keep them). Left out
    /// of the resolved scene when it is the default.
    #[serde(skip_serializing_if = "is_default_mesh_min_piece")]
    pub mesh_min_piece: f32,
    /// Write a binary PLY of the particles per frame (particle methods).
    pub particles: bool,
    /// Write a binary PLY of the spray alone (the ballistic particles) per frame, for renderers
    /// whose importers drop the particle file's `ballistic` flag. Left out of the resolved
    /// scene when off.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub spray: bool,
    /// Write a checkpoint every this many frames so `--resume` can continue (0 = never).
    pub checkpoint_every: u32,
    /// The file number of the initial state (t = 0): frame n of the run is file
    /// `start_frame + n`. 1, as Houdini's `$F`, Blender and exnb's own sequence input count. Left
    /// out of the resolved scene when it is the default.
    #[serde(skip_serializing_if = "is_default_start_frame")]
    pub start_frame: u32,
    /// The files' up axis: `y` as simulated (Houdini, Maya), or `z` (Blender, 3ds Max): every
    /// file's geometry and vectors rotated a quarter turn about x, (x, y, z) → (x, −z, y), the
    /// VDB grids through an `AffineMap`. Left out of the resolved scene when it is the default.
    #[serde(skip_serializing_if = "UpAxis::is_default")]
    pub up: UpAxis,
    /// Over several MPI ranks, assemble a frame's OpenVDB file from the leaves each rank encodes
    /// (no gather of the state) unless the frame also writes a mesh or particles (or the `heat`
    /// grid); `false` gathers the state to rank 0 and writes from it. The same bytes either way.
    pub vdb_parts: bool,
    /// Over several MPI ranks, each rank writes its own part of every frame's OpenVDB file and
    /// of every checkpoint (`parts/` in the output directory, with a manifest rank 0 writes), so
    /// that no rank holds a whole frame; `exnb join` makes the single files, and `--resume` on
    /// as many ranks reads only each rank's own part. Left out of the resolved scene when off.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub rank_files: bool,
    /// What the `surface` grid holds at walls and obstacles. Left out of the resolved scene
    /// when it is the default, so older checkpoints still resume.
    #[serde(skip_serializing_if = "SurfaceWalls::is_default")]
    pub surface_walls: SurfaceWalls,
    /// Steps of mean-curvature flow applied to the written surface (the `surface` grid and the
    /// mesh), its volume restored; 0 writes the simulated surface. Never changes the
    /// simulation. Left out of the resolved scene when it is the default.
    #[serde(skip_serializing_if = "is_default_smooth")]
    pub smooth: u32,
}

/// The up axis of the files a run writes (`output.up`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UpAxis {
    /// y up, as simulated.
    #[default]
    Y,
    /// z up: (x, y, z) → (x, −z, y).
    Z,
}

impl UpAxis {
    fn is_default(&self) -> bool {
        *self == UpAxis::default()
    }

    /// The rotation from the simulation's axes to the files' (rows: file axes), if any.
    pub fn rotation(self) -> Option<[[f64; 3]; 3]> {
        match self {
            UpAxis::Y => None,
            UpAxis::Z => Some([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
        }
    }

    /// Its name in files' metadata.
    pub fn name(self) -> &'static str {
        match self {
            UpAxis::Y => "y",
            UpAxis::Z => "z",
        }
    }
}

/// `output.start_frame` unless a scene says otherwise.
pub const DEFAULT_START_FRAME: u32 = 1;

fn is_default_start_frame(v: &u32) -> bool {
    *v == DEFAULT_START_FRAME
}

/// `output.mesh_relax` unless a scene says otherwise.
pub const DEFAULT_MESH_RELAX: u32 = 6;

fn is_default_mesh_relax(v: &u32) -> bool {
    *v == DEFAULT_MESH_RELAX
}

/// `output.mesh_min_piece` unless a scene says otherwise: a drop about a cell across.
pub const DEFAULT_MESH_MIN_PIECE: f32 = 0.5;

fn is_default_mesh_min_piece(v: &f32) -> bool {
    *v == DEFAULT_MESH_MIN_PIECE
}

impl OutputParams {
    /// Whether frames write meshes or particle files (which read the whole state).
    pub fn writes_extras(&self) -> bool {
        self.mesh || self.particles || self.spray
    }

    /// The number in the file names of frame `frame` (0: the initial state).
    pub fn file_number(&self, frame: u32) -> u32 {
        self.start_frame.saturating_add(frame)
    }
}

/// `output.smooth` unless a scene says otherwise.
pub const DEFAULT_SMOOTH: u32 = 2;

fn is_default_smooth(v: &u32) -> bool {
    *v == DEFAULT_SMOOTH
}

/// The `surface` grid at the domain's walls and inside obstacles.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SurfaceWalls {
    /// The band continues a tile past every closed wall (each voxel the value of the nearest
    /// cell inside) and into obstacles (extended from the liquid beside them), so a mesher of
    /// the file alone meets walls with the free surface, not a staircase of voxel faces.
    #[default]
    Extend,
    /// As simulated: the band stops at the walls, and inside obstacles holds whatever the
    /// liquid's level set had there.
    Clip,
}

impl SurfaceWalls {
    fn is_default(&self) -> bool {
        *self == SurfaceWalls::default()
    }
}

impl Default for OutputParams {
    fn default() -> Self {
        OutputParams {
            vdb: true,
            grids: vec!["surface".into(), "vel".into(), "theta".into()],
            compression: Compression::Zip,
            half: false,
            mesh: false,
            mesh_resolution: 1,
            mesh_relax: DEFAULT_MESH_RELAX,
            mesh_min_piece: DEFAULT_MESH_MIN_PIECE,
            spray: false,
            particles: false,
            checkpoint_every: 1,
            start_frame: DEFAULT_START_FRAME,
            up: UpAxis::default(),
            vdb_parts: true,
            rank_files: false,
            surface_walls: SurfaceWalls::default(),
            smooth: DEFAULT_SMOOTH,
        }
    }
}
