//! OpenVDB output, checked with the real OpenVDB library (pyopenvdb through
//! `tools/vdb_check.py`), its command-line tools, and vdb-rs.
//!
//! These tests need Debian's python3-openvdb and libopenvdb-tools (`tools/install-test-deps.sh` installs them);
//! without them they fail and say so, never skip.

mod common;

use common::*;
use exnb::io::vdb::{AnyGrid, VdbGrid, VdbValue};
use exnb::output;
use exnb::sim::Simulation;
use serde_json::{json, Value};
use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

const PYTHON: &str = "/usr/bin/python3";

fn checker() -> std::path::PathBuf {
    repo_path("tools/vdb_check.py")
}

/// Runs vdb_check.py on `file` with extra arguments; returns its JSON report and exit status.
fn vdb_check(file: &Path, args: &[&str]) -> (Value, bool) {
    let out = Command::new(PYTHON)
        .arg(checker())
        .arg(file)
        .args(args)
        .output()
        .unwrap_or_else(|e| {
            panic!("cannot run {PYTHON}: {e}; install python3-openvdb (tools/install-test-deps.sh does)")
        });
    let text = String::from_utf8_lossy(&out.stdout);
    let report: Value = serde_json::from_str(&text).unwrap_or_else(|e| {
        panic!(
            "vdb_check.py printed no JSON ({e}): {text}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    if let Some(errs) = report["errors"].as_array() {
        for e in errs {
            assert!(
                !e.as_str().unwrap_or("").contains("pyopenvdb is not importable"),
                "OpenVDB's Python binding is missing: apt-get install -y python3-openvdb (tools/install-test-deps.sh does)"
            );
        }
    }
    (report, out.status.success())
}

/// Every active voxel of a grid (and a few inactive ones) as vdb_check `--values` entries.
fn expected_values<T: VdbValue>(g: &VdbGrid<T>, half: bool, out: &mut Vec<Value>) {
    let value = |v: &T| {
        let v = if half { v.rounded_to_half() } else { *v };
        let c = v.components();
        if T::COMPONENTS == 1 {
            json!(c[0])
        } else {
            json!([c[0], c[1], c[2]])
        }
    };
    for l in &g.leaves {
        for n in 0..512 {
            let active = l.active[n >> 6] >> (n & 63) & 1 == 1;
            // All active voxels; every 37th inactive one (their stored value must survive too).
            if active || n % 37 == 0 {
                let ijk = [
                    l.origin[0] + (n >> 6) as i32,
                    l.origin[1] + ((n >> 3) & 7) as i32,
                    l.origin[2] + (n & 7) as i32,
                ];
                out.push(json!({"grid": g.name, "ijk": ijk, "value": value(&l.values[n])}));
            }
        }
    }
    for (o, v) in &g.tiles {
        out.push(json!({"grid": g.name, "ijk": [o[0] + 3, o[1] + 4, o[2] + 5], "value": value(v)}));
    }
}

fn grid_named<'a>(report: &'a Value, name: &str) -> &'a Value {
    report["grids"]
        .as_array()
        .unwrap()
        .iter()
        .find(|g| g["name"] == name)
        .unwrap_or_else(|| panic!("no grid {name} in {report}"))
}

/// A dam-break frame with every grid kind, after some motion.
fn moving_sim(method: &str) -> Simulation {
    let mut sim = Simulation::new(repo_scene(
        "dam_break.toml",
        &[
            &format!("solver.method={method}"),
            "domain.resolution=48",
            "output.grids=[\"surface\", \"vel\", \"pressure\", \"theta\"]",
        ],
    ))
    .unwrap();
    run_frames(&mut sim, 4);
    sim
}

