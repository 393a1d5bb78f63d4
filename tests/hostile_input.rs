//! Inputs that would abort, hang or silently give a wrong answer are refused (exit 2) or stopped
//! (exit 3) with one message naming the file, the key and what is expected; output that cannot be
//! written exits 1. One test per class of such input.

mod common;

use common::*;
use std::path::Path;

/// A small scene that runs: a box of liquid in a 16-cell unit box.
fn small() -> String {
    unit_box_scene(
        "small",
        16,
        "shape = \"box\"\nmin = [0.1, 0.1, 0.1]\nmax = [0.9, 0.5, 0.9]",
    )
}

/// `exnb run SCENE ARGS --out DIR/out --quiet`: the outcome, after checking that a refusal
/// (exit 2) wrote nothing and that every failure printed exactly one one-line message.
fn run(dir: &Path, scene: &str, args: &[&str]) -> Outcome {
    let out = dir.join("out");
    let out_s = out.display().to_string();
    let mut a = vec!["run", scene];
    a.extend_from_slice(args);
    if !args.contains(&"--out") {
        a.extend_from_slice(&["--out", &out_s]);
    }
    a.push("--quiet");
    let o = exnb_run(&a);
    if o.code == 2 {
        assert!(
            !out.exists(),
            "{args:?}: refused, yet {} was created",
            out.display()
        );
    }
    if o.code != 0 {
        let errors: Vec<&str> = o
            .stderr
            .lines()
            .filter(|l| l.starts_with("error:"))
            .collect();
        assert_eq!(errors.len(), 1, "{args:?}: one message: {}", o.stderr);
    }
    o
}

fn refused(dir: &Path, scene: &str, args: &[&str], needles: &[&str]) {
    let o = run(dir, scene, args);
    assert_eq!(o.code, 2, "{args:?}: {}", o.stderr);
    for n in needles {
        assert!(
            o.stderr.contains(n),
            "{args:?}: expected `{n}` in: {}",
            o.stderr
        );
    }
}

#[test]
fn class_2_a_state_too_large_for_the_machine_is_refused_before_allocating() {
    let d = scratch("hostile-memory");
    let s = write_file(&d, "small.toml", &small());
    // 100000 cells along the box: its initial state alone is terabytes.
    refused(
        &d,
        &s,
        &["--resolution", "100000"],
        &["small.toml", "GB", "`domain.resolution`"],
    );
    // A limit the user gives: the small scene needs some tens of MB.
    refused(&d, &s, &["--max-memory", "0.001"], &["--max-memory", "GB"]);
    let o = run(&d, &s, &["--max-memory", "1", "--frames", "1"]);
    assert_eq!(o.code, 0, "{}", o.stderr);
    std::fs::remove_dir_all(d.join("out")).unwrap();
    refused(&d, &s, &["--max-memory", "-3"], &["--max-memory"]);
}

