//! Level sets read from OpenVDB files (written by the real OpenVDB, and by exnb) as initial liquid
//! and as obstacles; unreadable files are refused with a message naming the file.

mod common;

use common::*;
use exnb::grid::tile_origin;
use exnb::output;
use exnb::sim::Simulation;

fn reference(name: &str) -> String {
    repo_path(&format!("tests/data/openvdb-reference/{name}"))
        .display()
        .to_string()
}

/// The initial volume of OpenVDB's unit sphere read from reference file `name` as liquid, over
/// the exact 4π/3.
fn sphere_volume_ratio(name: &str) -> f64 {
    let toml = format!(
        r#"
        name = "vdb_liquid"
        [domain]
        min = [-1.5, -1.5, -1.5]
        max = [1.5, 1.5, 1.5]
        resolution = 30
        [solver]
        method = "levelset"
        [[liquid]]
        vdb = "{}"
        "#,
        reference(name)
    );
    let sim = Simulation::new(scene(&toml, &[])).unwrap();
    sim.initial_volume / (4.0 / 3.0 * std::f64::consts::PI)
}

#[test]
fn an_openvdb_sphere_becomes_liquid_with_its_volume() {
    // sphere_ls.vdb: radius 1 at the origin, voxel 0.1, written by OpenVDB (blosc); and the same
    // sphere saved as half floats.
    for name in ["sphere_ls.vdb", "sphere_ls_half.vdb"] {
        let r = sphere_volume_ratio(name);
        assert!((r - 1.0).abs() < 0.03, "{name}: volume ratio {r}");
    }
}

#[test]
fn a_block_dropped_on_an_openvdb_sphere_flows_around_it() {
    let toml = format!(
        r#"
        name = "vdb_collider"
        [domain]
        min = [-2.0, -2.0, -2.0]
        max = [2.0, 2.0, 2.0]
        resolution = 48
        [solver]
        method = "levelset"
        [[liquid]]
        shape = "box"
        min = [-0.7, 1.15, -0.7]
        max = [0.7, 1.8, 0.7]
        [[obstacle]]
        vdb = "{}"
        grid = "surface"
        "#,
        reference("sphere_ls_zip.vdb")
    );
    let mut sim = Simulation::new(scene(&toml, &[])).unwrap();
    assert!(sim.grid.solid.is_some(), "the collider made no solid field");
    let h = sim.domain.h();
    let v0 = sim.initial_volume;
    let mut lowest = f64::INFINITY;
    while lowest >= -0.3 && sim.frame < 50 {
        sim.run_frame(|_| {}).unwrap();
        // No liquid inside the sphere (one cell in from its surface), wherever the liquid is.
        let g = &sim.grid;
        for s in 0..g.topology.len() {
            let o = tile_origin(g.topology.coord(s));
            for n in g.topology.active_mask(s).iter_ones() {
                if g.phi.tile(s)[n] >= 0.0 {
                    continue;
                }
                let x = sim
                    .domain
                    .transform
                    .voxel_center(exnb::grid::voxel_coord(o, n));
                let r = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
                assert!(
                    r > 1.0 - 1.5 * h,
                    "liquid at radius {r} inside the collider at t = {}",
                    sim.time
                );
                lowest = lowest.min(x[1]);
            }
        }
    }
    // It went around: liquid below the sphere's equator, within 50 frames.
    assert!(lowest < -0.3, "lowest liquid at y = {lowest}");
    // The liquid is still there, not swallowed by the collider. The film over the sphere is thin
    // and the level set thins it further: measured 30-37 % lost by the time the liquid passes
    // below the equator (frame 23 at 48 cells). Later it spreads into a sheet a cell thick over
    // the floor, which no method conserves (issue #25), so the volume is checked here.
    let v = sim.liquid_volume() / v0;
    assert!(
        v > 0.5 && v < 1.1,
        "volume ratio {v} at frame {}",
        sim.frame
    );
}

#[test]
fn exnb_surfaces_read_back_as_liquid_in_every_output_format() {
    let ball = r#"
        name = "ball"
        [domain]
        max = [1.0, 1.0, 1.0]
        resolution = 32
        [solver]
        method = "levelset"
        [[liquid]]
        shape = "sphere"
        center = [0.4, 0.5, 0.55]
        radius = 0.2
    "#;
    for (compression, half) in [
        ("zip", false),
        ("zip", true),
        ("none", false),
        ("none", true),
    ] {
        let set = [
            format!("output.compression=\"{compression}\""),
            format!("output.half={half}"),
        ];
        let set: Vec<&str> = set.iter().map(String::as_str).collect();
        let mut sim = Simulation::new(scene(ball, &set)).unwrap();
        sim.frame = 1;
        let dir = scratch(&format!("vdb-roundtrip-{compression}-{half}"));
        output::write_frame(&sim, &dir).unwrap();
        let file = output::frame_path(&dir, "ball", output::file_number(&sim));
        let again = format!(
            "name = \"again\"\n[domain]\nmax = [1.0, 1.0, 1.0]\nresolution = 32\n[solver]\nmethod = \"levelset\"\n[[liquid]]\nvdb = \"{}\"\n",
            file.display()
        );
        let sim2 = Simulation::new(scene(&again, &[])).unwrap();
        let ratio = sim2.initial_volume / sim.initial_volume;
        assert!(
            (ratio - 1.0).abs() < 0.005,
            "{compression}, half {half}: volume ratio {ratio}"
        );
    }
}