#[test]
fn every_grid_precision_and_compression_reads_back_in_openvdb() {
    let mut sim = moving_sim("levelset");
    let dir = scratch("vdb-all");
    let h = sim.domain.h();
    for compression in ["zip", "none"] {
        for half in [false, true] {
            sim.scene.output.compression = serde_json::from_value(json!(compression)).unwrap();
            sim.scene.output.half = half;
            let path = dir.join(format!("f_{compression}_{half}.vdb"));
            std::fs::write(&path, output::encode_frame(&sim)).unwrap();
            let grids = output::frame_grids(&sim);
            let mut want = Vec::new();
            for g in &grids {
                match g {
                    AnyGrid::Float(g) => expected_values(g, half, &mut want),
                    AnyGrid::Vec3(g) => expected_values(g, half, &mut want),
                }
            }
            let values = dir.join(format!("v_{compression}_{half}.json"));
            std::fs::write(&values, serde_json::to_vec(&want).unwrap()).unwrap();
            let (report, ok) = vdb_check(
                &path,
                &[
                    "--expect",
                    "surface:float:level_set",
                    "--expect",
                    "vel:vec3",
                    "--expect",
                    "pressure:float",
                    "--values",
                    values.to_str().unwrap(),
                ],
            );
            assert!(ok, "{compression} half={half}: {}", report["errors"]);
            assert_eq!(report["values_mismatched"], 0);
            assert!(report["values_checked"].as_u64().unwrap() > 10_000);
            for g in &grids {
                let r = grid_named(&report, g.name());
                assert_eq!(
                    r["active_voxels"].as_u64().unwrap(),
                    g.active_voxels(),
                    "{}",
                    g.name()
                );
                assert_eq!(r["half_float"], half);
                // Voxel (0,0,0) sits where the simulation has the centre of cell (0,0,0).
                let o = sim.domain.transform.voxel_center([0, 0, 0]);
                for a in 0..3 {
                    let w = r["index_origin_world"][a].as_f64().unwrap();
                    assert!((w - o[a]).abs() < 1e-12, "origin {w} vs {}", o[a]);
                    assert!((r["voxel_size"][a].as_f64().unwrap() - h).abs() < 1e-15);
                }
            }
            let s = grid_named(&report, "surface");
            let bg = if half {
                sim.grid.band.rounded_to_half()
            } else {
                sim.grid.band
            };
            assert_eq!(s["background"].as_f64().unwrap() as f32, bg);
            assert_eq!(
                grid_named(&report, "vel")["metadata"]["vector_type"],
                "contravariant relative"
            );
            // The file number: four frames after t = 0, counted from `output.start_frame` = 1.
            assert_eq!(s["metadata"]["frame"], 5);
        }
    }
}

#[test]
fn the_level_set_is_a_proper_openvdb_level_set() {
    let deep = r#"
        name = "deep_pool"
        [domain]
        max = [1.0, 1.0, 1.0]
        resolution = 48
        [[liquid]]
        shape = "box"
        min = [0.0, 0.0, 0.0]
        max = [1.0, 0.6, 1.0]
    "#;
    let mut sim = Simulation::new(scene(deep, &["solver.method=levelset"])).unwrap();
    run_frames(&mut sim, 1);
    let g = output::surface_grid(&sim);
    let bg = g.background;
    // Active values lie strictly inside the band; inactive ones are exactly ±background.
    for l in &g.leaves {
        for n in 0..512 {
            let v = l.values[n];
            if l.active[n >> 6] >> (n & 63) & 1 == 1 {
                assert!(v.abs() < bg);
            } else {
                assert!(v == bg || v == -bg, "inactive {v}");
            }
        }
    }
    assert!(
        !g.tiles.is_empty(),
        "the pool's interior must be −background tiles"
    );
    assert!(g.tiles.iter().all(|&(_, v)| v == -bg));
}

