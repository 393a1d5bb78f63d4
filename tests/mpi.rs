//! Runs over several MPI ranks (`--features mpi`, under OpenMPI's `mpirun`): the same bytes as one
//! process whatever the rank count, checkpoints that resume with another rank count, a killed
//! rank that ends the run instead of hanging it, and what cannot run distributed refused by name.
#![cfg(feature = "mpi")]

mod common;

use common::*;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// `exnb ARGS` on `ranks` ranks (1: plain, without mpirun).
fn exnb(ranks: usize, args: &[&str]) -> Command {
    let bin = env!("CARGO_BIN_EXE_exnb");
    let mut c = if ranks == 1 {
        Command::new(bin)
    } else {
        let mut c = Command::new("mpirun");
        c.args(["--oversubscribe", "-n", &ranks.to_string(), bin]);
        c
    };
    // CI runs as root, in containers where cross-memory attach may be refused.
    c.env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        .env("OMPI_MCA_btl_vader_single_copy_mechanism", "none")
        .args(args)
        .args(["--quiet", "--threads", "1"]);
    c
}

fn run_ok(ranks: usize, args: &[&str]) {
    let o = exnb(ranks, args).output().expect("mpirun starts");
    assert!(
        o.status.success(),
        "{ranks} ranks: exnb {args:?}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".vdb") || n.ends_with(".ply") || n == "checkpoint.bin")
        .collect();
    v.sort();
    v
}

/// The step records without what depends on the machine or the layout: wall-clock timings,
/// per-rank traffic and memory (ghost tiles are extra copies).
fn steps(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("stats.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            for k in ["timings_ms", "ranks", "memory_bytes"] {
                v.as_object_mut().unwrap().remove(k);
            }
            v
        })
        .collect()
}

fn assert_same(a: &Path, b: &Path, frames: usize) {
    let fa = files(a);
    // Frame 0, the initial state, and one file per frame run.
    let vdbs = fa.iter().filter(|f| f.ends_with(".vdb")).count();
    assert_eq!(vdbs, frames + 1, "{fa:?}");
    assert_eq!(fa, files(b));
    for f in &fa {
        let same = std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap();
        assert!(same, "{f}: {} and {} differ", a.display(), b.display());
    }
    let (sa, sb) = (steps(a), steps(b));
    assert!(!sa.is_empty());
    assert_eq!(sa, sb, "stats.jsonl of {} and {}", a.display(), b.display());
}

/// The last step's `ranks` record.
fn ranks_record(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("stats.jsonl")).unwrap();
    let last: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    last["ranks"].clone()
}

/// Scene, resolution, frames, extra overrides: the prescribed flows, the paper's three scenes
/// (whose projection spans the ranks), the drop at 64 (a multigrid of three levels, the coarsest
/// gathered), the Jacobi-preconditioned solve, and steps of 17 cells (back-traces three tiles
/// long: the ghost ring grows to hold them).
const CASES: [(&str, &str, &str, &str); 8] = [
    ("scenes/validation/zalesak.toml", "40", "3", ""),
    ("scenes/validation/enright.toml", "32", "3", ""),
    ("scenes/dam_break.toml", "32", "3", ""),
    ("scenes/drop_pool.toml", "32", "3", ""),
    ("scenes/obstacle_course.toml", "32", "3", ""),
    ("scenes/drop_pool.toml", "64", "2", ""),
    (
        "scenes/dam_break.toml",
        "32",
        "2",
        "pressure.solver=\"jacobi\"",
    ),
    ("scenes/validation/zalesak.toml", "40", "3", "solver.cfl=20"),
];

