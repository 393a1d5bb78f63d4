//! Scene files: the TOML schema, `--set` overrides, validation with precise errors, and the
//! validated [`Scene`] a simulation is built from.

mod error;
mod overrides;
mod shape_spec;

pub use error::SceneError;
pub use shape_spec::ShapeSpec;

use crate::grid::Transform;
use crate::shapes::Shape;
use crate::sim::domain::{Boundary, Domain};
use crate::sim::params::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The dam break with cylinders (the paper's Figure 3), embedded so that `exnb run` needs no file.
pub const DEFAULT_SCENE: &str = include_str!("../../scenes/dam_break.toml");
/// The name under which the embedded scene is reported.
pub const DEFAULT_SCENE_NAME: &str = "<embedded scenes/dam_break.toml>";

/// `[domain]`: the simulation box.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DomainSpec {
    /// Lowest corner of the box in metres.
    pub min: [f64; 3],
    /// Highest corner of the box in metres.
    pub max: [f64; 3],
    /// Cells along the longest axis of the box (the command line's `--resolution` overrides it).
    pub resolution: i64,
    /// Close the top (+y) face with an invisible wall, as the paper's scenes do.
    pub ceiling: bool,
    /// What each face of the box does: `wall` or `open`.
    pub boundary: BoundarySpec,
}

impl Default for DomainSpec {
    fn default() -> Self {
        DomainSpec {
            min: [0.0; 3],
            max: [1.0; 3],
            resolution: 64,
            ceiling: false,
            boundary: BoundarySpec::default(),
        }
    }
}

/// `[domain.boundary]`: per face, `wall` or `open`. By default every face is a wall except the top
/// (+y), which is open unless `domain.ceiling` closes it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BoundarySpec {
    /// The −x face.
    pub x_min: Boundary,
    /// The +x face.
    pub x_max: Boundary,
    /// The −y face (the floor).
    pub y_min: Boundary,
    /// The +y face (the top).
    pub y_max: Boundary,
    /// The −z face.
    pub z_min: Boundary,
    /// The +z face.
    pub z_max: Boundary,
}

impl Default for BoundarySpec {
    fn default() -> Self {
        BoundarySpec {
            x_min: Boundary::Wall,
            x_max: Boundary::Wall,
            y_min: Boundary::Wall,
            y_max: Boundary::Open,
            z_min: Boundary::Wall,
            z_max: Boundary::Wall,
        }
    }
}

/// The whole scene file as written.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    /// Scene name: output files are `<name>.<frame>.vdb`.
    pub name: String,
    /// Free text.
    #[serde(default)]
    pub description: String,
    /// `[domain]`.
    #[serde(default)]
    pub domain: DomainSpec,
    /// `[time]`.
    #[serde(default)]
    pub time: TimeParams,
    /// `[physics]`.
    #[serde(default)]
    pub physics: PhysicsParams,
    /// `[solver]`.
    #[serde(default)]
    pub solver: SolverParams,
    /// `[pressure]`.
    #[serde(default)]
    pub pressure: PressureParams,
    /// `[particles]`.
    #[serde(default)]
    pub particles: ParticleParams,
    /// `[exnb]`.
    #[serde(default)]
    pub exnb: ExnbParams,
    /// `[output]`.
    #[serde(default)]
    pub output: OutputParams,
    /// `[kinematic]`.
    #[serde(default)]
    pub kinematic: KinematicParams,
    /// `[[liquid]]`: bodies of liquid at the start, united.
    #[serde(default)]
    pub liquid: Vec<ShapeSpec>,
    /// `[[obstacle]]`: static solids, united.
    #[serde(default)]
    pub obstacle: Vec<ShapeSpec>,
}

/// A body of liquid at the start of the run.
#[derive(Clone, Debug, PartialEq)]
pub struct LiquidBody {
    /// Where it is.
    pub shape: Shape,
    /// Its initial velocity in m/s.
    pub velocity: [f64; 3],
    /// Carved out of the other bodies rather than added.
    pub subtract: bool,
}