#[test]
fn float_grids_read_back_through_vdb_rs() {
    let mut sim2 = moving_sim("nbflip");
    let dir = scratch("vdb-rs");
    let path = dir.join("f.vdb");
    for compression in ["zip", "none"] {
        sim2.scene.output.compression = serde_json::from_value(json!(compression)).unwrap();
        std::fs::write(&path, output::encode_frame(&sim2)).unwrap();
        let mut r =
            vdb_rs::VdbReader::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()))
                .unwrap();
        for name in ["surface", "pressure"] {
            let ours = match output::frame_grids(&sim2)
                .into_iter()
                .find(|g| g.name() == name)
                .unwrap()
            {
                AnyGrid::Float(g) => g,
                _ => unreachable!(),
            };
            let mut want: HashMap<[i32; 3], f32> = HashMap::new();
            for l in &ours.leaves {
                for n in 0..512 {
                    if l.active[n >> 6] >> (n & 63) & 1 == 1 {
                        let c = [
                            l.origin[0] + (n >> 6) as i32,
                            l.origin[1] + ((n >> 3) & 7) as i32,
                            l.origin[2] + (n & 7) as i32,
                        ];
                        want.insert(c, l.values[n]);
                    }
                }
            }
            let grid = r.read_grid::<f32>(name).unwrap();
            let mut seen = 0usize;
            for (p, v, level) in grid.iter() {
                assert!(
                    matches!(level, vdb_rs::VdbLevel::Voxel),
                    "{name}: unexpected active tile"
                );
                let c = [p.x as i32, p.y as i32, p.z as i32];
                assert_eq!(
                    want.get(&c).copied(),
                    Some(v),
                    "{name} {compression} at {c:?}"
                );
                seen += 1;
            }
            assert_eq!(seen, want.len(), "{name} {compression}: active voxel count");
        }
    }
}

#[test]
fn openvdb_tools_open_and_render_a_frame() {
    // Every grid kind exnb writes, in one file.
    let mut sim = moving_sim("exnb");
    sim.scene.output.grids = output::GRID_NAMES.iter().map(|s| s.to_string()).collect();
    let dir = scratch("vdb-tools");
    output::write_frame(&sim, &dir).unwrap();
    let path = output::frame_path(&dir, &sim.scene.name, output::file_number(&sim));
    // Four frames after t = 0, numbered from `output.start_frame` = 1.
    assert!(path.ends_with("dam_break.0005.vdb"), "{}", path.display());
    let print = Command::new("vdb_print")
        .arg("-l")
        .arg(&path)
        .output()
        .expect("vdb_print is missing: apt-get install -y libopenvdb-tools (tools/install-test-deps.sh does)");
    let text = String::from_utf8_lossy(&print.stdout).to_string()
        + &String::from_utf8_lossy(&print.stderr);
    assert!(print.status.success() && !text.contains("ERROR"), "{text}");
    // All but `collision`, which only the first two frames hold (the cylinders are static).
    for name in ["surface", "vel", "theta", "pressure", "heat"] {
        assert!(text.contains(&format!("Name: {name}")), "{text}");
    }
    // Render the surface from in front of the tank and check the image is not blank.
    let ppm = dir.join("surface.ppm");
    let r = Command::new("vdb_render")
        .arg(&path)
        .arg(&ppm)
        .args([
            "-res",
            "160x120",
            "-name",
            "surface",
            "-translate",
            "0.5,0.2,1.5",
        ])
        .output()
        .expect("vdb_render is missing: apt-get install -y libopenvdb-tools");
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let img = std::fs::read(&ppm).unwrap();
    // P6 header, then RGB bytes: some pixels lit, some not.
    let body = &img[img.len() - 160 * 120 * 3..];
    let lit = body.chunks(3).filter(|p| p.iter().any(|&c| c > 20)).count();
    assert!(
        lit > 200 && lit < 160 * 120,
        "{lit} lit pixels of {}",
        160 * 120
    );
}

#[test]
fn frames_are_written_atomically_by_the_run() {
    let dir = scratch("vdb-run");
    run_default_scene(&dir, &[]);
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            ".exnb.lock",
            "checkpoint.bin",
            "dam_break.0001.vdb",
            "dam_break.0002.vdb",
            "dam_break.0003.vdb",
            "scene.resolved.toml",
            "stats.jsonl",
            "summary.json"
        ],
        "no temporary files may remain (the run's lock and resolved scene stay)"
    );
    let (report, ok) = vdb_check(
        &dir.join("dam_break.0003.vdb"),
        &["--expect", "surface:float:level_set"],
    );
    assert!(ok, "{report}");
    // The output phase is timed in the frame's last step.
    let log = std::fs::read_to_string(dir.join("stats.jsonl")).unwrap();
    assert!(log.lines().filter(|l| l.contains("\"output\"")).count() == 2);
}

