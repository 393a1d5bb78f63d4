//! Scene files: the TOML schema, `--set` overrides, validation with precise errors, and the
//! validated [`Scene`] a simulation is built from.

mod error;
mod overrides;
mod shape_spec;

pub use error::SceneError;
pub use shape_spec::ShapeSpec;

use crate::grid::{Boundary, Domain, Transform};
use crate::io::bytes::printable;
use crate::levelset::LiquidBody;
use crate::particles::{ParticleParams, SurfaceOffset};
use crate::pressure::PressureParams;
use crate::shapes::{Shape, Vec3};
use crate::sim::params::*;
use crate::sim::plan::MethodPlan;
use crate::transition::ExnbParams;

pub use crate::sim::Scene;
use crate::vec3::norm;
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
    /// `[[source]]`: where liquid enters while they act.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub source: Vec<ShapeSpec>,
    /// `[[drain]]`: where liquid leaves while they act.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub drain: Vec<ShapeSpec>,
}

impl Scene {
    /// Reads and validates a scene file, applying `--set` overrides (`dotted.key=value`).
    pub fn load(path: &Path, overrides: &[String]) -> Result<Scene, SceneError> {
        let source = path.display().to_string();
        let bytes = crate::io::read_regular(path, MAX_SCENE_BYTES)
            .map_err(|e| SceneError::new(&source, format!("cannot read the scene file: {e}")))?;
        let text = String::from_utf8(bytes).map_err(|e| {
            SceneError::new(
                &source,
                format!(
                    "the scene file is not UTF-8 text (byte {})",
                    e.utf8_error().valid_up_to()
                ),
            )
        })?;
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
        // Some mistakes (an array too long) pass the first reading; this one names their key.
        deserialize_keyed(doc.clone(), source)?;
        for o in overrides {
            overrides::apply(&mut doc, o).map_err(|e| SceneError::new(source, e.to_string()))?;
        }
        let file = deserialize_keyed(doc.clone(), source).map_err(|e| {
            SceneError::new(
                source,
                format!(
                    "{} (after {})",
                    e.message,
                    overrides
                        .iter()
                        .map(|o| format!("--set {o}"))
                        .collect::<Vec<_>>()
                        .join(" ")
                ),
            )
        })?;
        // Every setting with its default filled in, so that two spellings of one scene (a
        // default left out or written) are the same scene to a checkpoint.
        let resolved = toml::to_string(&file).unwrap_or_default();
        validate(file, source, resolved)
    }

    /// A copy with a different method.
    pub fn with_method(mut self, method: Method) -> Scene {
        self.solver.method = method;
        self
    }
}

/// The scene file from a TOML document; an error names the key at fault in the user's terms.
fn deserialize_keyed(doc: toml::Value, source: &str) -> Result<SceneFile, SceneError> {
    serde_path_to_error::deserialize::<_, SceneFile>(doc.clone()).map_err(|e| {
        let path = e.path().to_string();
        let mut message = user_terms(e.inner().message());
        // A choice given as something other than a string: name the choices, which serde only
        // lists for a string it does not know.
        if message.contains("expected string only") {
            if let Some(choices) = choices_at(&doc, &path) {
                message = format!("expected a string, one of {choices}");
            }
        }
        if path.is_empty() || path == "." {
            SceneError::new(source, message)
        } else {
            SceneError::new(source, format!("`{path}`: {message}"))
        }
    })
}

/// A serde message with the schema's type names replaced by what a scene file calls them.
pub(crate) fn user_terms(message: &str) -> String {
    let mut out = String::new();
    let mut rest = message.trim();
    while let Some(i) = rest.find("struct ") {
        out.push_str(&rest[..i]);
        let after = &rest[i + 7..];
        let end = after
            .find(|c: char| !c.is_alphanumeric() && c != '_')
            .unwrap_or(after.len());
        out.push_str("a table");
        rest = &after[end..];
    }
    out.push_str(rest);
    let words = [
        ("expected f64", "expected a number"),
        ("expected f32", "expected a number"),
        ("expected u32", "expected a whole number ≥ 0"),
        ("expected u64", "expected a whole number ≥ 0"),
        ("expected i64", "expected a whole number"),
        ("expected a sequence", "expected an array"),
    ];
    for (from, to) in words {
        out = out.replace(from, to);
    }
    out.replace('\n', " ")
}

