//! Moving obstacles: a plunged box displaces its swept volume, a sealed moving container carries
//! its liquid at rest, a thin moving wall holds liquid back, a VDB sequence moves as its
//! keyframes do, and bad keyframes or sequences are refused by name.

mod common;

use common::*;
use exnb::grid::voxel_offset;
use exnb::sim::Simulation;

/// φ at voxel `c` (the band's value off the active tiles).
fn phi_at(sim: &Simulation, c: [i32; 3]) -> f32 {
    let g = &sim.grid;
    match g.topology.slot([c[0] >> 3, c[1] >> 3, c[2] >> 3]) {
        Some(s) => g.phi.tile(s)[voxel_offset(c)],
        None => g.band,
    }
}

/// The height of the highest liquid surface in column (i, k), from φ's zero crossing.
fn column_level(sim: &Simulation, i: i32, k: i32) -> f64 {
    let h = sim.domain.h();
    let n = sim.domain.cells[1];
    let oy = sim.domain.transform.origin[1];
    for j in (0..n - 1).rev() {
        let (a, b) = (phi_at(sim, [i, j, k]), phi_at(sim, [i, j + 1, k]));
        if a < 0.0 && b >= 0.0 {
            let frac = (a / (a - b)) as f64;
            return oy + (j as f64 + 0.5 + frac) * h;
        }
    }
    oy
}

/// A 0.5 m closed tank at 32 cells with a 0.2 m pool and a 0.2 m box that plunges 0.2 m from
/// 0.1 s to 0.4 s, from 0.1 m above the water to 0.1 m below it.
const PLUNGE: &str = r#"
    name = "plunge"
    [domain]
    max = [0.5, 0.5, 0.5]
    resolution = 32
    [[liquid]]
    shape = "box"
    min = [-0.1, -0.1, -0.1]
    max = [0.6, 0.2, 0.6]
    [[obstacle]]
    shape = "box"
    min = [0.15, 0.3, 0.15]
    max = [0.35, 0.45, 0.35]
    [[obstacle.key]]
    time = 0.1
    [[obstacle.key]]
    time = 0.4
    translate = [0.0, -0.2, 0.0]
"#;

/// The mean liquid level over the columns whose centres lie outside the plunging box's
/// footprint.
fn free_level(sim: &Simulation) -> f64 {
    let h = sim.domain.h();
    let (mut sum, mut n) = (0.0, 0);
    for i in 0..32 {
        for k in 0..32 {
            let (x, z) = ((i as f64 + 0.5) * h, (k as f64 + 0.5) * h);
            let clear = |c: f64| !(0.15..=0.35).contains(&c);
            if clear(x) || clear(z) {
                sum += column_level(sim, i, k);
                n += 1;
            }
        }
    }
    sum / n as f64
}

#[test]
fn a_plunged_box_raises_the_pool_by_its_submerged_volume() {
    // By 0.8 s the box has been held 0.1 m deep for 0.4 s. The pool's rise over the whole tank
    // is the volume the box displaces: its 0.04 m² footprint times its depth below the
    // surface, plus what the liquid's own volume changed by. The level is read from φ over the
    // columns outside the box. Measured: 0.993 (levelset), 0.992 (exnb), 0.990 (flip).
    // nbflip's band is flip's surface; the thin-wall test runs it.
    let (tank, foot, bottom) = (0.25, 0.04, 0.1);
    for method in ["levelset", "exnb", "flip"] {
        let set = format!("solver.method={method}");
        let mut sim = Simulation::new(scene(PLUNGE, &[&set])).unwrap();
        let (v0, level0) = (sim.initial_volume, free_level(&sim));
        let stats = run_until(&mut sim, 0.8);
        let drift = stats
            .iter()
            .map(|s| (s.liquid_volume / v0 - 1.0).abs())
            .fold(0.0, f64::max);
        assert!(drift < 0.01, "{method}: volume drifted by {drift:.4}");
        // The rise is the submerged volume plus what the liquid's own volume changed by.
        let level = free_level(&sim);
        let gained = stats.last().unwrap().liquid_volume - v0;
        let displaced = (level - level0) * tank - gained;
        let submerged = foot * (level - bottom);
        let ratio = displaced / submerged;
        eprintln!("{method}: displaced / submerged {ratio:.4}, gained {gained:.2e}");
        assert!(
            (ratio - 1.0).abs() < 0.03,
            "{method}: the pool rose {:.4} m, displacing {displaced:.3e} m³ for a submerged \
             {submerged:.3e} m³ (ratio {ratio:.3})",
            level - level0
        );
        // Where the box started, its field is air's again.
        let g = &sim.grid;
        let solid = g.solid.as_ref().unwrap();
        let start = [16, 24, 16];
        if let Some(s) = g
            .topology
            .slot([start[0] >> 3, start[1] >> 3, start[2] >> 3])
        {
            assert!(
                solid.tile(s)[voxel_offset(start)] > 0.0,
                "{method}: a stale solid"
            );
        }
    }
}