/// A static solid.
#[derive(Clone, Debug, PartialEq)]
pub struct Obstacle {
    /// Its shape.
    pub shape: Shape,
    /// Solid outside the shape instead of inside (a container).
    pub invert: bool,
}

impl Obstacle {
    /// Signed distance to the solid, negative inside it.
    pub fn sdf(&self, p: [f64; 3]) -> f64 {
        let d = self.shape.sdf(p);
        if self.invert {
            -d
        } else {
            d
        }
    }
}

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
    /// The scene file as finally applied (after overrides), for checkpoints and provenance.
    pub resolved_toml: String,
}

impl Scene {
    /// Reads and validates a scene file, applying `--set` overrides (`dotted.key=value`).
    pub fn load(path: &Path, overrides: &[String]) -> Result<Scene, SceneError> {
        let source = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| SceneError::new(&source, format!("cannot read the scene file: {e}")))?;
        Scene::parse(&text, &source, overrides)
    }

    /// The embedded default scene (the dam break) with overrides.
    pub fn default_scene(overrides: &[String]) -> Result<Scene, SceneError> {
        Scene::parse(DEFAULT_SCENE, DEFAULT_SCENE_NAME, overrides)
    }

    /// Parses and validates scene text; `source` names it in messages.
    pub fn parse(text: &str, source: &str, overrides: &[String]) -> Result<Scene, SceneError> {
        // First as written, so that errors carry the file's line and column.
        toml::from_str::<SceneFile>(text).map_err(|e| SceneError::toml(source, text, &e))?;
        let table: toml::Table = text
            .parse()
            .map_err(|e| SceneError::toml(source, text, &e))?;
        let mut doc = toml::Value::Table(table);
        for o in overrides {
            overrides::apply(&mut doc, o).map_err(|m| SceneError::new(source, m))?;
        }
        let file = SceneFile::deserialize(doc.clone()).map_err(|e| {
            SceneError::new(
                source,
                format!(
                    "after --set {}: {}",
                    overrides.join(" --set "),
                    e.message().trim()
                ),
            )
        })?;
        let resolved = toml::to_string(&doc).unwrap_or_default();
        validate(file, source, resolved)
    }

    /// A copy with a different method.
    pub fn with_method(mut self, method: Method) -> Scene {
        self.solver.method = method;
        self
    }
}

fn check(ok: bool, source: &str, key: &str, expected: &str) -> Result<(), SceneError> {
    if ok {
        Ok(())
    } else {
        Err(SceneError::new(source, format!("`{key}`: {expected}")))
    }
}

