//! A run on a render farm: a signal ends it with a checkpoint that `--resume` continues to the
//! same bytes, a second run into the same directory is refused naming the first, a resume says
//! what it does (or exactly why it cannot), and inputs that never end are refused, not read.

mod common;

use common::*;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A ball of liquid falling into a pool at 40 cells: a few hundred milliseconds a frame.
fn ball_scene(dir: &Path) -> String {
    let text = r#"
name = "ball"
[domain]
resolution = 40
[time]
frames = 12
[[liquid]]
shape = "box"
min = [-0.1, -0.1, -0.1]
max = [1.1, 0.3, 1.1]
[[liquid]]
shape = "sphere"
center = [0.5, 0.7, 0.5]
radius = 0.15
"#;
    write_file(dir, "ball.toml", text)
}

fn exnb(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_exnb"));
    c.args(args);
    c
}

/// Waits until `out/stats.jsonl` holds at least `steps` lines.
fn wait_for_steps(child: &mut Child, out: &Path, steps: usize) {
    let start = Instant::now();
    loop {
        let n = std::fs::read_to_string(out.join("stats.jsonl"))
            .map(|t| t.lines().count())
            .unwrap_or(0);
        if n >= steps {
            return;
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before step {steps}"
        );
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no step {steps}"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill {sig}");
}

fn frame_files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".vdb"))
        .collect();
    v.sort();
    v
}