#[test]
fn every_openvdb_encoding_of_a_sphere_reads_the_same_voxels() {
    // blosc (OpenVDB's default), zip and half floats of one sphere: the same active voxels, the
    // same values (half: within half precision), and the same as vdb-rs reads from the blosc file.
    let read = |name: &str| {
        let data = std::fs::read(reference(name)).unwrap();
        exnb::io::vdb::read_float(&data, Some("surface")).unwrap_or_else(|e| panic!("{name}: {e}"))
    };
    let blosc = read("sphere_ls.vdb");
    assert_eq!(
        blosc.voxels.len(),
        7674,
        "OpenVDB's sphere has 7674 active voxels"
    );
    assert!((blosc.voxel_size - 0.1).abs() < 1e-7 && (blosc.background - 0.3).abs() < 1e-6);
    for (name, tolerance) in [
        ("sphere_ls_zip.vdb", 0.0),
        ("sphere_ls_half.vdb", 2e-4),
        ("multi.vdb", 0.0),
    ] {
        let other = read(name);
        assert_eq!(other.voxels.len(), blosc.voxels.len(), "{name}");
        for (a, b) in blosc.voxels.iter().zip(&other.voxels) {
            assert_eq!(a.0, b.0, "{name}");
            assert!((a.1 - b.1).abs() <= tolerance, "{name}: {:?} {:?}", a, b);
        }
    }
    assert!(read("sphere_ls_half.vdb").half && !blosc.half);
    let file = std::fs::File::open(reference("sphere_ls.vdb")).unwrap();
    let mut r = vdb_rs::VdbReader::new(std::io::BufReader::new(file)).unwrap();
    let g = r.read_grid::<f32>("surface").unwrap();
    let mut theirs: Vec<([i32; 3], f32)> = g
        .iter()
        .map(|(p, v, _)| ([p.x as i32, p.y as i32, p.z as i32], v))
        .collect();
    let mut ours = blosc.voxels.clone();
    theirs.sort_by_key(|v| v.0);
    ours.sort_by_key(|v| v.0);
    assert_eq!(ours, theirs, "exnb and vdb-rs read different voxels");
}

/// `exnb run` on a scene whose liquid is `file`: (status, stderr).
fn run_with_vdb(dir: &std::path::Path, file: &str, grid: Option<&str>) -> (i32, String) {
    let grid = grid
        .map(|g| format!("grid = \"{g}\"\n"))
        .unwrap_or_default();
    let text =
        format!("name = \"s\"\n[domain]\nresolution = 16\n[[liquid]]\nvdb = \"{file}\"\n{grid}");
    let scene = write_file(dir, "s.toml", &text);
    let out = dir.join("out");
    let o = exnb_run(&[
        "run",
        &scene,
        "--frames",
        "1",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    (o.code, o.stderr)
}

#[test]
fn unreadable_vdb_files_are_refused_by_name() {
    let dir = scratch("vdb-bad");
    let good = std::fs::read(reference("sphere_ls.vdb")).unwrap();
    let cases: Vec<(&str, Vec<u8>, Option<&str>, &str)> = vec![
        (
            "truncated.vdb",
            good[..good.len() / 3].to_vec(),
            None,
            "truncated",
        ),
        (
            "garbage.vdb",
            (0..5000u32).map(|i| (i * 7919 % 251) as u8).collect(),
            None,
            "not an OpenVDB file",
        ),
        ("empty.vdb", Vec::new(), None, "truncated"),
        (
            "sphere.vdb",
            good.clone(),
            Some("nope"),
            "no float grid named `nope`",
        ),
    ];
    for (name, bytes, grid, needle) in cases {
        let path = dir.join(name);
        std::fs::write(&path, &bytes).unwrap();
        let (code, err) = run_with_vdb(&dir, &path.display().to_string(), grid);
        assert_eq!(code, 2, "{name}: {err}");
        assert!(err.contains(name) && err.contains(needle), "{name}: {err}");
        assert!(
            err.contains("liquid[0].vdb"),
            "{name}: the key is named: {err}"
        );
    }
    let (code, err) = run_with_vdb(&dir, "/nonexistent/x.vdb", None);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("/nonexistent/x.vdb"), "{err}");
    // Damaged inside the leaf data: refused or read, never a crash.
    let mut bent = good.clone();
    let mid = bent.len() / 2;
    for b in &mut bent[mid..mid + 300] {
        *b = 0xA5;
    }
    let path = dir.join("bent.vdb");
    std::fs::write(&path, &bent).unwrap();
    let (code, err) = run_with_vdb(&dir, &path.display().to_string(), None);
    assert!(
        code == 0 || (code == 2 && err.contains("bent.vdb")),
        "code {code}: {err}"
    );
}