/// A closed 0.4 m box (inverted: solid outside it) full of liquid, moving at `V` with it,
/// inside a 1 m domain at 32 cells.
const CONTAINER: &str = r#"
    name = "container"
    [domain]
    max = [1.0, 0.6, 0.6]
    resolution = 32
    [[liquid]]
    shape = "box"
    min = [0.05, 0.05, 0.05]
    max = [0.55, 0.55, 0.55]
    velocity = [0.5, 0.0, 0.0]
    [[obstacle]]
    shape = "box"
    min = [0.1, 0.1, 0.1]
    max = [0.5, 0.5, 0.5]
    invert = true
    [[obstacle.key]]
    time = 0.0
    [[obstacle.key]]
    time = 10.0
    translate = [5.0, 0.0, 0.0]
"#;

#[test]
fn a_sealed_moving_container_carries_its_liquid_at_rest() {
    // Gravity is on: the pressure holds the liquid up hydrostatically while the walls carry
    // it. Measured: 5e-5 m/s (level set), 3e-6 m/s (flip) after 0.4 s.
    for method in ["levelset", "flip"] {
        let set = format!("solver.method={method}");
        let mut sim = Simulation::new(scene(CONTAINER, &[&set])).unwrap();
        let stats = run_until(&mut sim, 0.4);
        let h = sim.domain.h();
        let x0 = 0.5 * sim.time;
        // Faces more than a cell inside the container's walls.
        let mut worst = 0.0f64;
        let g = &sim.grid;
        for s in 0..g.topology.len() {
            let o = exnb::grid::tile_origin(g.topology.coord(s));
            for n in 0..512 {
                let l = exnb::grid::local_coord(n);
                let c = [o[0] + l[0], o[1] + l[1], o[2] + l[2]];
                let p = sim.domain.transform.voxel_center(c);
                let inside = (0..3).all(|a| {
                    let (lo, hi) = if a == 0 {
                        (0.1 + x0, 0.5 + x0)
                    } else {
                        (0.1, 0.5)
                    };
                    p[a] > lo + 1.5 * h && p[a] < hi - 1.5 * h
                });
                if !inside {
                    continue;
                }
                let u = [
                    g.vel[0].tile(s)[n],
                    g.vel[1].tile(s)[n],
                    g.vel[2].tile(s)[n],
                ];
                let rel = [u[0] as f64 - 0.5, u[1] as f64, u[2] as f64];
                worst = worst.max(rel.iter().map(|x| x * x).sum::<f64>().sqrt());
            }
        }
        let v = stats.last().unwrap().liquid_volume / stats[0].liquid_volume;
        assert!(
            worst < 1e-3,
            "{method}: the liquid moves at {worst:.3e} m/s relative to its container"
        );
        assert!((v - 1.0).abs() < 1e-3, "{method}: volume ratio {v}");
    }
}