/// SIGTERM, SIGINT, SIGHUP and SIGUSR1 each stop a run after its step in progress with exit status 4 and a
/// checkpoint of that step (inside a frame); `--resume` then writes every frame and statistic an
/// uninterrupted run writes, byte for byte.
#[test]
fn a_signal_stops_the_run_with_a_checkpoint_that_resumes_to_the_same_bytes() {
    let dir = scratch("farm-signal");
    let scene = ball_scene(&dir);
    let whole = dir.join("whole");
    let w = whole.to_str().unwrap();
    let o = exnb(&["run", &scene, "--quiet", "--frames", "6", "--out", w])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let total = step_records(&whole).len();
    for (k, sig) in ["-TERM", "-INT", "-HUP", "-USR1"].iter().enumerate() {
        let out = dir.join(format!("stopped{k}"));
        let s = out.to_str().unwrap();
        let mut child = exnb(&["run", &scene, "--quiet", "--frames", "6", "--out", s])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // Into the run, and (at a step count that is not a frame's end) inside a frame.
        wait_for_steps(&mut child, &out, 3 + 4 * k);
        signal(&child, sig);
        let o = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(4), "{sig}: {err}");
        assert!(
            err.contains("stopped by a signal after step"),
            "{sig}: {err}"
        );
        assert!(err.contains("--resume"), "{sig}: {err}");
        assert!(out.join("checkpoint.bin").exists(), "{sig}: no checkpoint");
        assert!(
            !out.join("summary.json").exists(),
            "{sig}: claims it finished"
        );
        let done = step_records(&out).len();
        assert!(done < total, "{sig}: the run finished before the signal");
        let o = exnb(&["run", &scene, "--frames", "6", "--out", s, "--resume"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{sig}: {err}");
        assert!(err.contains(&format!("(step {done})")), "{sig}: {err}");
        assert_eq!(frame_files(&whole), frame_files(&out), "{sig}");
        for f in frame_files(&whole) {
            assert!(
                std::fs::read(whole.join(&f)).unwrap() == std::fs::read(out.join(&f)).unwrap(),
                "{sig}: {f} differs after the resume"
            );
        }
        assert_eq!(
            step_records(&whole),
            step_records(&out),
            "{sig}: stats.jsonl differs"
        );
    }
}

/// A second run into a directory a run is writing is refused (exit 2) naming the first, and
/// the first goes on unharmed.
#[test]
fn one_run_per_output_directory() {
    let dir = scratch("farm-lock");
    let scene = ball_scene(&dir);
    let out = dir.join("out");
    let s = out.to_str().unwrap();
    let mut first = exnb(&["run", &scene, "--quiet", "--frames", "3", "--out", s])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_steps(&mut first, &out, 1);
    for extra in [&[][..], &["--resume"][..]] {
        let mut args = vec!["run", &scene, "--quiet", "--method", "levelset", "--out", s];
        args.extend_from_slice(extra);
        let r = exnb_run(&args);
        assert_eq!(r.code, 2, "{extra:?}: {}", r.stderr);
        let holder = format!("pid {}", first.id());
        assert!(
            r.stderr.contains("another exnb run") && r.stderr.contains(&holder),
            "{extra:?}: {}",
            r.stderr
        );
    }
    assert!(first.wait().unwrap().success());
    // The lock went with its holder: the directory takes a new run.
    let r = exnb_run(&["run", &scene, "--quiet", "--frames", "1", "--out", s]);
    assert_eq!(r.code, 0, "{}", r.stderr);
}

/// A resume asked to end before its checkpoint is refused, saying so; one of other settings
/// names the first setting that differs.
#[test]
fn a_resume_says_what_it_does_or_why_it_cannot() {
    let dir = scratch("farm-resume");
    let scene = ball_scene(&dir);
    let out = dir.join("out");
    let s = out.to_str().unwrap();
    assert_eq!(
        exnb_run(&["run", &scene, "--quiet", "--frames", "3", "--out", s]).code,
        0
    );
    let r = exnb_run(&["run", &scene, "--frames", "2", "--out", s, "--resume"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("at frame 3, past the 2 frames asked for"),
        "{}",
        r.stderr
    );
    let r = exnb_run(&[
        "run",
        &scene,
        "--frames",
        "4",
        "--out",
        s,
        "--resume",
        "--set",
        "solver.cfl=3",
    ]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("`solver.cfl` was 2.0, now 3.0"),
        "{}",
        r.stderr
    );
    let r = exnb_run(&["run", &scene, "--frames", "4", "--out", s, "--resume"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(
        r.stderr.contains("at the end of frame 3 of 4"),
        "{}",
        r.stderr
    );
}

/// A FIFO or a device given as a scene or an OpenVDB input is refused at once (it would block or
/// never end); so is a scene named to write outside its directory; a sequence whose frame is a
/// symlink loop says so, and sequences are refused where they cannot apply.
#[test]
fn inputs_that_never_end_and_names_that_escape_are_refused() {
    let dir = scratch("farm-inputs");
    let fifo = dir.join("scene.fifo");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let f = fifo.to_str().unwrap();
    for input in [f, "/dev/zero"] {
        let start = Instant::now();
        let r = exnb_run(&["run", input, "--quiet"]);
        assert_eq!(r.code, 2, "{input}: {}", r.stderr);
        assert!(
            r.stderr.contains("not a regular file"),
            "{input}: {}",
            r.stderr
        );
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "{input}: it waited"
        );
        let scene = format!("name = \"v\"\n[[liquid]]\nvdb = \"{input}\"\n",);
        let p = write_file(&dir, "vdb.toml", &scene);
        let r = exnb_run(&["run", &p, "--quiet"]);
        assert_eq!(r.code, 2, "vdb {input}: {}", r.stderr);
        assert!(
            r.stderr.contains("not a regular file"),
            "vdb {input}: {}",
            r.stderr
        );
    }
    for name in ["..", ".hidden"] {
        let p = write_file(&dir, "name.toml", &format!("name = \"{name}\"\n"));
        let r = exnb_run(&["run", &p, "--quiet"]);
        assert_eq!(r.code, 2, "{name}: {}", r.stderr);
        assert!(r.stderr.contains("`name`"), "{name}: {}", r.stderr);
    }
    // A sequence frame that is a symlink loop.
    let loop_path = dir.join("char.0001.vdb");
    let _ = std::fs::remove_file(&loop_path);
    std::os::unix::fs::symlink(&loop_path, &loop_path).unwrap();
    let p = write_file(
        &dir,
        "seq.toml",
        "name = \"s\"\n[time]\nframes = 1\n[[liquid]]\nshape = \"sphere\"\ncenter = [0.5, 0.5, 0.5]\nradius = 0.2\n[[obstacle]]\nvdb = \"char.####.vdb\"\n",
    );
    let r = exnb_run(&["run", &p, "--quiet"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("cannot be read") && r.stderr.contains("char.0001.vdb"),
        "{}",
        r.stderr
    );
    // A sequence on a drain, and a first frame that overflows the frame counter.
    let p = write_file(
        &dir,
        "drain.toml",
        "name = \"d\"\n[[liquid]]\nshape = \"sphere\"\ncenter = [0.5, 0.5, 0.5]\nradius = 0.2\n[[drain]]\nvdb = \"hole.####.vdb\"\n",
    );
    let r = exnb_run(&["run", &p, "--quiet"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("sequences are for obstacles"),
        "{}",
        r.stderr
    );
    let p = write_file(
        &dir,
        "first.toml",
        "name = \"f\"\n[[liquid]]\nshape = \"sphere\"\ncenter = [0.5, 0.5, 0.5]\nradius = 0.2\n[[obstacle]]\nvdb = \"c.####.vdb\"\nfirst_frame = 4294967290\n",
    );
    let r = exnb_run(&["run", &p, "--quiet"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("`obstacle[0].first_frame`"),
        "{}",
        r.stderr
    );
}