#[test]
fn exnb_frames_carry_theta() {
    let sim = moving_sim("exnb");
    let dir = scratch("vdb-theta");
    let path = dir.join("theta.vdb");
    std::fs::write(&path, output::encode_frame(&sim)).unwrap();
    let grids = output::frame_grids(&sim);
    let theta = grids
        .iter()
        .find(|g| g.name() == "theta")
        .expect("exnb writes theta");
    let mut want = Vec::new();
    if let AnyGrid::Float(g) = theta {
        expected_values(g, false, &mut want);
    }
    let values = dir.join("theta.json");
    std::fs::write(&values, serde_json::to_vec(&want).unwrap()).unwrap();
    let (report, ok) = vdb_check(
        &path,
        &[
            "--expect",
            "theta:float:fog_volume",
            "--values",
            values.to_str().unwrap(),
        ],
    );
    assert!(ok, "{}", report["errors"]);
    let r = grid_named(&report, "theta");
    assert_eq!(r["active_voxels"].as_u64().unwrap(), theta.active_voxels());
    let (lo, hi) = (
        r["active_min"].as_f64().unwrap(),
        r["active_max"].as_f64().unwrap(),
    );
    assert!(lo >= 0.0 && hi <= 1.0 && hi > 0.0, "θ in [{lo}, {hi}]");
    // The level-set method has no θ to write.
    let ls = moving_sim("levelset");
    assert!(output::frame_grids(&ls).iter().all(|g| g.name() != "theta"));
}

#[test]
fn collision_and_heat_grids() {
    let mut sim = Simulation::new(repo_scene(
        "dam_break.toml",
        &[
            "solver.method=exnb",
            "domain.resolution=48",
            "output.grids=[\"surface\", \"heat\", \"collision\"]",
        ],
    ))
    .unwrap();
    run_frames(&mut sim, 1);
    let dir = scratch("vdb-collision");
    let path = dir.join("f1.vdb");
    std::fs::write(&path, output::encode_frame(&sim)).unwrap();
    let grids = output::frame_grids(&sim);
    let mut want = Vec::new();
    for g in &grids {
        if let AnyGrid::Float(g) = g {
            expected_values(g, false, &mut want);
        }
    }
    let values = dir.join("v.json");
    std::fs::write(&values, serde_json::to_vec(&want).unwrap()).unwrap();
    let (report, ok) = vdb_check(
        &path,
        &[
            "--expect",
            "collision:float:level_set",
            "--expect",
            "heat:float",
            "--values",
            values.to_str().unwrap(),
        ],
    );
    assert!(ok, "{}", report["errors"]);
    // The obstacles' distances sit at cell corners: voxel (0,0,0) is the domain's origin.
    let c = grid_named(&report, "collision");
    let o = sim.domain.transform.origin;
    for a in 0..3 {
        assert!((c["index_origin_world"][a].as_f64().unwrap() - o[a]).abs() < 1e-12);
    }
    assert!(
        c["active_voxels"].as_u64().unwrap() > 100,
        "the cylinders are in it"
    );
    assert!(grid_named(&report, "heat")["active_min"].as_f64().unwrap() >= 0.0);
    let print = Command::new("vdb_print")
        .arg("-l")
        .arg(&path)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&print.stdout);
    assert!(
        text.contains("Name: collision") && !text.contains("ERROR"),
        "{text}"
    );
    // Obstacles do not move: later frames leave them out.
    run_frames(&mut sim, 1);
    assert!(output::frame_grids(&sim)
        .iter()
        .all(|g| g.name() != "collision"));
}

