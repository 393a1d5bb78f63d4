//! `--resume`: a run killed after a frame continues from its checkpoint and writes the same bytes
//! as an uninterrupted run; damaged or foreign checkpoints are refused.

mod common;

use common::*;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const ARGS: [&str; 8] = [
    "--resolution",
    "48",
    "--quiet",
    "--set",
    "output.particles=true",
    "--set",
    "solver.method=exnb",
    "--threads=2",
];

fn exnb(out: &Path, frames: u32, resume: bool) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_exnb"));
    c.arg("run")
        .args(ARGS)
        .arg("--frames")
        .arg(frames.to_string())
        .arg("--out")
        .arg(out);
    if resume {
        c.arg("--resume");
    }
    c
}

fn frame_files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".vdb") || n.ends_with(".ply"))
        .collect();
    v.sort();
    v
}

fn assert_same_run(a: &Path, b: &Path) {
    // Frames 0 to 6, each a VDB and a particle file.
    let files = frame_files(a);
    assert_eq!(files.len(), 14, "{files:?}");
    assert_eq!(files, frame_files(b));
    for f in &files {
        assert!(
            std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(),
            "{f} differs"
        );
    }
    let (sa, sb) = (step_records(a), step_records(b));
    assert_eq!(
        sa.len(),
        sb.len(),
        "stats.jsonl: {} vs {} steps",
        sa.len(),
        sb.len()
    );
    if let Some(i) = (0..sa.len()).find(|&i| sa[i] != sb[i]) {
        panic!(
            "stats.jsonl differs at step {}:\n{}\n{}",
            i + 1,
            sa[i],
            sb[i]
        );
    }
}

#[test]
fn a_resumed_run_matches_an_uninterrupted_one() {
    let whole = scratch("resume-whole");
    assert!(exnb(&whole, 6, false).status().unwrap().success());

    // Stopped cleanly after frame 3, then continued.
    let parts = scratch("resume-parts");
    assert!(exnb(&parts, 3, false).status().unwrap().success());
    assert!(exnb(&parts, 6, true).status().unwrap().success());
    assert_same_run(&whole, &parts);

    // Killed during frame 4 (after frame 3's files), then continued.
    let killed = scratch("resume-killed");
    let mut child = exnb(&killed, 6, false)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let third = killed.join("dam_break.0004.vdb"); // frame 3 (files count t = 0 as 0001)
    let start = Instant::now();
    while !third.exists() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "frame 3 never appeared"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        !killed.join("dam_break.0006.vdb").exists(),
        "the run finished before it was killed"
    );
    assert!(exnb(&killed, 6, true).status().unwrap().success());
    assert_same_run(&whole, &killed);
}

#[test]
fn damaged_or_foreign_checkpoints_are_refused() {
    let dir = scratch("resume-bad");
    assert!(exnb(&dir, 2, false).status().unwrap().success());
    let ckpt = dir.join("checkpoint.bin");
    let good = std::fs::read(&ckpt).unwrap();
    let refuse = |cmd: &mut Command, needle: &str| {
        let o = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(
            err.contains("checkpoint.bin") && err.contains(needle),
            "{err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    };
    std::fs::write(&ckpt, &good[..good.len() / 2]).unwrap();
    refuse(&mut exnb(&dir, 4, true), "truncated");
    let mut bent = good.clone();
    let n = bent.len();
    bent[n - 10] ^= 0x40;
    std::fs::write(&ckpt, &bent).unwrap();
    refuse(&mut exnb(&dir, 4, true), "checksum");
    std::fs::write(&ckpt, b"not a checkpoint at all").unwrap();
    refuse(&mut exnb(&dir, 4, true), "not an exnb checkpoint");
    std::fs::write(&ckpt, &good).unwrap();
    let mut other = exnb(&dir, 4, true);
    other.args(["--set", "solver.cfl=3"]);
    refuse(&mut other, "another scene");
    std::fs::remove_file(&ckpt).unwrap();
    refuse(&mut exnb(&dir, 4, true), "nothing to resume");
}

#[test]
fn resume_compares_settings_cleans_up_and_checks_the_state() {
    let dir = scratch("resume-class6");
    // A ball of liquid at 16 cells, with the method left to its default.
    let ball = unit_box_scene(
        "ball",
        16,
        "shape = \"sphere\"\ncenter = [0.5, 0.4, 0.5]\nradius = 0.25",
    );
    let scene = write_file(&dir, "ball.toml", &ball);
    let out = dir.join("out");
    let out_s = out.display().to_string();
    let run = |frames: &str, extra: &[&str]| {
        let mut a = vec![
            "run",
            scene.as_str(),
            "--frames",
            frames,
            "--out",
            out_s.as_str(),
        ];
        a.extend_from_slice(extra);
        exnb_run(&a)
    };
    assert_eq!(run("2", &["--quiet"]).code, 0);
    // The default method, spelt out, is the same scene.
    let stale = out.join(".ball.0003.vdb.exnb-999999999.tmp");
    std::fs::write(&stale, b"half a frame").unwrap();
    // A file of another program's that only looks like a temporary stays.
    let foreign = out.join(".notes.txt.999999999.tmp");
    std::fs::write(&foreign, b"not exnb's").unwrap();
    let o = run("3", &["--resume", "--method", "exnb"]);
    assert_eq!(o.code, 0, "{}", o.stderr);
    assert!(
        !stale.exists(),
        "a killed run's temporary file was left behind"
    );
    assert!(
        o.stderr.contains("removed 1 temporary file"),
        "{}",
        o.stderr
    );
    assert!(foreign.exists(), "a file exnb did not write was removed");
    // Going past a finished run's last frame is allowed, and said.
    let o = run("4", &["--resume"]);
    assert_eq!(o.code, 0, "{}", o.stderr);
    assert!(o.stderr.contains("extends"), "{}", o.stderr);

    let ckpt = out.join("checkpoint.bin");
    let good = std::fs::read(&ckpt).unwrap();
    let refused = |bytes: &[u8], needle: &str| {
        std::fs::write(&ckpt, bytes).unwrap();
        let o = run("5", &["--resume", "--quiet"]);
        assert_eq!(o.code, 2, "{needle}: {}", o.stderr);
        assert!(
            o.stderr.contains("checkpoint.bin") && o.stderr.contains(needle),
            "{}",
            o.stderr
        );
    };
    let mut junk = good.clone();
    junk.extend_from_slice(b"appended junk");
    refused(&junk, "appended");
    // A state that passes its checksum but cannot be right: a NaN or negative time.
    for time in [f64::NAN, -1.0, 1e300] {
        let mut payload = exnb::sim::checkpoint::payload(&good).unwrap().to_vec();
        payload[..8].copy_from_slice(&time.to_le_bytes());
        let mut bent = good[..32].to_vec();
        bent[28..32].copy_from_slice(&crc32fast::hash(&payload).to_le_bytes());
        bent.extend_from_slice(&payload);
        refused(&bent, "does not belong to its frame");
    }
    std::fs::write(&ckpt, &good).unwrap();
    assert_eq!(run("5", &["--resume", "--quiet"]).code, 0);
}