#[test]
fn one_two_and_three_ranks_write_the_same_bytes() {
    for (case, (scene, res, frames, set)) in CASES.into_iter().enumerate() {
        let scene = repo_path(scene);
        let scene = scene.to_str().unwrap();
        let name = Path::new(scene).file_stem().unwrap().to_string_lossy();
        let mut dirs = Vec::new();
        // The three-level multigrid also on 5 ranks: some own no coarse tile on some level.
        let counts: &[usize] = if res == "64" {
            &[1, 2, 3, 5]
        } else {
            &[1, 2, 3]
        };
        for &ranks in counts {
            let out = scratch(&format!("mpi-{name}-{case}-{ranks}"));
            let mut args = scene_args(scene, res, out.to_str().unwrap(), frames, false);
            if !set.is_empty() {
                args.extend(["--set".to_string(), set.to_string()]);
            }
            let args = args_ref(&args);
            run_ok(ranks, &args);
            let r = ranks_record(&out);
            if ranks == 1 {
                assert!(r.is_null(), "one process reports no ranks: {r}");
            } else {
                // The tiles really were shared out: every rank sent halos.
                assert_eq!(r["ranks"], ranks);
                let sent = r["bytes_sent"].as_array().unwrap();
                assert_eq!(sent.len(), ranks);
                assert!(sent.iter().all(|b| b.as_u64().unwrap() > 0), "{r}");
                assert!(r["imbalance"].as_f64().unwrap() < 1.5, "{r}");
                if set.contains("cfl") {
                    assert!(r["ring"].as_i64().unwrap() >= 3, "{r}");
                }
            }
            dirs.push(out);
        }
        let frames: usize = frames.parse().unwrap();
        for d in &dirs[1..] {
            assert_same(&dirs[0], d, frames);
        }
    }
}

fn zalesak_args(out: &str, frames: &str, resume: bool) -> Vec<String> {
    scene_args("scenes/validation/zalesak.toml", "40", out, frames, resume)
}

fn scene_args(scene: &str, res: &str, out: &str, frames: &str, resume: bool) -> Vec<String> {
    method_args(scene, "levelset", res, out, frames, resume)
}

fn method_args(
    scene: &str,
    method: &str,
    res: &str,
    out: &str,
    frames: &str,
    resume: bool,
) -> Vec<String> {
    let scene = repo_path(scene);
    let mut a: Vec<String> = [
        "run",
        scene.to_str().unwrap(),
        "--method",
        method,
        "--resolution",
        res,
        "--frames",
        frames,
        "--set",
        "output.checkpoint_every=1",
        "--out",
        out,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    if resume {
        a.push("--resume".into());
    }
    a
}

fn args_ref(a: &[String]) -> Vec<&str> {
    a.iter().map(|s| s.as_str()).collect()
}

#[test]
fn a_checkpoint_resumes_with_another_rank_count() {
    let whole = scratch("mpi-resume-whole");
    run_ok(
        1,
        &args_ref(&zalesak_args(whole.to_str().unwrap(), "5", false)),
    );
    let parts = scratch("mpi-resume-parts");
    let p = parts.to_str().unwrap();
    run_ok(2, &args_ref(&zalesak_args(p, "2", false)));
    run_ok(3, &args_ref(&zalesak_args(p, "4", true)));
    run_ok(1, &args_ref(&zalesak_args(p, "5", true)));
    assert_same(&whole, &parts, 5);

    // A dynamic scene: the pressure's warm start crosses the checkpoint too.
    let dam = |out: &Path, frames: &str, resume: bool| {
        scene_args(
            "scenes/dam_break.toml",
            "32",
            out.to_str().unwrap(),
            frames,
            resume,
        )
    };
    let whole = scratch("mpi-resume-dam-whole");
    run_ok(1, &args_ref(&dam(&whole, "4", false)));
    let parts = scratch("mpi-resume-dam-parts");
    run_ok(3, &args_ref(&dam(&parts, "2", false)));
    run_ok(2, &args_ref(&dam(&parts, "4", true)));
    assert_same(&whole, &parts, 4);
}

/// The pids of the processes of rank `rank` whose command line names `out`.
fn rank_pids(out: &str, rank: usize) -> Vec<i32> {
    let mut pids = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let cmd = std::fs::read(e.path().join("cmdline")).unwrap_or_default();
        let cmd = String::from_utf8_lossy(&cmd);
        if !cmd.contains(out) || cmd.starts_with("mpirun") {
            continue;
        }
        let env = std::fs::read(e.path().join("environ")).unwrap_or_default();
        let env = String::from_utf8_lossy(&env);
        if env
            .split('\0')
            .any(|v| v == format!("OMPI_COMM_WORLD_RANK={rank}"))
        {
            pids.push(pid);
        }
    }
    pids
}