/// The heights of the vertices OpenVDB's own mesher (`volumeToMesh`, pyopenvdb's
/// `convertToQuads`) puts on `file`'s `surface` above `above` m whose (x, z) lies in one of
/// `regions` (`[x0, x1, z0, z1]`, m): how many there are and the largest distance of their
/// heights from `level`.
fn vertex_deviation(file: &Path, regions: &[[f64; 4]], above: f64, level: f64) -> f64 {
    let script = r#"
import sys, json
import pyopenvdb as vdb
f, above, level = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
regions = json.loads(sys.argv[4])
g = vdb.read(f, "surface")
points, quads = g.convertToQuads(0.0)
near = [p for p in points if p[1] > above and
        any(r[0] <= p[0] <= r[1] and r[2] <= p[2] <= r[3] for r in regions)]
print(json.dumps({"count": len(near), "worst": max((abs(p[1] - level) for p in near), default=-1.0)}))
"#;
    let out = Command::new(PYTHON)
        .arg("-c")
        .arg(script)
        .arg(file)
        .args([above, level].map(|v| v.to_string()))
        .arg(serde_json::to_string(regions).unwrap())
        .output()
        .unwrap_or_else(|e| panic!("cannot run {PYTHON}: {e}"));
    let text = String::from_utf8_lossy(&out.stdout);
    let v: Value = serde_json::from_str(&text).unwrap_or_else(|e| {
        panic!(
            "no JSON ({e}): {text}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    assert!(
        v["count"].as_u64().unwrap() > 0,
        "no vertices in {regions:?}"
    );
    v["worst"].as_f64().unwrap()
}

/// [`vertex_deviation`] within `reach` m of the walls x = 0 and x = `size` (z in 0..`size`).
fn wall_vertex_deviation(file: &Path, size: f64, reach: f64, above: f64, level: f64) -> f64 {
    let regions = [[0.0, reach, 0.0, size], [size - reach, size, 0.0, size]];
    vertex_deviation(file, &regions, above, level)
}

#[test]
fn a_pool_meets_the_walls_flat_in_openvdbs_mesh_of_its_surface() {
    // A pool at rest 0.3 m deep in a 1 m box at 32 cells. The surface grid carries its band a
    // tile past the walls, so OpenVDB's mesher continues the free surface to the wall instead
    // of closing the liquid along the last active voxels (a staircase of voxel faces down the
    // wall); `surface_walls = "clip"` keeps that for users who want the liquid cut at the wall.
    let pool = "name = \"pool\"\n[domain]\nresolution = 32\n[solver]\nmethod = \"levelset\"\n\
                [[liquid]]\nshape = \"box\"\nmin = [-0.1, -0.1, -0.1]\nmax = [1.1, 0.3, 1.1]\n";
    let h = 1.0 / 32.0;
    let dir = scratch("surface-walls");
    let mut worst = HashMap::new();
    for walls in ["extend", "clip"] {
        let set = format!("output.surface_walls=\"{walls}\"");
        let mut sim = Simulation::new(scene(pool, &[&set])).unwrap();
        sim.frame = 1;
        let out = dir.join(walls);
        std::fs::create_dir_all(&out).unwrap();
        output::write_frame(&sim, &out).unwrap();
        let file = output::frame_path(&out, "pool", output::file_number(&sim));
        worst.insert(walls, wall_vertex_deviation(&file, 1.0, h, 0.05, 0.3));
    }
    eprintln!(
        "near the walls: extended {:.4} cells, clipped {:.3} cells",
        worst["extend"] / h,
        worst["clip"] / h
    );
    assert!(
        worst["extend"] < 0.1 * h,
        "extended: a vertex near the wall {:.3} cells off the free surface",
        worst["extend"] / h
    );
    assert!(
        worst["clip"] > 0.5 * h,
        "clipped: the mesh should close down the wall ({:.3} cells)",
        worst["clip"] / h
    );
}

/// How many edges of OpenVDB's quad mesh of `file`'s `surface` are not shared by exactly two
/// quads (0: the mesh is closed), and how many quads it has.
fn open_edges(file: &Path) -> (u64, u64) {
    let script = r#"
import sys, json, collections
import pyopenvdb as vdb
points, quads = vdb.read(sys.argv[1], "surface").convertToQuads(0.0)
uses = collections.Counter()
for q in quads:
    for k in range(4):
        a, b = int(q[k]), int(q[(k + 1) % 4])
        uses[(min(a, b), max(a, b))] += 1
print(json.dumps({"open": sum(1 for n in uses.values() if n != 2), "quads": len(quads)}))
"#;
    let out = Command::new(PYTHON)
        .arg("-c")
        .arg(script)
        .arg(file)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {PYTHON}: {e}"));
    let v: Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("no JSON ({e}): {}", String::from_utf8_lossy(&out.stderr)));
    (v["open"].as_u64().unwrap(), v["quads"].as_u64().unwrap())
}

#[test]
fn a_deep_pool_around_a_pillar_meshes_closed_and_flat_through_it() {
    // A still pool 0.7 m deep (a tile and more of interior under its band) with a square pillar
    // standing out of it. With `"extend"`, the surface grid inside the pillar holds the liquid's
    // level set extended from beside it, so OpenVDB's mesher continues the flat free surface
    // through the pillar (hidden by it in a render) instead of closing the liquid in steps
    // around it, down to the pillar's foot; and the liquid carried past the walls closes a
    // tile beyond them, interior included, so the mesh of the file alone is closed (a renderer
    // clips it to the domain).
    let pool = "name = \"pillar\"\n[domain]\nresolution = 32\n[solver]\nmethod = \"levelset\"\n\
                [[liquid]]\nshape = \"box\"\nmin = [-0.1, -0.1, -0.1]\nmax = [1.1, 0.7, 1.1]\n\
                [[obstacle]]\nshape = \"box\"\nmin = [0.4, -0.1, 0.4]\nmax = [0.6, 0.9, 0.6]\n";
    let h = 1.0 / 32.0;
    let mut sim = Simulation::new(scene(pool, &[])).unwrap();
    sim.frame = 1;
    let out = scratch("surface-pillar");
    output::write_frame(&sim, &out).unwrap();
    let file = output::frame_path(&out, "pillar", output::file_number(&sim));
    // Inside the pillar's footprint and the cell around it, everywhere above the floor.
    let worst = vertex_deviation(&file, &[[0.4 - h, 0.6 + h, 0.4 - h, 0.6 + h]], 0.0, 0.7);
    eprintln!(
        "in and around the pillar: {:.4} cells off the free surface",
        worst / h
    );
    assert!(
        worst < 0.1 * h,
        "a vertex in the pillar {:.3} cells off the free surface",
        worst / h
    );
    let (open, quads) = open_edges(&file);
    assert!(quads > 1000, "{quads} quads");
    assert_eq!(
        open, 0,
        "{open} open edges in OpenVDB's mesh of the surface"
    );
}

/// The `collision` grid is the obstacles' own level set, whole, wherever the liquid is: a sphere
/// far above a pool (which the solver's solid field, held only near the liquid, never covers) is
/// written with its exact distance in the band, its inside as voxels and tiles of −background,
/// and the volume of a ball (counted at the nodes: within 3 % of 4/3 π r³). Before, the grid held
/// the solid field's tiles only, and this sphere was missing.
#[test]
fn collision_grid_holds_the_whole_obstacle() {
    let (c, r) = ([0.5, 0.7, 0.5], 0.15);
    let toml = format!(
        "name = \"far_sphere\"\n[domain]\nresolution = 48\n\
         [[liquid]]\nshape = \"box\"\nmin = [0.0, 0.0, 0.0]\nmax = [1.0, 0.15, 1.0]\n\
         [[obstacle]]\nshape = \"sphere\"\ncenter = [{}, {}, {}]\nradius = {r}\n",
        c[0], c[1], c[2]
    );
    let sim = Simulation::new(scene(
        &toml,
        &[
            "solver.method=nbflip",
            "output.grids=[\"surface\", \"collision\"]",
        ],
    ))
    .unwrap();
    let grids = output::frame_grids(&sim);
    let Some(AnyGrid::Float(g)) = grids.iter().find(|g| g.name() == "collision") else {
        panic!("no collision grid");
    };
    let h = sim.domain.h();
    let o = g.translation;
    let bg = g.background;
    let (mut worst, mut inside, mut active) = (0.0f64, 0usize, 0usize);
    for leaf in &g.leaves {
        for n in 0..512 {
            let l = [n >> 6 & 7, n >> 3 & 7, n & 7].map(|v| v as i32);
            let p: [f64; 3] = std::array::from_fn(|a| o[a] + (leaf.origin[a] + l[a]) as f64 * h);
            let exact = (0..3).map(|a| (p[a] - c[a]).powi(2)).sum::<f64>().sqrt() - r;
            let v = leaf.values[n] as f64;
            if leaf.active[n / 64] >> (n % 64) & 1 == 1 {
                active += 1;
                worst = worst.max((v - exact).abs());
            } else {
                assert!(exact.abs() >= bg as f64 - 1e-4, "inactive at {exact}");
            }
            inside += (v < 0.0) as usize;
        }
    }
    inside += 512 * g.tiles.iter().filter(|t| t.1 < 0.0).count();
    assert!(active > 1000, "{active} active voxels");
    assert!(worst < 1e-5, "distance error {worst} m");
    let volume = inside as f64 * h.powi(3);
    let ball = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
    assert!(
        (volume / ball - 1.0).abs() < 0.03,
        "{volume} m³ against {ball}"
    );
    // The sphere's top (y = 0.85) is there, 0.55 m above the pool's band.
    let top = g
        .leaves
        .iter()
        .flat_map(|l| {
            (0..512)
                .filter(|n| l.values[*n] < 0.0)
                .map(|n| l.origin[1] + (n as i32 >> 3 & 7))
        })
        .max()
        .unwrap();
    assert!(
        ((top as f64) * h - (c[1] + r)).abs() < 1.5 * h,
        "top node {top}"
    );
}

/// `output.start_frame` numbers the files: t = 0 is file 0001 by default (Houdini's `$F`,
/// Blender and exnb's own sequence input start at 1), 0000 with `output.start_frame = 0`; the
/// same states either way, and each file's `frame` metadata is its number.
#[test]
fn frames_are_numbered_from_the_start_frame() {
    let (one, zero) = (scratch("start-one"), scratch("start-zero"));
    run_default_scene(&one, &["--set", "output.checkpoint_every=0"]);
    run_default_scene(
        &zero,
        &[
            "--set",
            "output.checkpoint_every=0",
            "--set",
            "output.start_frame=0",
        ],
    );
    let names = |d: &std::path::Path| -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".vdb"))
            .collect();
        v.sort();
        v
    };
    assert_eq!(
        names(&one),
        [
            "dam_break.0001.vdb",
            "dam_break.0002.vdb",
            "dam_break.0003.vdb"
        ]
    );
    assert_eq!(
        names(&zero),
        [
            "dam_break.0000.vdb",
            "dam_break.0001.vdb",
            "dam_break.0002.vdb"
        ]
    );
    for (a, b, number) in [("0001", "0000", 1), ("0003", "0002", 3)] {
        let (fa, fb) = (
            one.join(format!("dam_break.{a}.vdb")),
            zero.join(format!("dam_break.{b}.vdb")),
        );
        let (ra, ok) = vdb_check(&fa, &[]);
        assert!(ok, "{ra}");
        let (rb, ok) = vdb_check(&fb, &[]);
        assert!(ok, "{rb}");
        let (sa, sb) = (grid_named(&ra, "surface"), grid_named(&rb, "surface"));
        assert_eq!(sa["metadata"]["frame"], number);
        assert_eq!(sb["metadata"]["frame"], number - 1);
        assert_eq!(sa["metadata"]["time"], sb["metadata"]["time"]);
        assert_eq!(sa["active_voxels"], sb["active_voxels"]);
    }
}