/// The values a choice at dotted `path` takes, as serde lists them when given a string it does
/// not know (`None` if the path cannot be set or the error is of another kind).
fn choices_at(doc: &toml::Value, path: &str) -> Option<String> {
    let mut probe = doc.clone();
    overrides::apply(&mut probe, &format!("{path}=\"\u{1}\"")).ok()?;
    let e = serde_path_to_error::deserialize::<_, SceneFile>(probe).err()?;
    let m = e.inner().message().to_string();
    // "unknown variant `…`, expected one of `a`, `b`" or "… expected `a` or `b`".
    let list = m
        .strip_prefix("unknown variant")?
        .split_once(", expected ")?
        .1;
    let list = list.strip_prefix("one of ").unwrap_or(list);
    Some(list.trim().to_string())
}

/// A number as a message shows it: plain unless very large or very small.
pub(crate) fn number(v: f64) -> String {
    if v != 0.0 && v.is_finite() && !(1e-4..1e7).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

fn check(ok: bool, source: &str, key: &str, expected: &str) -> Result<(), SceneError> {
    if ok {
        Ok(())
    } else {
        Err(SceneError::new(source, format!("`{key}`: {expected}")))
    }
}

/// `v` within `[lo, hi]` (a range a user can reach on purpose), or an error naming the key, the
/// range with its unit, and the value given.
fn within(src: &str, key: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), SceneError> {
    check(
        v >= lo && v <= hi,
        src,
        key,
        &format!(
            "expected {} to {}{unit}, got {}",
            number(lo),
            number(hi),
            number(v)
        ),
    )
}

/// The largest scene file read (a scene is a page of text; shapes from files are OpenVDB inputs).
const MAX_SCENE_BYTES: u64 = 64 << 20;

/// Coordinates of points and sizes in a scene stay within this many metres of the origin.
pub const MAX_COORDINATE: f64 = 1e6;
/// Speeds a scene may give (initial liquid, prescribed flows), in m/s.
pub const MAX_SPEED: f64 = 1e4;

fn finite3(v: [f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn validate(f: SceneFile, src: &str, resolved_toml: String) -> Result<Scene, SceneError> {
    // Files a scene names (OpenVDB inputs) are relative to the scene file.
    let base = Path::new(src).parent().unwrap_or(Path::new("."));
    // A plain file name: it names the output files and the default output directory, so `..`
    // (the working directory) and hidden names are refused.
    let name_ok = !f.name.is_empty()
        && f.name.len() <= 128
        && !f.name.starts_with('.')
        && f.name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c));
    check(
        name_ok,
        src,
        "name",
        "expected 1 to 128 letters, digits, `_`, `-` or `.`, not starting with `.` (it names output files and the default output directory)",
    )?;
    let domain = validate_domain(&f.domain, src)?;
    validate_time(&f.time, src)?;
    validate_physics(&f.physics, src)?;
    validate_solver(&f.solver, &f.pressure, src)?;
    validate_particles(&f.particles, f.solver.method, src)?;
    validate_exnb(&f.exnb, src)?;
    validate_output(&f.output, src)?;
    validate_kinematic(&f.kinematic, src)?;
    let mut warnings = Vec::new();
    let liquids = validate_liquids(&f.liquid, &domain, src, base, &mut warnings)?;
    let mut obstacles = Vec::new();
    for (i, spec) in f.obstacle.iter().enumerate() {
        let key = format!("obstacle[{i}]");
        obstacles.push(spec.to_obstacle(&key, &f.time, base, src)?);
    }
    let (sources, drains) = validate_flows(&f.source, &f.drain, &domain, src, base)?;
    warn_about_sources(&sources, &obstacles, &domain, src, &mut warnings);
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
        sources,
        drains,
        resolved_toml,
        warnings,
    })
}