/// A rank that stops answering (SIGSTOP: suspended, not dead, so MPI sees nothing wrong) ends
/// the run on every rank once a collective has waited `--collective-timeout` for it, with status
/// 5 and a message that says so, instead of the others spinning forever.
#[test]
fn a_stopped_rank_ends_the_run_after_the_collective_timeout() {
    let out = scratch("mpi-stopped");
    let o = out.to_str().unwrap().to_string();
    let mut args = zalesak_args(&o, "40", false);
    args.extend(["--collective-timeout".to_string(), "2".to_string()]);
    let mut child = exnb(2, &args_ref(&args))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let second = out.join("zalesak.0003.vdb"); // frame 2 (files count t = 0 as 0001)
    let start = Instant::now();
    while !second.exists() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "frame 2 never appeared"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    let pids = rank_pids(&o, 1);
    assert_eq!(pids.len(), 1, "rank 1's process: {pids:?}");
    let stop = Command::new("kill")
        .args(["-STOP", &pids[0].to_string()])
        .status();
    assert!(stop.unwrap().success());
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(60) {
            let _ = Command::new("kill")
                .args(["-KILL", &pids[0].to_string()])
                .status();
            let _ = child.kill();
            panic!("the run still waits 60 s after a rank stopped");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert_eq!(status.code(), Some(5), "{err}");
    assert!(err.contains("--collective-timeout 2 s"), "{err}");
    assert!(
        !out.join("zalesak.0040.vdb").exists(),
        "the run finished before the rank was stopped"
    );
}

#[test]
fn a_killed_rank_ends_the_run_and_resume_finishes_it() {
    let whole = scratch("mpi-kill-whole");
    let frames = "12";
    run_ok(
        1,
        &args_ref(&zalesak_args(whole.to_str().unwrap(), frames, false)),
    );

    let killed = scratch("mpi-kill");
    let k = killed.to_str().unwrap().to_string();
    let mut child = exnb(2, &args_ref(&zalesak_args(&k, frames, false)))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let second = killed.join("zalesak.0003.vdb"); // frame 2
    let start = Instant::now();
    while !second.exists() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "frame 2 never appeared"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    let pids = rank_pids(&k, 1);
    assert_eq!(pids.len(), 1, "rank 1's process: {pids:?}");
    let status = Command::new("kill")
        .args(["-KILL", &pids[0].to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    // The whole run ends, with a failure status, and does not hang.
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the run hangs after a rank died"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(!status.success(), "{err}");
    assert!(
        err.contains("signal 9") || err.contains("Killed") || err.contains("killed"),
        "the failure names the dead rank's signal: {err}"
    );
    assert!(
        !killed.join("zalesak.0012.vdb").exists(),
        "the run finished before the rank was killed"
    );
    // Continued on a different rank count, it ends where the uninterrupted run did.
    run_ok(3, &args_ref(&zalesak_args(&k, frames, true)));
    assert_same(&whole, &killed, 12);
}

/// The particle methods on the paper's three scenes: the same frames, particle files (every
/// particle's position and velocity, in order), checkpoints and statistics on 1, 2 and 3 ranks;
/// particles did cross between ranks (for every method, in some scene), and the ranks' owned
/// particles add up to the run's in every step (each particle is owned exactly once).
#[test]
fn particle_methods_write_the_same_bytes_on_one_two_and_three_ranks() {
    let methods = ["nbflip", "exnb", "flip"];
    let mut crossed = [0u64; 3];
    for scene in [
        "scenes/dam_break.toml",
        "scenes/drop_pool.toml",
        "scenes/obstacle_course.toml",
    ] {
        for (m, method) in methods.into_iter().enumerate() {
            let name = Path::new(scene).file_stem().unwrap().to_string_lossy();
            let mut dirs = Vec::new();
            for ranks in [1, 2, 3] {
                let out = scratch(&format!("mpi-p-{name}-{method}-{ranks}"));
                let mut args = method_args(scene, method, "32", out.to_str().unwrap(), "3", false);
                args.extend(["--set".into(), "output.particles=true".into()]);
                run_ok(ranks, &args_ref(&args));
                if ranks > 1 {
                    let text = std::fs::read_to_string(out.join("stats.jsonl")).unwrap();
                    for line in text.lines() {
                        let v: serde_json::Value = serde_json::from_str(line).unwrap();
                        let r = &v["ranks"];
                        let owned: u64 = r["owned_particles"]
                            .as_array()
                            .unwrap()
                            .iter()
                            .map(|n| n.as_u64().unwrap())
                            .sum();
                        let liquid = v["particles"].as_u64().unwrap()
                            - v["ballistic_particles"].as_u64().unwrap();
                        assert_eq!(owned, liquid, "{name} {method} {ranks} ranks: {line}");
                    }
                    let r = ranks_record(&out);
                    // The balance weighs particles by their measured cost, followed from step
                    // to step: no longer the starting 1, within its bounds.
                    let w = r["particle_weight"].as_f64().unwrap();
                    assert!(
                        w != 1.0 && (0.25..=8.0).contains(&w),
                        "{name} {method} {ranks} ranks: particle weight {w}"
                    );
                    let sent: u64 = r["particles_sent"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|n| n.as_u64().unwrap())
                        .sum();
                    crossed[m] += sent;
                }
                dirs.push(out);
            }
            assert!(files(&dirs[0]).iter().any(|f| f.ends_with(".ply")));
            for d in &dirs[1..] {
                assert_same(&dirs[0], d, 3);
            }
        }
    }
    for (method, sent) in methods.iter().zip(crossed) {
        assert!(sent > 0, "{method}: no particle crossed between ranks");
    }
}

/// Frames with nothing else to write (no checkpoint, mesh or particles) are assembled from the
/// leaves each rank encodes, without gathering the state: the same bytes as one process's, and
/// as the gathered state's (`output.vdb_parts = false`).
#[test]
fn frames_assembled_from_the_ranks_leaves_are_the_same_bytes() {
    for (scene, method) in [
        ("scenes/obstacle_course.toml", "levelset"),
        ("scenes/dam_break.toml", "exnb"),
    ] {
        let name = Path::new(scene).file_stem().unwrap().to_string_lossy();
        let mut dirs = Vec::new();
        for (ranks, parts) in [(1, true), (3, true), (2, false)] {
            let out = scratch(&format!("mpi-parts-{name}-{ranks}-{parts}"));
            let mut args = method_args(scene, method, "32", out.to_str().unwrap(), "3", false);
            for set in [
                "output.checkpoint_every=0".to_string(),
                format!("output.vdb_parts={parts}"),
                "output.grids=[\"surface\",\"vel\",\"theta\",\"pressure\",\"collision\"]"
                    .to_string(),
            ] {
                args.extend(["--set".to_string(), set]);
            }
            run_ok(ranks, &args_ref(&args));
            assert!(!out.join("checkpoint.bin").exists());
            let last = steps_with_timings(&out).pop().unwrap();
            let gathered = last["timings_ms"].get("gather").is_some();
            assert_eq!(
                gathered,
                ranks > 1 && !parts,
                "{name} {ranks} ranks: {last}"
            );
            dirs.push(out);
        }
        for d in &dirs[1..] {
            // Frames 0 to 3 (no checkpoint).
            let fa = files(&dirs[0]);
            assert_eq!(fa.len(), 4, "{fa:?}");
            assert_eq!(fa, files(d));
            for f in &fa {
                let same =
                    std::fs::read(dirs[0].join(f)).unwrap() == std::fs::read(d.join(f)).unwrap();
                assert!(
                    same,
                    "{f}: {} and {} differ",
                    dirs[0].display(),
                    d.display()
                );
            }
        }
    }
}

fn steps_with_timings(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("stats.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// A particle run's checkpoint (buckets, spray, θ) resumes on another rank count.
#[test]
fn a_particle_checkpoint_resumes_with_another_rank_count() {
    for method in ["nbflip", "exnb"] {
        let args = |out: &Path, frames: &str, resume: bool| {
            let o = out.to_str().unwrap();
            method_args("scenes/dam_break.toml", method, "32", o, frames, resume)
        };
        let whole = scratch(&format!("mpi-presume-{method}-whole"));
        run_ok(1, &args_ref(&args(&whole, "4", false)));
        let parts = scratch(&format!("mpi-presume-{method}-parts"));
        run_ok(3, &args_ref(&args(&parts, "2", false)));
        run_ok(2, &args_ref(&args(&parts, "4", true)));
        assert_same(&whole, &parts, 4);
    }
}

#[test]
fn what_cannot_run_distributed_is_refused_by_name() {
    let out = scratch("mpi-refused");
    let scene = repo_path("scenes/dam_break.toml");
    for (method, set, needle) in [
        (
            "levelset",
            "pressure.solver=\"mic0\"",
            "pressure.solver = \"mic0\"",
        ),
        (
            "exnb",
            "pressure.solver=\"direct\"",
            "pressure.solver = \"direct\"",
        ),
    ] {
        let o = exnb(
            2,
            &[
                "run",
                scene.to_str().unwrap(),
                "--method",
                method,
                "--set",
                set,
                "--resolution",
                "32",
                "--out",
                out.to_str().unwrap(),
            ],
        )
        .output()
        .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success());
        assert!(
            err.contains("dam_break.toml") && err.contains(needle),
            "{err}"
        );
        assert!(err.contains("without mpirun"), "{err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.join("stats.jsonl").exists(), "nothing is written");
    }
}

/// Moving obstacles over ranks: the paddle (a rotating box on keyframes) writes the same frames,
/// checkpoints and statistics on 1 and 2 ranks, its `collision` grid in every frame.
#[test]
fn moving_obstacles_write_the_same_bytes_on_one_and_two_ranks() {
    for method in ["levelset", "exnb"] {
        let mut dirs = Vec::new();
        for ranks in [1, 2] {
            let out = scratch(&format!("mpi-paddle-{method}-{ranks}"));
            let args = method_args(
                "scenes/paddle.toml",
                method,
                "32",
                out.to_str().unwrap(),
                "8",
                false,
            );
            run_ok(ranks, &args_ref(&args));
            dirs.push(out);
        }
        assert_same(&dirs[0], &dirs[1], 8);
        // The paddle moved between frames 3 and 8 (it starts at 0.1 s): its grid changed.
        let collision = |frame: u32| {
            let file = dirs[0].join(format!("paddle.{frame:04}.vdb"));
            let data = std::fs::read(&file).unwrap();
            exnb::io::vdb::read_float(&data, Some("collision"))
                .unwrap()
                .voxels
        };
        assert_ne!(
            collision(3),
            collision(8),
            "{method}: the paddle stood still"
        );
    }
}

/// Sources and drains over ranks: the faucet (a filling tap, an open drain) with the level set
/// and both particle methods writes the same frames, checkpoints and statistics on 1 and 2 ranks,
/// with liquid both added and removed.
#[test]
fn sources_and_drains_write_the_same_bytes_on_one_and_two_ranks() {
    for method in ["levelset", "exnb", "nbflip"] {
        let mut dirs = Vec::new();
        for ranks in [1, 2] {
            let out = scratch(&format!("mpi-faucet-{method}-{ranks}"));
            let args = method_args(
                "scenes/faucet.toml",
                method,
                "32",
                out.to_str().unwrap(),
                "5",
                false,
            );
            run_ok(ranks, &args_ref(&args));
            dirs.push(out);
        }
        assert_same(&dirs[0], &dirs[1], 5);
        let last = steps(&dirs[0]).pop().unwrap();
        let flows = &last["flows"];
        assert!(flows["added"].as_f64().unwrap() > 0.0, "{method}: {flows}");
        assert!(
            flows["removed"].as_f64().unwrap() > 0.0,
            "{method}: {flows}"
        );
    }
}

/// SIGUSR1 to `mpirun` (which forwards it to every rank, as it does not SIGTERM: that one it
/// answers by killing the ranks) stops the distributed run after one and the same step on every
/// rank, with exit status 4 and a checkpoint of it; resumed, the run writes the frames an
/// uninterrupted one writes.
#[test]
fn a_forwarded_signal_stops_every_rank_with_a_checkpoint() {
    let dir = scratch("mpi-signal");
    let scene = repo_path("scenes/drop_pool.toml");
    let scene = scene.to_str().unwrap();
    let whole = dir.join("whole");
    let stopped = dir.join("stopped");
    let args = |out: &Path| -> Vec<String> {
        [
            "run",
            scene,
            "--resolution",
            "40",
            "--frames",
            "30",
            "--out",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([out.display().to_string()])
        .collect()
    };
    let w = args(&whole);
    run_ok(2, &w.iter().map(|s| s.as_str()).collect::<Vec<_>>());
    let s = args(&stopped);
    let sv: Vec<&str> = s.iter().map(|s| s.as_str()).collect();
    let mut child = exnb(2, &sv)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while std::fs::read_to_string(stopped.join("stats.jsonl"))
        .map(|t| t.lines().count())
        .unwrap_or(0)
        < 10
    {
        assert!(start.elapsed() < Duration::from_secs(120), "no progress");
        assert!(child.try_wait().unwrap().is_none(), "ended too soon");
        std::thread::sleep(Duration::from_millis(5));
    }
    let sent = Command::new("kill")
        .args(["-USR1", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(4), "{err}");
    assert!(err.contains("stopped by a signal after step"), "{err}");
    assert!(!stopped.join("summary.json").exists());
    let mut r = sv.clone();
    r.push("--resume");
    run_ok(2, &r);
    let frames: Vec<String> = files(&whole)
        .into_iter()
        .filter(|f| f.ends_with(".vdb"))
        .collect();
    assert_eq!(frames.len(), 31);
    for f in &frames {
        assert!(
            std::fs::read(whole.join(f)).unwrap() == std::fs::read(stopped.join(f)).unwrap(),
            "{f} differs after the resume"
        );
    }
    assert_eq!(steps(&whole), steps(&stopped), "stats.jsonl differs");
}

/// Messages cut into small pieces (`EXNB_MPI_CHUNK_BYTES`, here 1 KiB, so every halo, particle
/// migration, frame and checkpoint part goes in several rounds) give the same bytes as one
/// process: what lets a frame's or a checkpoint's parts above MPI's 2 GiB count cross ranks.
/// A chunk that is not a size is refused by name.
#[test]
fn messages_cut_into_small_chunks_give_the_same_bytes() {
    let mut dirs = Vec::new();
    for (ranks, chunk) in [(1, None), (2, Some("1024")), (3, Some("1000"))] {
        let out = scratch(&format!("mpi-chunk-{ranks}"));
        let mut args = method_args(
            "scenes/dam_break.toml",
            "exnb",
            "32",
            out.to_str().unwrap(),
            "3",
            false,
        );
        args.extend(["--set".into(), "output.particles=true".into()]);
        let mut c = exnb(ranks, &args_ref(&args));
        if let Some(chunk) = chunk {
            c.env("EXNB_MPI_CHUNK_BYTES", chunk);
        }
        let o = c.output().expect("mpirun starts");
        assert!(
            o.status.success(),
            "{ranks} ranks, chunk {chunk:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        dirs.push(out);
    }
    for d in &dirs[1..] {
        assert_same(&dirs[0], d, 3);
    }
    let out = scratch("mpi-chunk-bad");
    let args = method_args(
        "scenes/dam_break.toml",
        "levelset",
        "32",
        out.to_str().unwrap(),
        "1",
        false,
    );
    let o = exnb(2, &args_ref(&args))
        .env("EXNB_MPI_CHUNK_BYTES", "lots")
        .output()
        .expect("mpirun starts");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("EXNB_MPI_CHUNK_BYTES=lots"),
        "{err}"
    );
}

/// With `output.rank_files`, every rank writes its own part of each frame's OpenVDB and particle
/// files and of each checkpoint, and no whole file appears; resuming on as many ranks reads each rank's own part, on another count
/// the parts joined; `exnb join` then gives the bytes of one process, frames and checkpoint. A
/// damaged part is refused by name, by the resume and by the join, instead of being read.
#[test]
fn rank_files_join_to_the_bytes_of_one_process() {
    let args = |out: &Path, frames: &str, resume: bool| {
        let o = out.to_str().unwrap();
        let mut a = method_args("scenes/dam_break.toml", "exnb", "32", o, frames, resume);
        for set in ["rank_files", "particles", "spray"] {
            a.extend(["--set".into(), format!("output.{set}=true")]);
        }
        a
    };
    let whole = scratch("mpi-rankfiles-whole");
    run_ok(1, &args_ref(&args(&whole, "4", false)));
    let parts = scratch("mpi-rankfiles-parts");
    run_ok(2, &args_ref(&args(&parts, "2", false)));
    assert!(files(&parts).is_empty(), "{:?}", files(&parts));
    run_ok(2, &args_ref(&args(&parts, "3", true)));
    run_ok(3, &args_ref(&args(&parts, "4", true)));
    let pdir = parts.join("parts");
    let part_names = |d: &Path| -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    // One set per frame and one checkpoint: the older checkpoints' parts were removed.
    let names = part_names(&pdir);
    let ckpt: Vec<&String> = names
        .iter()
        .filter(|n| n.starts_with("checkpoint."))
        .collect();
    assert_eq!(ckpt.len(), 4, "{ckpt:?}"); // the manifest and 3 ranks' parts
    let join = |out: &Path| {
        Command::new(env!("CARGO_BIN_EXE_exnb"))
            .args(["join", out.to_str().unwrap()])
            .output()
            .unwrap()
    };
    let o = join(&parts);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_same(&whole, &parts, 4);

    // A damaged checkpoint part: the resume and the join both refuse it, naming it.
    let part = pdir.join(
        names
            .iter()
            .find(|n| n.starts_with("checkpoint.") && n.ends_with(".r0001.part"))
            .unwrap(),
    );
    let mut b = std::fs::read(&part).unwrap();
    let at = b.len() / 2;
    b[at] ^= 0x40;
    std::fs::write(&part, &b).unwrap();
    std::fs::remove_file(parts.join("checkpoint.bin")).unwrap();
    let o = exnb(3, &args_ref(&args(&parts, "5", true)))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains(".r0001.part") && err.contains("checksum"),
        "{err}"
    );
    let o = join(&parts);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains(".r0001.part") && err.contains("checksum"),
        "{err}"
    );
}

/// The spray is held by tiles: on 3 ranks each ballistic particle is held by one rank (the
/// ranks' counts add up to the run's, and none holds them all), and the run writes the bytes of
/// one process, its particle and spray files and checkpoints included.
#[test]
fn the_spray_is_shared_out_by_tiles_and_writes_the_same_bytes() {
    let args = |out: &Path| {
        let o = out.to_str().unwrap();
        let mut a = method_args("scenes/obstacle_course.toml", "exnb", "40", o, "10", false);
        for set in ["output.particles=true", "output.spray=true"] {
            a.extend(["--set".to_string(), set.to_string()]);
        }
        a
    };
    let one = scratch("mpi-spray-1");
    run_ok(1, &args_ref(&args(&one)));
    let three = scratch("mpi-spray-3");
    run_ok(3, &args_ref(&args(&three)));
    assert_same(&one, &three, 10);
    let steps = steps_with_timings(&three);
    let top = steps
        .iter()
        .max_by_key(|s| s["ballistic_particles"].as_u64().unwrap())
        .unwrap();
    let total = top["ballistic_particles"].as_u64().unwrap();
    let held: Vec<u64> = top["ranks"]["owned_spray"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert!(total >= 50, "too little spray to tell: {total}");
    assert_eq!(held.iter().sum::<u64>(), total, "{held:?}");
    assert!(held.iter().all(|&h| h < total), "{held:?} of {total}");
}
