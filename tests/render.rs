//! `tools/render.py`: a written frame (the VDB's `surface` grid, the PLY mesh, the particles)
//! rendered by Blender shows the liquid. Skipped, with a message, where Blender is absent
//! (`tools/install-test-deps.sh` installs it).

mod common;

use common::*;
use std::io::Read;
use std::path::Path;
use std::process::Command;

/// Width, height and RGB bytes of an 8-bit RGB or RGBA PNG (the kinds Blender writes).
fn decode_png(data: &[u8]) -> (usize, usize, Vec<[u8; 3]>) {
    assert_eq!(&data[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    let (mut at, mut w, mut h, mut channels) = (8, 0, 0, 0);
    let mut idat = Vec::new();
    while at + 8 <= data.len() {
        let len = u32::from_be_bytes(data[at..at + 4].try_into().unwrap()) as usize;
        let kind = &data[at + 4..at + 8];
        let body = &data[at + 8..at + 8 + len];
        match kind {
            b"IHDR" => {
                w = u32::from_be_bytes(body[0..4].try_into().unwrap()) as usize;
                h = u32::from_be_bytes(body[4..8].try_into().unwrap()) as usize;
                assert_eq!(body[8], 8, "8-bit samples");
                channels = match body[9] {
                    2 => 3,
                    6 => 4,
                    c => panic!("colour type {c}"),
                };
                assert_eq!(body[12], 0, "not interlaced");
            }
            b"IDAT" => idat.extend_from_slice(body),
            _ => {}
        }
        at += 12 + len;
    }
    let mut raw = Vec::new();
    flate2::read::ZlibDecoder::new(&idat[..])
        .read_to_end(&mut raw)
        .unwrap();
    let stride = w * channels;
    assert_eq!(raw.len(), h * (stride + 1));
    let mut img = vec![0u8; h * stride];
    for y in 0..h {
        let filter = raw[y * (stride + 1)];
        for x in 0..stride {
            let v = raw[y * (stride + 1) + 1 + x];
            let a = if x >= channels {
                img[y * stride + x - channels]
            } else {
                0
            } as i32;
            let b = if y > 0 { img[(y - 1) * stride + x] } else { 0 } as i32;
            let c = if x >= channels && y > 0 {
                img[(y - 1) * stride + x - channels]
            } else {
                0
            } as i32;
            let pred = match filter {
                0 => 0,
                1 => a,
                2 => b,
                3 => (a + b) / 2,
                4 => {
                    let p = a + b - c;
                    let (pa, pb, pc) = ((p - a).abs(), (p - b).abs(), (p - c).abs());
                    if pa <= pb && pa <= pc {
                        a
                    } else if pb <= pc {
                        b
                    } else {
                        c
                    }
                }
                f => panic!("filter {f}"),
            };
            img[y * stride + x] = (v as i32 + pred) as u8;
        }
    }
    let pixels = img
        .chunks_exact(channels)
        .map(|p| [p[0], p[1], p[2]])
        .collect();
    (w, h, pixels)
}

fn blender_present() -> bool {
    Command::new("blender")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Runs `tools/render.py` with `args`; its exit code and standard error.
fn render(args: &[&str]) -> (i32, String) {
    let out = Command::new("python3")
        .arg(repo_path("tools/render.py"))
        .args(args)
        .output()
        .expect("python3 runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Whether the liquid's blue dominates a pixel.
fn blue(p: &[u8; 3]) -> bool {
    p[2] as i32 > p[0] as i32 + 40 && p[2] as i32 > p[1] as i32 + 15
}

/// The share of pixels the liquid's blue dominates.
fn liquid_share(png: &Path) -> f64 {
    let (w, h, px) = decode_png(&std::fs::read(png).unwrap());
    assert_eq!((w, h), (96, 54));
    px.iter().filter(|p| blue(p)).count() as f64 / px.len() as f64
}

/// Renders `frame` to `png` at `size` with 4 samples, asserting that render.py succeeded.
fn render_ok(frame: &Path, png: &Path, size: &str) {
    let (f, p) = (frame.display().to_string(), png.display().to_string());
    let (code, err) = render(&[&f, "-o", &p, "--size", size, "--samples", "4"]);
    assert_eq!(code, 0, "{f}: {err}");
}

#[test]
fn a_written_frame_renders_to_a_picture_of_the_liquid() {
    if !blender_present() {
        eprintln!(
            "skipped: Blender is not installed (tools/install-test-deps.sh installs Debian's \
             `blender` package)"
        );
        return;
    }
    let dir = scratch("render");
    let d = dir.display().to_string();
    let out = exnb_run(&[
        "run",
        "--frames",
        "2",
        "--resolution",
        "32",
        "--quiet",
        "--set",
        "output.mesh=true",
        "--set",
        "output.particles=true",
        "--set",
        "output.grids=[\"surface\",\"collision\"]",
        "--out",
        &d,
    ]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let mut shares = Vec::new();
    for f in [
        "dam_break.0002.vdb",
        "dam_break.0002.ply",
        "dam_break.0002.particles.ply",
    ] {
        let png = dir.join(format!("{f}.png"));
        render_ok(&dir.join(f), &png, "96x54");
        let share = liquid_share(&png);
        // The dam break's liquid fills a good part of the frame, but not all of it: a blank or
        // uniform picture fails both ways.
        assert!(
            (0.03..0.8).contains(&share),
            "{f}: liquid in {share:.3} of the picture"
        );
        shares.push(share);
    }
    eprintln!("liquid share of the picture (vdb, mesh, particles): {shares:.3?}");
    // The VDB's surface and exnb's own mesh are the same liquid from the same camera.
    assert!((shares[0] - shares[1]).abs() < 0.05, "{shares:?}");

    // Bad input: a message naming the file, no picture.
    let bogus = write_file(&dir, "bogus.vdb", "not a volume");
    let png = dir.join("bogus.png");
    let (code, err) = render(&[&bogus, "-o", &png.display().to_string()]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("bogus.vdb") && err.contains("not an OpenVDB file"),
        "{err}"
    );
    assert!(!png.exists());

    // An output that cannot be made: a message naming it and the fix, not Blender's traceback.
    let frame = dir.join("dam_break.0002.vdb").display().to_string();
    let nowhere = dir.join("missing").join("f.png").display().to_string();
    let (code, err) = render(&[&frame, "-o", &nowhere]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("missing") && err.contains("create it first") && !err.contains("Traceback"),
        "{err}"
    );
}

/// `tools/render.py` draws the obstacles of the frame it renders: beside a PLY frame of a moving
/// obstacle it takes that frame's `collision` (the paddle's pose then), and only for static
/// obstacles (written once) the first frame's. Before, it always took the first frames, and
/// the paddle hung in its first pose in every PLY render.
#[test]
fn a_ply_frame_takes_the_obstacles_of_its_own_frame() {
    let pick = |frame: &Path| -> String {
        let code = format!(
            "import sys; sys.path.insert(0, {tools:?}); import render; \
             print(render.sibling_collision({frame:?}))",
            tools = repo_path("tools").display().to_string(),
            frame = frame.display().to_string(),
        );
        let out = Command::new("python3")
            .args(["-c", &code])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).trim().to_string()
    };
    for (scene, own) in [("paddle", true), ("dam_break", false)] {
        let dir = scratch(&format!("render-collision-{scene}"));
        let d = dir.display().to_string();
        let file = repo_path(&format!("scenes/{scene}.toml"))
            .display()
            .to_string();
        let out = exnb_run(&[
            "run",
            &file,
            "--frames",
            "3",
            "--resolution",
            "24",
            "--quiet",
            "--set",
            "output.mesh=true",
            "--set",
            "output.grids=[\"surface\",\"collision\"]",
            "--out",
            &d,
        ]);
        assert_eq!(out.code, 0, "{}", out.stderr);
        let want = if own { "0003" } else { "0001" };
        assert_eq!(
            pick(&dir.join(format!("{scene}.0003.ply"))),
            dir.join(format!("{scene}.{want}.vdb"))
                .display()
                .to_string(),
            "{scene}"
        );
    }
}

/// Pixels with any tint of the liquid's blue (its blurred edges included).
fn tinted(png: &Path) -> usize {
    let (_, _, px) = decode_png(&std::fs::read(png).unwrap());
    px.iter().filter(|p| p[2] as i32 > p[0] as i32 + 15).count()
}

/// `--motion-blur` smears a mesh frame by its vertices' velocity: a ball thrown at 12 m/s,
/// rendered at its first frame (30 fps, half a frame's shutter: 0.2 m of travel), covers
/// measurably more of the picture blurred than still (measured: 440 -> 533 pixels at 160x90).
#[test]
fn motion_blur_smears_a_fast_mesh_by_its_velocity() {
    if !blender_present() {
        eprintln!("skipped: Blender is not installed (tools/install-test-deps.sh installs it)");
        return;
    }
    let dir = scratch("render-blur");
    let scene = write_file(
        &dir,
        "thrown.toml",
        r#"
        name = "thrown"
        [domain]
        max = [1.0, 1.0, 1.0]
        resolution = 24
        [solver]
        method = "levelset"
        [output]
        mesh = true
        [[liquid]]
        shape = "sphere"
        center = [0.5, 0.5, 0.5]
        radius = 0.2
        velocity = [12.0, 0.0, 0.0]
        "#,
    );
    let out = dir.join("out");
    let o = out.display().to_string();
    let r = exnb_run(&["run", &scene, "--frames", "1", "--quiet", "--out", &o]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let frame = out.join("thrown.0001.ply").display().to_string();
    let (still, blurred) = (dir.join("still.png"), dir.join("blurred.png"));
    for (png, extra) in [(&still, None), (&blurred, Some("--motion-blur"))] {
        let p = png.display().to_string();
        let mut args = vec![
            frame.as_str(),
            "-o",
            &p,
            "--size",
            "160x90",
            "--samples",
            "4",
        ];
        args.extend(extra);
        let (code, err) = render(&args);
        assert_eq!(code, 0, "{err}");
    }
    let (a, b) = (tinted(&still), tinted(&blurred));
    eprintln!("liquid-tinted pixels: still {a}, blurred {b}");
    assert!(
        a > 100 && b as f64 > 1.1 * a as f64,
        "still {a}, blurred {b}"
    );
}

/// A particle file with its ballistic particles (spray) flagged renders them apart from the
/// liquid: half the particles flagged take the spray's white, so the liquid's blue covers about
/// half as much as when none is flagged.
#[test]
fn spray_renders_apart_from_the_liquid() {
    if !blender_present() {
        eprintln!("skipped: Blender is not installed (tools/install-test-deps.sh installs it)");
        return;
    }
    let dir = scratch("render-spray");
    // Two blobs of 1500 particles each (x < 0.5 and x > 0.5), the right one flagged or not.
    let ply = |flag_right: bool| -> Vec<u8> {
        let n = 3000;
        let mut out = format!(
            "ply\nformat binary_little_endian 1.0\ncomment domain 0 0 0 1 1 1\nelement vertex \
             {n}\nproperty float x\nproperty float y\nproperty float z\nproperty float vx\n\
             property float vy\nproperty float vz\nproperty float radius\nproperty uchar \
             ballistic\nend_header\n"
        )
        .into_bytes();
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        for i in 0..n {
            let right = i % 2 == 1;
            let c = if right { 0.7 } else { 0.3 };
            let p = [
                c + 0.15 * (next() - 0.5),
                0.5 + 0.15 * (next() - 0.5),
                0.5 + 0.15 * (next() - 0.5),
            ];
            for v in p.iter().chain(&[0.0, 0.0, 0.0, 0.012]) {
                out.extend_from_slice(&v.to_le_bytes());
            }
            out.push((right && flag_right) as u8);
        }
        out
    };
    let mut blues = Vec::new();
    for flag in [false, true] {
        let file = dir.join(format!("blobs{}.0001.particles.ply", flag as u8));
        std::fs::write(&file, ply(flag)).unwrap();
        let png = dir.join(format!("blobs{}.png", flag as u8));
        render_ok(&file, &png, "160x90");
        let (_, _, px) = decode_png(&std::fs::read(&png).unwrap());
        blues.push(px.iter().filter(|p| blue(p)).count());
    }
    eprintln!(
        "blue pixels: none flagged {}, half flagged {}",
        blues[0], blues[1]
    );
    assert!(blues[0] > 100, "{blues:?}");
    let share = blues[1] as f64 / blues[0] as f64;
    assert!((0.25..0.75).contains(&share), "{blues:?}");
}

/// A run written z up (`output.up = "z"`) renders as the y-up run does: render.py turns what it
/// loads by the files' own `up_axis` (the VDB's metadata, the PLY's `comment up z`).
#[test]
fn a_z_up_frame_renders_as_the_y_up_one() {
    if !blender_present() {
        eprintln!("skipped: Blender is not installed (tools/install-test-deps.sh installs it)");
        return;
    }
    let dir = scratch("render-up");
    let mut shares = Vec::new();
    for up in ["y", "z"] {
        let out = dir.join(up);
        let set = format!("output.up=\"{up}\"");
        run_default_scene(&out, &["--set", &set, "--set", "output.mesh=true"]);
        for file in ["dam_break.0002.vdb", "dam_break.0002.ply"] {
            let png = dir.join(format!("{up}-{file}.png"));
            render_ok(&out.join(file), &png, "96x54");
            shares.push(liquid_share(&png));
        }
    }
    eprintln!("liquid shares y (vdb, ply), z (vdb, ply): {shares:?}");
    for k in 0..2 {
        assert!(shares[k] > 0.05, "{shares:?}");
        assert!((shares[k] - shares[k + 2]).abs() < 0.01, "{shares:?}");
    }
}

/// The liquid's pixels (blue dominant) of a picture, and their centroid (pixels).
fn liquid_mask(png: &Path) -> (Vec<bool>, [f64; 2]) {
    let (w, _, px) = decode_png(&std::fs::read(png).unwrap());
    let mask: Vec<bool> = px
        .iter()
        .map(|p| p[2] as i32 > p[0] as i32 + 40 && p[2] as i32 > p[1] as i32 + 10)
        .collect();
    let (mut sum, mut n) = ([0.0f64; 2], 0.0);
    for (i, _) in mask.iter().enumerate().filter(|(_, &m)| m) {
        sum[0] += (i % w) as f64;
        sum[1] += (i / w) as f64;
        n += 1.0;
    }
    (mask, [sum[0] / n, sum[1] / n])
}

/// A VDB frame renders where its mesh does: Blender 3.4's Volume to Mesh draws the surface half a
/// voxel along each index axis off OpenVDB's own mesher, and render.py moves it back. A ball of
/// radius 8 cells (32 a metre, level set, unsmoothed) rendered from its VDB and from its PLY at
/// 480x270: the liquid's pixels overlap (IoU) at least 0.97 and their centroids lie within half
/// a pixel (measured at 640x360: IoU 0.990 and 0.1 px; without the move 0.937 and 1.6 px).
#[test]
fn a_vdb_frame_renders_where_its_mesh_does() {
    if !blender_present() {
        eprintln!("skipped: Blender is not installed (tools/install-test-deps.sh installs it)");
        return;
    }
    let dir = scratch("render-vdb-ply");
    let scene = dir.join("ball.toml");
    std::fs::write(
        &scene,
        "name = \"ball\"\n[domain]\nresolution = 32\n[solver]\nmethod = \"levelset\"\n\
         [output]\nmesh = true\nsmooth = 0\n[[liquid]]\nshape = \"sphere\"\n\
         center = [0.5, 0.5, 0.5]\nradius = 0.25\n",
    )
    .unwrap();
    let out = dir.join("out");
    let run = exnb_run(&[
        "run",
        &scene.display().to_string(),
        "--frames",
        "0",
        "--quiet",
        "--out",
        &out.display().to_string(),
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let mut masks = Vec::new();
    for file in ["ball.0001.vdb", "ball.0001.ply"] {
        let png = dir.join(format!("{file}.png"));
        render_ok(&out.join(file), &png, "480x270");
        masks.push(liquid_mask(&png));
    }
    let ((a, ca), (b, cb)) = (&masks[0], &masks[1]);
    let both = a.iter().zip(b).filter(|(x, y)| **x && **y).count() as f64;
    let either = a.iter().zip(b).filter(|(x, y)| **x || **y).count() as f64;
    let shift = [ca[0] - cb[0], ca[1] - cb[1]];
    eprintln!(
        "vdb against ply: IoU {:.3}, centroid shift {shift:?} px",
        both / either
    );
    assert!(either > 2000.0, "the ball covers only {either} pixels");
    assert!(both / either >= 0.97, "IoU {:.3}", both / either);
    assert!(
        shift[0].abs() < 0.5 && shift[1].abs() < 0.5,
        "centroids {shift:?} px apart"
    );
}