fn validate_domain(d: &DomainSpec, src: &str) -> Result<Domain, SceneError> {
    check(
        finite3(d.min)
            && finite3(d.max)
            && d.min
                .iter()
                .chain(&d.max)
                .all(|v| v.abs() <= MAX_COORDINATE),
        src,
        "domain.min/domain.max",
        &format!("expected finite coordinates within ±{MAX_COORDINATE} m"),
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
    check(
        h >= 1e-6,
        src,
        "domain.resolution",
        &format!("the cell size would be {h:e} m; expected cells of at least 1 µm: enlarge the domain or lower the resolution"),
    )?;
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
    Ok(Domain {
        transform: Transform {
            origin: d.min,
            voxel_size: h,
        },
        cells,
        boundary,
    })
}

fn validate_time(t: &TimeParams, src: &str) -> Result<(), SceneError> {
    within(src, "time.fps", t.fps, 1e-3, 1e6, " frames per second")?;
    within(src, "time.max_dt", t.max_dt, 1e-9, 1e3, " s")?;
    check(
        (1..=100_000_000).contains(&t.max_steps_per_frame),
        src,
        "time.max_steps_per_frame",
        "expected 1 to 100000000 steps",
    )?;
    check(
        t.max_substeps <= 100_000_000,
        src,
        "time.max_substeps",
        "expected 0 (no floor on the step) to 100000000 steps per frame",
    )
}

fn validate_physics(p: &PhysicsParams, src: &str) -> Result<(), SceneError> {
    check(
        finite3(p.gravity) && norm(p.gravity) <= 1e4,
        src,
        "physics.gravity",
        &format!(
            "expected a finite vector of at most 1e4 m/s² (about 1000 g), got {:?}",
            p.gravity
        ),
    )?;
    within(src, "physics.density", p.density, 1e-3, 1e5, " kg/m³")
}

fn validate_solver(s: &SolverParams, pr: &PressureParams, src: &str) -> Result<(), SceneError> {
    within(src, "solver.cfl", s.cfl, 1e-3, 64.0, " cells per step")?;
    check(
        (1..=1000).contains(&s.reinit_sweeps),
        src,
        "solver.reinit_sweeps",
        "expected 1 to 1000 sweeps",
    )?;
    within(
        src,
        "solver.volume_correction_time",
        s.volume_correction_time,
        1e-4,
        1e6,
        " s",
    )?;
    check(
        s.band_margin <= 32,
        src,
        "solver.band_margin",
        "expected at most 32 cells",
    )?;
    check(
        pr.tolerance >= 1e-12 && pr.tolerance < 1.0,
        src,
        "pressure.tolerance",
        &format!(
            "expected a relative residual from 1e-12 to below 1, got {}",
            pr.tolerance
        ),
    )?;
    check(
        (1..=100_000).contains(&pr.max_iterations),
        src,
        "pressure.max_iterations",
        "expected 1 to 100000 iterations",
    )
}

fn validate_particles(pa: &ParticleParams, method: Method, src: &str) -> Result<(), SceneError> {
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
    within(
        src,
        "particles.substep_cells",
        pa.substep_cells,
        0.05,
        64.0,
        " cells",
    )?;
    within(
        src,
        "particles.ballistic_lifetime",
        pa.ballistic_lifetime,
        0.0,
        1e3,
        " s",
    )?;
    check(
        !(MethodPlan::new(method).region_ends_inside_liquid() && pa.surface == SurfaceOffset::None),
        src,
        "particles.surface",
        "\"none\" is for nbflip and flip only: exnb's particle region ends inside the liquid, \
         where the tighter ball rounds it away (Zalesak's sphere loses 37 % in one turn); \
         use \"half_cell\" or another method",
    )
}

fn validate_exnb(e: &ExnbParams, src: &str) -> Result<(), SceneError> {
    // The filters' taps reach 3σ, at most one tile.
    let widest = crate::grid::TILE_DIM as f64 / 3.0;
    check(
        e.sigma > 0.0 && e.sigma <= widest,
        src,
        "exnb.sigma",
        &format!(
            "expected a Gaussian width in (0, {widest:.3}] cells (the filters reach 3σ, at most a tile), got {}",
            e.sigma
        ),
    )?;
    for (key, v) in [
        ("exnb.amp_velocity", e.amp_velocity),
        ("exnb.amp_geometry", e.amp_geometry),
        ("exnb.threshold_velocity", e.threshold_velocity),
        ("exnb.threshold_geometry", e.threshold_geometry),
    ] {
        within(src, key, v, 0.0, 1e6, "")?;
    }
    within(src, "exnb.cooling", e.cooling, 0.0, 1e6, " per second")?;
    within(
        src,
        "exnb.snap_distance",
        e.snap_distance,
        0.0,
        4.0,
        " cells",
    )?;
    check(
        e.propagation_dtau > 0.0 && e.propagation_dtau <= 1.0,
        src,
        "exnb.propagation_dtau",
        "expected Δτ in (0, 1] cells (the upwind scheme is unstable beyond one cell)",
    )?;
    check(
        e.propagation_iterations <= 256,
        src,
        "exnb.propagation_iterations",
        "expected 0 (tied to the particle band) to 256 iterations",
    )
}

/// The largest `output.start_frame` (file numbers stay far from u32's end).
const MAX_START_FRAME: u32 = 1_000_000;

fn validate_output(o: &OutputParams, src: &str) -> Result<(), SceneError> {
    for g in &o.grids {
        check(
            ["surface", "vel", "theta", "pressure", "heat", "collision"].contains(&g.as_str()),
            src,
            "output.grids",
            &format!(
                "unknown grid `{}`: expected any of surface, vel, theta, pressure, heat, collision",
                printable(g)
            ),
        )?;
    }
    check(
        o.mesh_resolution == 1 || o.mesh_resolution == 2,
        src,
        "output.mesh_resolution",
        "expected 1 or 2",
    )?;
    check(
        o.mesh_relax <= MAX_MESH_RELAX,
        src,
        "output.mesh_relax",
        &format!("expected 0 to {MAX_MESH_RELAX} rounds of mesh smoothing (0 = off)"),
    )?;
    check(
        o.mesh_min_piece.is_finite() && o.mesh_min_piece >= 0.0,
        src,
        "output.mesh_min_piece",
        "expected a volume in cells³ of 0 or more (0 keeps every piece)",
    )?;
    check(
        o.start_frame <= MAX_START_FRAME,
        src,
        "output.start_frame",
        &format!("expected 0 to {MAX_START_FRAME} (the file number of t = 0; 1 as Houdini and Blender count)"),
    )?;
    check(
        o.smooth <= MAX_SMOOTH,
        src,
        "output.smooth",
        &format!("expected 0 to {MAX_SMOOTH} steps of smoothing (0 = off)"),
    )
}

/// Most mesh smoothing rounds a scene may ask for: each is a pass over every vertex, and past a
/// few the quarter-cell hold is all that shapes the mesh.
const MAX_MESH_RELAX: u32 = 10;

/// Most smoothing steps a scene may ask for: past it, drops a few cells across are gone.
const MAX_SMOOTH: u32 = 20;

fn validate_kinematic(k: &KinematicParams, src: &str) -> Result<(), SceneError> {
    within(src, "kinematic.period", k.period, 1e-6, 1e6, " s")?;
    check(
        finite3(k.axis) && k.axis.iter().any(|&v| v != 0.0),
        src,
        "kinematic.axis",
        "expected a finite, non-zero axis",
    )?;
    check(
        k.center
            .is_none_or(|c| finite3(c) && c.iter().all(|v| v.abs() <= MAX_COORDINATE)),
        src,
        "kinematic.center",
        &format!("expected a finite point within ±{MAX_COORDINATE} m"),
    )?;
    check(
        finite3(k.velocity) && norm(k.velocity) <= MAX_SPEED,
        src,
        "kinematic.velocity",
        &format!("expected a finite velocity of at most {MAX_SPEED} m/s"),
    )
}

fn validate_liquids(
    specs: &[ShapeSpec],
    domain: &Domain,
    src: &str,
    base: &Path,
    warnings: &mut Vec<String>,
) -> Result<Vec<LiquidBody>, SceneError> {
    let mut liquids = Vec::new();
    for (i, spec) in specs.iter().enumerate() {
        let key = format!("liquid[{i}]");
        let (shape, velocity, subtract) = spec.to_liquid(&key, base, src)?;
        let inside = overlaps_domain(&shape, domain) || subtract;
        check(
            inside,
            src,
            &key,
            "this liquid lies entirely outside the domain: move it inside `domain.min`..`domain.max`",
        )?;
        if let Some(t) = shape.thickness().filter(|&t| !subtract && t < domain.h()) {
            warnings.push(format!(
                "{src}: `{key}` is {t:.3e} m thick, thinner than a cell ({:.3e} m): it will be partly resolved or lost; raise `domain.resolution` to keep it",
                domain.h()
            ));
        }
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
    Ok(liquids)
}

/// `[[source]]` and `[[drain]]`: each must reach into the domain.
fn validate_flows(
    sources: &[ShapeSpec],
    drains: &[ShapeSpec],
    domain: &Domain,
    src: &str,
    base: &Path,
) -> Result<(Vec<crate::sources::Source>, Vec<crate::sources::Drain>), SceneError> {
    let mut out = (Vec::new(), Vec::new());
    for (list, drain) in [(sources, false), (drains, true)] {
        let table = if drain { "drain" } else { "source" };
        for (i, spec) in list.iter().enumerate() {
            let key = format!("{table}[{i}]");
            let f = spec.to_flow(&key, drain, base, src)?;
            check(
                overlaps_domain(&f.shape, domain),
                src,
                &key,
                &format!("this {table} lies entirely outside the domain: move it inside `domain.min`..`domain.max`"),
            )?;
            if drain {
                out.1.push(crate::sources::Drain {
                    shape: f.shape,
                    start: f.start,
                    end: f.end,
                    rate: f.rate,
                });
            } else {
                out.0.push(crate::sources::Source {
                    shape: f.shape,
                    velocity: f.velocity,
                    start: f.start,
                    end: f.end,
                    rate: f.rate,
                });
            }
        }
    }
    Ok(out)
}

/// Sources that cannot emit: thinner than a cell (no cell centre may fall inside), or wholly
/// inside a static obstacle (its cells are solid), sampled on a 9³ lattice over the source's
/// bounds within the domain.
fn warn_about_sources(
    sources: &[crate::sources::Source],
    obstacles: &[crate::solids::Obstacle],
    domain: &Domain,
    src: &str,
    warnings: &mut Vec<String>,
) {
    let h = domain.h();
    let (lo, size) = (domain.transform.origin, domain.size());
    for (i, source) in sources.iter().enumerate() {
        let key = format!("source[{i}]");
        if let Some(t) = source.shape.thickness().filter(|&t| t < h) {
            warnings.push(format!(
                "{src}: `{key}` is {t:.3e} m thick, thinner than a cell ({h:.3e} m): it may emit little or nothing; widen it or raise `domain.resolution`"
            ));
            continue;
        }
        let Some((blo, bhi)) = source.shape.bounds() else {
            continue;
        };
        let (a, b): (Vec3, Vec3) = (
            std::array::from_fn(|k| blo[k].max(lo[k])),
            std::array::from_fn(|k| bhi[k].min(lo[k] + size[k])),
        );
        let lattice = (0..729).map(|n| {
            let f = [n / 81, n / 9 % 9, n % 9].map(|v| (v as f64 + 0.5) / 9.0);
            std::array::from_fn::<f64, 3, _>(|k| a[k] + f[k] * (b[k] - a[k]))
        });
        let solid = |p: Vec3| {
            obstacles
                .iter()
                .position(|o| o.motion.is_none() && (o.shape.sdf(p) < 0.0) != o.invert)
        };
        let mut inside = lattice.filter(|&p| source.shape.sdf(p) < 0.0).peekable();
        if inside.peek().is_none() {
            continue;
        }
        let buried: Option<Vec<usize>> = inside.map(solid).collect();
        if let Some(j) = buried.map(|hits| hits[0]) {
            warnings.push(format!(
                "{src}: `{key}` lies inside the obstacles (`obstacle[{j}]` and any others over it): it emits nothing there; move it out of the solid"
            ));
        }
    }
}

/// Whether the shape's bounds overlap the domain and some point of the domain is inside it.
fn overlaps_domain(shape: &Shape, domain: &Domain) -> bool {
    let (lo, size) = (domain.transform.origin, domain.size());
    shape
        .bounds()
        .is_none_or(|(blo, bhi)| (0..3).all(|a| bhi[a] > lo[a] && blo[a] < lo[a] + size[a]))
        && shape_reaches_domain(shape, domain)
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