fn finite3(v: [f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn validate(f: SceneFile, src: &str, resolved_toml: String) -> Result<Scene, SceneError> {
    // Files a scene names (OpenVDB inputs) are relative to the scene file.
    let base = Path::new(src).parent().unwrap_or(Path::new("."));
    let name_ok = !f.name.is_empty()
        && f.name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c));
    check(
        name_ok,
        src,
        "name",
        "expected a non-empty name of letters, digits, `_`, `-` or `.` (it names output files)",
    )?;
    let d = &f.domain;
    check(
        finite3(d.min) && finite3(d.max),
        src,
        "domain.min/domain.max",
        "expected finite coordinates in metres",
    )?;
    let size = [
        d.max[0] - d.min[0],
        d.max[1] - d.min[1],
        d.max[2] - d.min[2],
    ];
    check(
        size.iter().all(|&s| s > 0.0),
        src,
        "domain.max",
        &format!(
            "the domain has zero or negative size {size:?}: `domain.max` must exceed `domain.min` on every axis"
        ),
    )?;
    check(
        d.resolution > 0 && d.resolution <= 1 << 20,
        src,
        "domain.resolution",
        &format!(
            "expected a number of cells along the longest axis between 1 and 1048576, got {}",
            d.resolution
        ),
    )?;
    let longest = size.iter().cloned().fold(0.0, f64::max);
    let h = longest / d.resolution as f64;
    let cells = [
        ((size[0] / h).round() as i32).max(1),
        ((size[1] / h).round() as i32).max(1),
        ((size[2] / h).round() as i32).max(1),
    ];
    let b = &d.boundary;
    let mut boundary = [[b.x_min, b.x_max], [b.y_min, b.y_max], [b.z_min, b.z_max]];
    if d.ceiling {
        boundary[1][1] = Boundary::Wall;
    }
    let domain = Domain {
        transform: Transform {
            origin: d.min,
            voxel_size: h,
        },
        cells,
        boundary,
    };

    let t = &f.time;
    check(
        t.fps > 0.0 && t.fps.is_finite(),
        src,
        "time.fps",
        "expected frames per second > 0",
    )?;
    check(
        t.max_dt > 0.0 && t.max_dt.is_finite(),
        src,
        "time.max_dt",
        "expected a largest time step > 0 seconds",
    )?;
    let p = &f.physics;
    check(
        finite3(p.gravity),
        src,
        "physics.gravity",
        "expected a finite vector in m/s²",
    )?;
    check(
        p.density > 0.0 && p.density.is_finite(),
        src,
        "physics.density",
        "expected a density > 0 kg/m³",
    )?;
    let s = &f.solver;
    check(
        s.cfl > 0.0 && s.cfl <= 64.0,
        src,
        "solver.cfl",
        &format!("expected a CFL number in (0, 64], got {}", s.cfl),
    )?;
    check(
        s.reinit_sweeps >= 1,
        src,
        "solver.reinit_sweeps",
        "expected at least 1",
    )?;
    check(
        s.volume_correction_time > 0.0 && s.volume_correction_time.is_finite(),
        src,
        "solver.volume_correction_time",
        "expected a time constant > 0 seconds",
    )?;
    check(
        s.band_margin <= 32,
        src,
        "solver.band_margin",
        "expected at most 32 cells",
    )?;
    let pr = &f.pressure;
    check(
        pr.tolerance > 0.0 && pr.tolerance < 1.0,
        src,
        "pressure.tolerance",
        &format!(
            "expected a relative residual in (0, 1), got {}",
            pr.tolerance
        ),
    )?;
    check(
        pr.max_iterations >= 1,
        src,
        "pressure.max_iterations",
        "expected at least 1",
    )?;
    let pa = &f.particles;
    check(
        (1..=64).contains(&pa.per_cell),
        src,
        "particles.per_cell",
        "expected 1 to 64 particles per cell",
    )?;
    check(
        (1..=32).contains(&pa.band),
        src,
        "particles.band",
        "expected a band of 1 to 32 cells",
    )?;
    check(
        pa.ballistic_lifetime >= 0.0 && pa.ballistic_lifetime.is_finite(),
        src,
        "particles.ballistic_lifetime",
        "expected a lifetime ≥ 0 seconds",
    )?;
    check(
        !(f.solver.method == Method::Exnb && pa.surface == SurfaceOffset::None),
        src,
        "particles.surface",
        "\"none\" is for nbflip and flip only: exnb's particle region ends inside the liquid, \
         where the tighter ball rounds it away (Zalesak's sphere loses 37 % in one turn); \
         use \"half_cell\" or another method",
    )?;
    let e = &f.exnb;
    check(
        e.sigma > 0.0 && e.sigma <= 8.0,
        src,
        "exnb.sigma",
        "expected a Gaussian width in (0, 8] cells",
    )?;
    for (key, v) in [
        ("exnb.amp_velocity", e.amp_velocity),
        ("exnb.amp_geometry", e.amp_geometry),
        ("exnb.threshold_velocity", e.threshold_velocity),
        ("exnb.threshold_geometry", e.threshold_geometry),
        ("exnb.cooling", e.cooling),
        ("exnb.snap_distance", e.snap_distance),
    ] {
        check(v >= 0.0 && v.is_finite(), src, key, "expected a value ≥ 0")?;
    }
    check(
        e.propagation_dtau > 0.0 && e.propagation_dtau <= 1.0,
        src,
        "exnb.propagation_dtau",
        "expected Δτ in (0, 1] cells (the upwind scheme is unstable beyond one cell)",
    )?;
    let o = &f.output;
    for g in &o.grids {
        check(
            ["surface", "vel", "theta", "pressure", "heat", "collision"].contains(&g.as_str()),
            src,
            "output.grids",
            &format!(
                "unknown grid `{g}`: expected any of surface, vel, theta, pressure, heat, collision"
            ),
        )?;
    }
    check(
        o.mesh_resolution == 1 || o.mesh_resolution == 2,
        src,
        "output.mesh_resolution",
        "expected 1 or 2",
    )?;

    let k = &f.kinematic;
    check(
        k.period > 0.0 && k.period.is_finite(),
        src,
        "kinematic.period",
        "expected a period > 0 seconds",
    )?;
    check(
        finite3(k.axis) && k.axis.iter().any(|&v| v != 0.0),
        src,
        "kinematic.axis",
        "expected a finite, non-zero axis",
    )?;

    let mut liquids = Vec::new();
    for (i, spec) in f.liquid.iter().enumerate() {
        let key = format!("liquid[{i}]");
        let (shape, velocity, subtract) = spec
            .to_liquid(&key, base)
            .map_err(|m| SceneError::new(src, m))?;
        let inside = match shape.bounds() {
            Some((lo, hi)) => (0..3).all(|a| hi[a] > d.min[a] && lo[a] < d.max[a]),
            None => true,
        } && shape_reaches_domain(&shape, &domain)
            || subtract;
        check(
            inside,
            src,
            &key,
            "this liquid lies entirely outside the domain: move it inside `domain.min`..`domain.max`",
        )?;
        liquids.push(LiquidBody {
            shape,
            velocity,
            subtract,
        });
    }
    check(
        liquids.is_empty() || liquids.iter().any(|b| !b.subtract),
        src,
        "liquid",
        "every liquid entry has `subtract = true`: add at least one body to carve from",
    )?;
    let mut obstacles = Vec::new();
    for (i, spec) in f.obstacle.iter().enumerate() {
        let key = format!("obstacle[{i}]");
        let (shape, invert) = spec
            .to_obstacle(&key, base)
            .map_err(|m| SceneError::new(src, m))?;
        obstacles.push(Obstacle { shape, invert });
    }
    Ok(Scene {
        name: f.name,
        source: src.to_string(),
        domain,
        time: f.time,
        physics: f.physics,
        solver: f.solver,
        pressure: f.pressure,
        particles: f.particles,
        exnb: f.exnb,
        output: f.output,
        kinematic: f.kinematic,
        liquids,
        obstacles,
        resolved_toml,
    })
}

/// Whether some point of the domain is inside the shape (a coarse check on the box's corners and
/// centre for unbounded shapes such as planes).
fn shape_reaches_domain(shape: &Shape, domain: &Domain) -> bool {
    match shape {
        Shape::Plane { .. } | Shape::Wave { .. } => {
            let o = domain.transform.origin;
            let s = domain.size();
            (0..9).any(|n| {
                let p = if n == 8 {
                    [o[0] + 0.5 * s[0], o[1] + 0.5 * s[1], o[2] + 0.5 * s[2]]
                } else {
                    [
                        o[0] + s[0] * (n & 1) as f64,
                        o[1] + s[1] * ((n >> 1) & 1) as f64,
                        o[2] + s[2] * ((n >> 2) & 1) as f64,
                    ]
                };
                shape.sdf(p) < 0.0
            })
        }
        _ => true,
    }
}

/// Reads a scene from a path, or the embedded default when `path` is `None`.
pub fn load_scene(path: Option<&Path>, overrides: &[String]) -> Result<Scene, SceneError> {
    match path {
        Some(p) => Scene::load(p, overrides),
        None => Scene::default_scene(overrides),
    }
}
