//! Helpers shared by the behaviour tests.
#![allow(dead_code)]

use exnb::scene::Scene;
use exnb::sim::stats::StepStats;
use exnb::sim::Simulation;
use std::path::PathBuf;

/// A 16-cell liquid cube in a 32³ box (edges 0.4 cells past a cell centre), falling from rest.
pub const BLOCK: &str = r#"
    name = "block"
    [domain]
    max = [1.0, 1.0, 1.0]
    resolution = 32
    [[liquid]]
    shape = "box"
    min = [0.2, 0.3, 0.2]
    max = [0.7, 0.7, 0.7]
"#;

/// A scene named `name` in the unit box at `resolution` cells whose liquid is one `[[liquid]]`
/// entry with the keys `liquid` (one per line), for the small inline scenes tests build.
pub fn unit_box_scene(name: &str, resolution: u32, liquid: &str) -> String {
    format!("name = \"{name}\"\n[domain]\nresolution = {resolution}\n[[liquid]]\n{liquid}\n")
}

/// A scene from TOML text, with overrides.
pub fn scene(toml: &str, overrides: &[&str]) -> Scene {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scene::parse(toml, "<test scene>", &o).unwrap_or_else(|e| panic!("{e}"))
}

/// A scene file of the repository, with overrides.
pub fn repo_scene(name: &str, overrides: &[&str]) -> Scene {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    Scene::load(&repo_path(&format!("scenes/{name}")), &o).unwrap_or_else(|e| panic!("{e}"))
}

/// A path inside the repository.
pub fn repo_path(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// Runs `frames` frames and returns every step's statistics.
pub fn run_frames(sim: &mut Simulation, frames: u32) -> Vec<StepStats> {
    let mut out = Vec::new();
    for _ in 0..frames {
        sim.run_frame(|s| out.push(s.clone())).unwrap();
    }
    out
}

/// Runs until simulated time `t` (whole frames).
pub fn run_until(sim: &mut Simulation, t: f64) -> Vec<StepStats> {
    let frames = (t * sim.scene.time.fps).round() as u32;
    run_frames(sim, frames)
}

/// A scratch directory unique to this test process and `name`.
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("exnb-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs `f` on a rayon pool of `threads` threads.
pub fn with_threads<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

/// Whether every value of every field is finite.
pub fn all_finite(sim: &Simulation) -> bool {
    let g = &sim.grid;
    let ok = |f: &exnb::grid::Field<f32>| f.tiles().iter().flatten().all(|v| v.is_finite());
    ok(&g.phi) && g.vel.iter().all(ok) && ok(&g.pressure)
}

/// What `exnb ARGS` did: its exit status (-1 if killed by a signal) and its standard error.
pub struct Outcome {
    /// Exit status.
    pub code: i32,
    /// Standard error.
    pub stderr: String,
}

/// Runs the exnb binary with `args` and asserts it did not panic.
pub fn exnb_run(args: &[&str]) -> Outcome {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_exnb"))
        .args(args)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(
        !stderr.contains("panicked"),
        "exnb {args:?} panicked: {stderr}"
    );
    Outcome {
        code: o.status.code().unwrap_or(-1),
        stderr,
    }
}

/// Runs the embedded default scene (the dam break) for two frames at 32 cells into `dir`, with
/// `extra` arguments, and asserts it succeeded.
pub fn run_default_scene(dir: &std::path::Path, extra: &[&str]) {
    let d = dir.display().to_string();
    let mut args = vec!["run", "--frames", "2", "--resolution", "32", "--quiet"];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--out", &d]);
    let out = exnb_run(&args);
    assert_eq!(out.code, 0, "{}", out.stderr);
}

/// Writes `text` to `dir/name` and returns the path as a string.
pub fn write_file(dir: &std::path::Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

/// Runs the repository scene `scene` with `method` at 32 cells for `frames` frames straight, and
/// again killed after `first` frames then resumed; asserts that `files` of both runs' outputs
/// hold the same bytes.
pub fn assert_resumes_to_the_same_bytes(
    scene: &str,
    method: &str,
    first: u32,
    frames: u32,
    files: &[&str],
) {
    let path = repo_path(scene);
    let path = path.to_str().unwrap();
    let tag = std::path::Path::new(scene)
        .file_stem()
        .unwrap()
        .to_string_lossy();
    let (straight, resumed) = (
        scratch(&format!("{tag}-straight")),
        scratch(&format!("{tag}-resumed")),
    );
    let run = |out: &std::path::Path, frames: u32, resume: bool| {
        let (o, f) = (out.to_str().unwrap(), frames.to_string());
        let mut args = vec![
            "run",
            path,
            "--method",
            method,
            "--resolution",
            "32",
            "--frames",
            &f,
            "--quiet",
            "--out",
            o,
        ];
        if resume {
            args.push("--resume");
        }
        let r = exnb_run(&args);
        assert_eq!(r.code, 0, "{}", r.stderr);
    };
    run(&straight, frames, false);
    run(&resumed, first, false);
    run(&resumed, frames, true);
    for f in files {
        let same =
            std::fs::read(straight.join(f)).unwrap() == std::fs::read(resumed.join(f)).unwrap();
        assert!(same, "{f} differs after resuming");
    }
}

/// A run's per-step records (`OUT/stats.jsonl`) without their wall-clock timings: what two runs
/// that should match are compared by.
pub fn step_records(dir: &std::path::Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("stats.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("timings_ms");
            v.to_string()
        })
        .collect()
}

/// Writes the box `lo`..`hi` as an OpenVDB level set with voxels of `h` (voxel centres on the
/// simulation's nodes), a band of three voxels: an obstacle sequence's frame.
pub fn write_box_level_set(path: &std::path::Path, lo: [f64; 3], hi: [f64; 3], h: f64) {
    use exnb::io::vdb::{encode_file, AnyGrid, Compression, GridClass, Leaf, VdbGrid};
    let shape = exnb::shapes::Shape::Box { min: lo, max: hi };
    let band = 3.0 * h;
    let mut leaves: std::collections::BTreeMap<[i32; 3], Leaf<f32>> = Default::default();
    let first: [i32; 3] = std::array::from_fn(|a| ((lo[a] - band) / h).floor() as i32 - 1);
    let last: [i32; 3] = std::array::from_fn(|a| ((hi[a] + band) / h).ceil() as i32 + 1);
    for i in first[0]..=last[0] {
        for j in first[1]..=last[1] {
            for k in first[2]..=last[2] {
                let d = shape.sdf([i as f64 * h, j as f64 * h, k as f64 * h]);
                if d.abs() >= band {
                    continue;
                }
                let c = [i, j, k];
                let o = c.map(|v| v & !7);
                leaves
                    .entry(o)
                    .or_insert_with(|| Leaf::new(o, band as f32))
                    .set_active(exnb::grid::voxel_offset(c), d as f32);
            }
        }
    }
    let grid = VdbGrid {
        name: "surface".into(),
        class: GridClass::LevelSet,
        background: band as f32,
        leaves: leaves.into_values().collect(),
        tiles: Vec::new(),
        voxel_size: h,
        translation: [0.0; 3],
        rotation: None,
        metadata: Vec::new(),
        vector_type: None,
    };
    let bytes = encode_file(&[AnyGrid::Float(grid)], Compression::Zip, false, 7);
    std::fs::write(path, bytes).unwrap();
}