/// A 0.5 m tank at 32 cells with liquid left of a 2-cell wall that spans the tank; the wall
/// drives 0.1 m into the liquid at 1 m/s from 0.05 s, then back out 0.2 m.
const WALL: &str = r#"
    name = "wall"
    [domain]
    max = [0.5, 0.5, 0.5]
    resolution = 32
    [[liquid]]
    shape = "box"
    min = [-0.1, -0.1, -0.1]
    max = [0.3, 0.25, 0.6]
    [[obstacle]]
    shape = "box"
    min = [0.3, -0.1, -0.1]
    max = [0.33125, 0.6, 0.6]
    [[obstacle.key]]
    time = 0.05
    [[obstacle.key]]
    time = 0.15
    translate = [-0.1, 0.0, 0.0]
    [[obstacle.key]]
    time = 0.35
    translate = [0.1, 0.0, 0.0]
"#;

/// Where the wall's right face is at `t`.
fn wall_right(t: f64) -> f64 {
    let x = if t <= 0.05 {
        0.0
    } else if t <= 0.15 {
        -(t - 0.05)
    } else if t <= 0.35 {
        -0.1 + (t - 0.15)
    } else {
        0.1
    };
    0.33125 + x
}

/// Liquid volume beyond `x` (m³), from φ.
fn volume_beyond(sim: &Simulation, x: f64) -> f64 {
    let h = sim.domain.h();
    let g = &sim.grid;
    let mut v = 0.0;
    for s in 0..g.topology.len() {
        let o = exnb::grid::tile_origin(g.topology.coord(s));
        let mask = g.topology.active_mask(s);
        for n in mask.iter_ones() {
            let l = exnb::grid::local_coord(n);
            let c = [o[0] + l[0], o[1] + l[1], o[2] + l[2]];
            if sim.domain.transform.voxel_center(c)[0] > x {
                v += exnb::levelset::cell_fraction(g.phi.tile(s)[n], h as f32) as f64;
            }
        }
    }
    v * h * h * h
}

#[test]
fn a_thin_moving_wall_lets_no_liquid_through() {
    // Liquid leaked through the wall's last row of cells on the far z wall once (the node
    // plane on a high wall read as open), and once with velocity extrapolated through the
    // wall. Measured 0 for every method (exnb is nbflip's surface where it is hot).
    for method in ["levelset", "nbflip", "flip"] {
        let set = format!("solver.method={method}");
        let mut sim = Simulation::new(scene(WALL, &[&set])).unwrap();
        let v0 = sim.initial_volume;
        let mut worst: f64 = 0.0;
        for _ in 0..15 {
            sim.run_frame(|_| {}).unwrap();
            let h = sim.domain.h();
            let beyond = volume_beyond(&sim, wall_right(sim.time) + h);
            worst = worst.max(beyond / v0);
        }
        assert!(
            worst < 1e-4,
            "{method}: {worst:.2e} of the liquid got past the wall"
        );
    }
}

/// Writes the 0.2 m box of `PLUNGE` lowered by `drop` m as an OpenVDB level set with voxels of
/// `h` (voxel centres on the simulation's nodes), a band of three voxels.
fn write_box(path: &std::path::Path, drop: f64, h: f64) {
    write_box_level_set(path, [0.15, 0.3 - drop, 0.15], [0.35, 0.45 - drop, 0.35], h);
}

/// Where `PLUNGE`'s keyframes put the box at `t`: 0.2 m lower from 0.1 s to 0.4 s.
fn plunge_drop(t: f64) -> f64 {
    0.2 * ((t - 0.1) / 0.3).clamp(0.0, 1.0)
}

/// `PLUNGE` with its keyframed box replaced by a VDB sequence `box.####.vdb` in `dir`.
fn plunge_sequence(dir: &std::path::Path) -> String {
    let keys = PLUNGE.find("    [[obstacle]]").unwrap();
    format!(
        "{}    [[obstacle]]\n    vdb = \"{}/box.####.vdb\"\n",
        &PLUNGE[..keys],
        dir.display()
    )
}