/// Many small overlapping bodies are estimated as the tiles they cover together, not one box
/// each: 20,000 spheres in a 64-cell box were estimated at ~2.8e8 voxels (the domain has 2.6e5)
/// and a run of 100,000 refused as 127.6 GB.
#[test]
fn class_2_many_small_bodies_are_estimated_as_their_union() {
    let mut text = String::from("name = \"many\"\n[domain]\nresolution = 64\n");
    let mut seed = 12345u64;
    let mut next = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        0.1 + 0.8 * (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    for _ in 0..20_000 {
        let c = [next(), next(), next()];
        text += &format!(
            "[[liquid]]\nshape = \"sphere\"\ncenter = [{}, {}, {}]\nradius = 0.03\n",
            c[0], c[1], c[2]
        );
    }
    let scene = scene(&text, &["solver.method=nbflip"]);
    let estimate = exnb::sim::footprint::initial_footprint(&scene);
    let sim = exnb::sim::Simulation::new(scene).unwrap();
    let active = (sim.grid.topology.len() * 512) as f64;
    assert!(
        active <= estimate.voxels && estimate.voxels <= 1.2 * 64.0 * 64.0 * 64.0,
        "estimate {:.3e} voxels, the run activates {active:.3e}, the domain has 2.6e5 (and a row of tiles past its open top)",
        estimate.voxels
    );
    let particles = sim.particles.as_ref().map_or(0, |p| p.liquid_count()) as f64;
    assert!(
        estimate.particles >= particles && estimate.particles <= estimate.voxels * 8.0,
        "estimate {:.3e} particles, the run seeds {particles:.3e}",
        estimate.particles
    );
}

#[test]
fn class_3_settings_that_would_never_finish_are_refused_or_stopped() {
    let d = scratch("hostile-forever");
    let s = write_file(&d, "small.toml", &small());
    let cases: [(&str, &str); 7] = [
        ("time.fps=1e-6", "`time.fps`"),
        ("time.max_dt=1e-12", "`time.max_dt`"),
        ("solver.cfl=1e-12", "`solver.cfl`"),
        ("domain.max=[1e-9,1e-9,1e-9]", "`domain.resolution`"),
        ("physics.gravity=[0,-1e12,0]", "`physics.gravity`"),
        (
            "exnb.propagation_iterations=1000000",
            "`exnb.propagation_iterations`",
        ),
        (
            "pressure.max_iterations=100000000",
            "`pressure.max_iterations`",
        ),
    ];
    for (set, key) in cases {
        refused(&d, &s, &["--set", set], &["small.toml", key, "expected"]);
    }
    refused(
        &d,
        &s,
        &["--threads", "100000"],
        &["--threads", "expected 1 to"],
    );

    // A time step the rules allow but that would need more steps per frame than the limit: the
    // run stops with exit 3 before stepping, naming the limit and the rule that set the step.
    let o = run(
        &d,
        &s,
        &[
            "--set",
            "time.max_dt=1e-4",
            "--set",
            "time.max_steps_per_frame=100",
        ],
    );
    assert_eq!(o.code, 3, "{}", o.stderr);
    for n in [
        "frame 1",
        "`time.max_steps_per_frame` = 100",
        "`time.max_dt`",
        "334",
    ] {
        assert!(o.stderr.contains(n), "expected `{n}` in: {}", o.stderr);
    }
    assert!(
        !d.join("out/summary.json").exists(),
        "a stopped run claims it finished"
    );

    // Part-way: a falling block needs more steps per frame as it speeds up. With the limit at
    // what the first frames took, the run stops in the first frame that needs more, and the
    // frames and checkpoint before it stay as an unlimited run wrote them.
    let args = [
        "--frames",
        "8",
        "--set",
        "solver.cfl=0.5",
        "--set",
        "time.max_dt=1",
    ];
    let free = d.join("free");
    let mut a = args.to_vec();
    a.extend_from_slice(&["--out", free.to_str().unwrap()]);
    assert_eq!(run(&d, &s, &a).code, 0);
    let stats = std::fs::read_to_string(free.join("stats.jsonl")).unwrap();
    let mut per_frame = [0u32; 9];
    for l in stats.lines() {
        let v: serde_json::Value = serde_json::from_str(l).unwrap();
        per_frame[v["frame"].as_u64().unwrap() as usize] += 1;
    }
    let first_more = (2..=8)
        .find(|&f| per_frame[f] > per_frame[1..f].iter().copied().max().unwrap())
        .expect("the block speeds up");
    let limit = per_frame[1..first_more].iter().copied().max().unwrap();
    let stopped = d.join("stopped");
    let mut a = args.to_vec();
    let set = format!("time.max_steps_per_frame={limit}");
    a.extend_from_slice(&["--set", &set, "--out", stopped.to_str().unwrap()]);
    let o = run(&d, &s, &a);
    assert_eq!(o.code, 3, "limit {limit}, frame {first_more}: {}", o.stderr);
    assert!(
        o.stderr.contains(&format!("frame {first_more}")),
        "{}",
        o.stderr
    );
    // Frame f (the state at f/fps) is file f + 1 (`output.start_frame`).
    for f in 1..first_more as u32 {
        let name = format!("small.{:04}.vdb", f + 1);
        assert_eq!(
            std::fs::read(stopped.join(&name)).unwrap(),
            std::fs::read(free.join(&name)).unwrap(),
            "{name}"
        );
    }
    assert!(!stopped
        .join(format!("small.{:04}.vdb", first_more + 1))
        .exists());
    let text = std::fs::read_to_string(stopped.join("stats.jsonl")).unwrap();
    assert!(!text.contains("null") && !text.contains("NaN"), "{text}");
}

/// An OpenVDB file with a sphere level set of `voxel_size` (radius 4 voxels at the origin).
fn sphere_vdb(dir: &Path, name: &str, voxel_size: f64) -> String {
    use exnb::io::vdb::{AnyGrid, GridClass, Leaf, VdbGrid};
    let mut leaves = Vec::new();
    for t in [-8, 0] {
        for u in [-8, 0] {
            for w in [-8, 0] {
                let mut leaf = Leaf::new([t, u, w], 3.0f32);
                for n in 0..512 {
                    let c = [
                        t + (n as i32 >> 6),
                        u + ((n as i32 >> 3) & 7),
                        w + (n as i32 & 7),
                    ];
                    let r = ((c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) as f32).sqrt();
                    leaf.set_active(n, (r - 4.0).clamp(-3.0, 3.0) * voxel_size as f32);
                }
                leaves.push(leaf);
            }
        }
    }
    let grid = VdbGrid {
        name: "surface".into(),
        class: GridClass::LevelSet,
        background: 3.0 * voxel_size as f32,
        leaves,
        tiles: Vec::new(),
        voxel_size,
        translation: [0.5; 3],
        rotation: None,
        metadata: Vec::new(),
        vector_type: None,
    };
    let bytes = exnb::io::vdb::encode_file(
        &[AnyGrid::Float(grid)],
        exnb::io::vdb::Compression::Zip,
        false,
        1,
    );
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p.display().to_string()
}

#[test]
fn class_4_values_that_would_silently_give_a_wrong_answer_are_refused() {
    let d = scratch("hostile-wrong");
    let s = write_file(&d, "small.toml", &small());
    let cases: [(&str, &str); 10] = [
        ("liquid.0.velocity=[1e300,0,0]", "`liquid[0].velocity`"),
        ("liquid.0.velocity=[inf,0,0]", "`liquid[0].velocity`"),
        ("kinematic.period=1e-300", "`kinematic.period`"),
        ("kinematic.velocity=[nan,0,0]", "`kinematic.velocity`"),
        ("kinematic.center=[nan,0,0]", "`kinematic.center`"),
        ("physics.density=1e-308", "`physics.density`"),
        ("physics.density=1e300", "`physics.density`"),
        (
            "solver.volume_correction_time=1e-300",
            "`solver.volume_correction_time`",
        ),
        (
            "domain.min=[-1.7e308,-1.7e308,-1.7e308]",
            "`domain.min/domain.max`",
        ),
        (
            "domain.max=[1.7e308,1.7e308,1.7e308]",
            "`domain.min/domain.max`",
        ),
    ];
    for (set, key) in cases {
        refused(&d, &s, &["--set", set], &["small.toml", key]);
    }
    // Voxel sizes no scene can use, as liquid and as an obstacle.
    for (i, vs) in [0.0, 1e-300, 1e300, f64::INFINITY, f64::NAN]
        .into_iter()
        .enumerate()
    {
        let file = sphere_vdb(&d, &format!("vs{i}.vdb"), vs);
        for table in ["liquid", "obstacle"] {
            let text = format!(
                "name = \"v\"\n[domain]\nresolution = 16\n[[liquid]]\nshape = \"box\"\nmin = [0.1, 0.1, 0.1]\nmax = [0.9, 0.3, 0.9]\n[[{table}]]\nvdb = \"{file}\"\n"
            );
            let scene = write_file(&d, "v.toml", &text);
            refused(&d, &scene, &[], &[&format!("vs{i}.vdb"), "voxel size"]);
        }
    }
    let good = sphere_vdb(&d, "good.vdb", 0.05);
    let text = format!("name = \"v\"\n[domain]\nresolution = 16\n[[liquid]]\nvdb = \"{good}\"\n");
    let scene = write_file(&d, "g.toml", &text);
    assert_eq!(
        run(&d, &scene, &["--frames", "1"]).code,
        0,
        "a sane voxel size is read"
    );
    let _ = std::fs::remove_dir_all(d.join("out"));
    // Liquid thinner than a cell: nothing of it is resolved (refused), or part of it (a warning).
    // Cell centres at 16 cells lie at (i + ½)/16 m: 0.094, 0.156, …
    let sheet = |lo: f64, t: f64| {
        format!("name = \"t\"\n[domain]\nresolution = 16\n[[liquid]]\nshape = \"box\"\nmin = [0.1, {lo}, 0.1]\nmax = [0.9, {}, 0.9]\n", lo + t)
    };
    let scene = write_file(&d, "t.toml", &sheet(0.1, 0.01));
    refused(
        &d,
        &scene,
        &[],
        &["t.toml", "resolves to nothing", "`domain.resolution`"],
    );
    let scene = write_file(&d, "u.toml", &sheet(0.12, 0.05));
    let o = exnb_run(&[
        "run",
        &scene,
        "--frames",
        "1",
        "--out",
        d.join("u").to_str().unwrap(),
    ]);
    assert_eq!(o.code, 0, "{}", o.stderr);
    assert!(
        o.stderr.contains("warning:")
            && o.stderr.contains("`liquid[0]`")
            && o.stderr.contains("thinner than a cell"),
        "{}",
        o.stderr
    );
}

#[test]
fn class_4_a_step_that_goes_non_finite_stops_the_frame_unreported() {
    let mut sim = exnb::sim::Simulation::new(scene(&small(), &[])).unwrap();
    sim.run_frame(|_| {}).unwrap();
    // Poison the velocity of a tile inside the liquid, as an unstable step would.
    let slot = (0..sim.grid.topology.len())
        .max_by_key(|&s| sim.grid.phi.tile(s).iter().filter(|&&p| p < 0.0).count())
        .unwrap();
    for a in 0..3 {
        sim.grid.vel[a].tile_mut(slot).fill(f32::NAN);
    }
    assert_eq!(sim.non_finite_field(), Some("the velocity"));
    let mut reported = 0;
    let next = sim.steps + 1;
    let e = sim.run_frame(|_| reported += 1).unwrap_err();
    assert_eq!(reported, 0, "a non-finite step was reported");
    let msg = e.to_string();
    assert!(
        msg.contains("non-finite") && msg.contains(&format!("step {next} ")),
        "{msg}"
    );
    assert_eq!(sim.frame, 1, "the frame was not completed");
}

#[test]
fn class_5_exit_codes_and_messages_speak_the_users_terms() {
    let d = scratch("hostile-messages");
    let s = write_file(&d, "small.toml", &small());
    let file = write_file(&d, "a_file", "x");
    let under = format!("{file}/x");
    for out in [file.as_str(), under.as_str(), "/proc/exnb-out"] {
        let o = run(&d, &s, &["--frames", "1", "--out", out]);
        assert_eq!(o.code, 1, "--out {out}: {}", o.stderr);
        assert!(
            o.stderr.contains("--out") && o.stderr.contains(out),
            "{}",
            o.stderr
        );
    }
    let cases: [(&str, &[&str], &[&str]); 4] = [
        ("name = \"g\"\n[physics]\ngravity = [0, -9.8, 0, 1]\n", &["`physics.gravity`", "length"], &["--set"]),
        ("name = \"c\"\n[[liquid]]\nshape = \"sphere\"\ncenter = [inf, 0.5, 0.5]\nradius = 0.1\n", &["`liquid[0].center`"], &["radius"]),
        ("name = \"l\"\nliquid = [5]\n", &["line 2", "expected a table"], &["struct", "ShapeSpec"]),
        ("name = \"n\"\n[time]\nfps = \"fast\"\n", &["line 3", "expected a number"], &["f64"]),
    ];
    for (i, (text, has, lacks)) in cases.iter().enumerate() {
        let p = write_file(&d, &format!("m{i}.toml"), text);
        let o = run(&d, &p, &[]);
        assert_eq!(o.code, 2, "{text}: {}", o.stderr);
        for n in *has {
            assert!(
                o.stderr.contains(n),
                "{text}: expected `{n}` in {}",
                o.stderr
            );
        }
        for n in *lacks {
            assert!(
                !o.stderr.contains(n),
                "{text}: `{n}` leaked into {}",
                o.stderr
            );
        }
    }
    let mirrored = sphere_vdb(&d, "neg.vdb", -0.05);
    let text =
        format!("name = \"v\"\n[domain]\nresolution = 16\n[[liquid]]\nvdb = \"{mirrored}\"\n");
    let scene = write_file(&d, "neg.toml", &text);
    refused(&d, &scene, &[], &["neg.vdb", "mirrors"]);
}