/// `output.up = "z"` stands the tank up for a z-up DCC: the same voxels, but the grids' map
/// (an `AffineMap`, read by OpenVDB itself) takes index y to world +z and index z to world −y,
/// each velocity (x, y, z) becomes (x, −z, y), the domain box and the PLY mesh turn with them.
#[test]
fn a_z_up_run_writes_the_same_frame_turned_a_quarter_about_x() {
    let (y, z) = (scratch("up-y"), scratch("up-z"));
    let args = [
        "--set",
        "output.checkpoint_every=0",
        "--set",
        "output.mesh=true",
    ];
    run_default_scene(&y, &args);
    let mut zargs = args.to_vec();
    zargs.extend(["--set", "output.up=\"z\""]);
    run_default_scene(&z, &zargs);
    let file = "dam_break.0002.vdb";
    let (ry, ok) = vdb_check(&y.join(file), &["--sample", "50"]);
    assert!(ok, "{ry}");
    let (rz, ok) = vdb_check(&z.join(file), &["--sample", "50"]);
    assert!(ok, "{rz}");
    let f = |v: &Value| -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let turn = |v: &[f64]| vec![v[0], -v[2], v[1]];
    let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(p, q)| (p - q).abs() < 1e-9);
    for name in ["surface", "vel", "theta"] {
        let (gy, gz) = (grid_named(&ry, name), grid_named(&rz, name));
        assert_eq!(gy["active_voxels"], gz["active_voxels"], "{name}");
        assert_eq!(gz["metadata"]["up_axis"], "z");
        let o = f(&gy["index_origin_world"]);
        assert!(
            close(&f(&gz["index_origin_world"]), &turn(&o)),
            "{name}: {gz}"
        );
        for a in 0..3 {
            let (ay, az) = (f(&gy["index_axes_world"][a]), f(&gz["index_axes_world"][a]));
            assert!(close(&az, &turn(&ay)), "{name} axis {a}: {ay:?} -> {az:?}");
        }
        let (sy, sz) = (
            gy["samples"].as_array().unwrap(),
            gz["samples"].as_array().unwrap(),
        );
        assert_eq!(sy.len(), sz.len());
        for (a, b) in sy.iter().zip(sz) {
            assert_eq!(a["ijk"], b["ijk"], "{name}: the same voxels");
            if name == "vel" {
                let (va, vb) = (f(&a["value"]), f(&b["value"]));
                assert!(close(&vb, &turn(&va)), "{name}: {va:?} -> {vb:?}");
            } else {
                assert_eq!(a["value"], b["value"], "{name}");
            }
        }
    }
    // The mesh: every vertex turned, and the header says which way is up.
    let read = |d: &Path| std::fs::read(d.join("dam_break.0002.ply")).unwrap();
    let (my, mz) = (read(&y), read(&z));
    let body = |m: &[u8]| {
        let end = m.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        (
            String::from_utf8_lossy(&m[..end]).into_owned(),
            m[end..].to_vec(),
        )
    };
    let ((hy, by), (hz, bz)) = (body(&my), body(&mz));
    assert!(
        !hy.contains("comment up") && hz.contains("comment up z\n"),
        "{hz}"
    );
    assert_eq!(by.len(), bz.len());
    let fl =
        |b: &[u8], i: usize| f32::from_le_bytes(b[4 * i..4 * i + 4].try_into().unwrap()) as f64;
    for v in 0..50 {
        let at = v * 9; // x y z nx ny nz vx vy vz
        for part in 0..3 {
            let p: Vec<f64> = (0..3).map(|k| fl(&by, at + 3 * part + k)).collect();
            let q: Vec<f64> = (0..3).map(|k| fl(&bz, at + 3 * part + k)).collect();
            assert!(
                close(&q, &turn(&p)),
                "vertex {v} part {part}: {p:?} -> {q:?}"
            );
        }
    }
}