#[test]
fn a_vdb_sequence_moves_as_its_keyframes_do() {
    // One file per frame at 30 fps, file 1 at t = 0, each the box where the keyframes put it.
    let dir = scratch("sequence");
    let h = 0.5 / 32.0;
    for n in 1..=19 {
        let t = (n - 1) as f64 / 30.0;
        write_box(&dir.join(format!("box.{n:04}.vdb")), plunge_drop(t), h);
    }
    let frames = ["time.frames=18", "solver.method=levelset"];
    let mut keyed = Simulation::new(scene(PLUNGE, &frames)).unwrap();
    let mut read = Simulation::new(scene(&plunge_sequence(&dir), &frames)).unwrap();
    let mut worst_level: f64 = 0.0;
    for _ in 0..18 {
        keyed.run_frame(|_| {}).unwrap();
        read.run_frame(|_| {}).unwrap();
        // The columns clear of the box by two cells: under it, φ is the liquid's extension
        // into the solid, which the two motions' velocities inside the box move differently.
        for i in 0..32 {
            for k in 0..32 {
                let (x, z) = ((i as f64 + 0.5) * h, (k as f64 + 0.5) * h);
                let clear = |c: f64| !(0.15 - 2.0 * h..=0.35 + 2.0 * h).contains(&c);
                if clear(x) || clear(z) {
                    let d = column_level(&keyed, i, k) - column_level(&read, i, k);
                    worst_level = worst_level.max(d.abs());
                }
            }
        }
    }
    // The solids agree on the nodes near the box's surface.
    let (a, b) = (&keyed.grid, &read.grid);
    let (sa, sb) = (a.solid.as_ref().unwrap(), b.solid.as_ref().unwrap());
    let mut worst_solid: f64 = 0.0;
    for s in 0..a.topology.len() {
        let Some(t) = b.topology.slot(a.topology.coord(s)) else {
            continue;
        };
        for (x, y) in sa.tile(s).iter().zip(sb.tile(t).iter()) {
            if x.abs() < 2.0 * h as f32 {
                worst_solid = worst_solid.max((x - y).abs() as f64);
            }
        }
    }
    eprintln!(
        "sequence vs keys: level {:.3} cells, solid {:.3} cells",
        worst_level / h,
        worst_solid / h
    );
    assert!(
        worst_level < h,
        "the surfaces differ by {:.2} cells",
        worst_level / h
    );
    assert!(
        worst_solid < 0.5 * h,
        "the solids differ by {:.2} cells",
        worst_solid / h
    );
}

#[test]
fn bad_keyframes_and_sequences_are_refused_with_the_key_named() {
    let dir = scratch("bad-moving");
    let h = 0.5 / 32.0;
    // Files 1 to 3 only: the run's 18 frames at 30 fps need 1 to 19.
    for n in 1..=3 {
        write_box(&dir.join(format!("box.{n:04}.vdb")), 0.0, h);
    }
    let sequence =
        plunge_sequence(&dir).replace("[domain]", "[time]\n    frames = 18\n    [domain]");
    let cases = [
        (
            PLUNGE.replace("time = 0.4", "time = 0.05"),
            "`obstacle[0].key[1].time`",
            "increasing time order",
        ),
        (sequence, "`obstacle[0].vdb`", "box.0004.vdb"),
        (
            PLUNGE.replace("time = 0.1\n", "time = 0.1\n    rotate = [0.0, 1e9, 0.0]\n"),
            "`obstacle[0].key[0].rotate`",
            "finite angles",
        ),
        (
            PLUNGE.replace(
                "    [[obstacle.key]]\n    time = 0.1",
                "    interpolation = \"cubic\"\n    [[obstacle.key]]\n    time = 0.1",
            ),
            "`obstacle[0].interpolation`",
            "catmull-rom",
        ),
    ];
    for (text, key, what) in cases {
        let path = write_file(&dir, "bad.toml", &text);
        let out = exnb_run(&["run", &path, "--quiet"]);
        assert_eq!(out.code, 2, "{key}: {}", out.stderr);
        assert!(
            out.stderr.contains(&path) && out.stderr.contains(key) && out.stderr.contains(what),
            "{key}: {}",
            out.stderr
        );
    }
}

#[test]
fn a_run_with_a_moving_obstacle_resumes_to_the_same_bytes() {
    // The paddle swings from 0.1 s: the checkpoint at frame 5 is mid-swing. Its solid is a
    // function of time alone, evaluated again on resuming.
    let files = ["paddle.0008.vdb", "checkpoint.bin"];
    assert_resumes_to_the_same_bytes("scenes/paddle.toml", "flip", 5, 8, &files);
}
