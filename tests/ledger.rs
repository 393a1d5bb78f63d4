//! The volume book (`stats.jsonl`'s `ledger`): every path by which liquid leaves a shot is booked
//! to its cause, in every method, so that it stays gone: the volume controller aims at the
//! initial volume plus what the causes moved and corrects only the drift left over.

mod common;

use common::*;
use exnb::sim::stats::StepStats;
use exnb::sim::Simulation;

const METHODS: [&str; 4] = ["levelset", "nbflip", "exnb", "flip"];

/// A 1 × 0.5 × 0.5 m closed box at 32 cells with a 0.15 m pool over its floor (0.0375 m³) and
/// `extra` entries.
fn pool(extra: &str) -> String {
    tank(0.15, extra)
}

/// A 1 × 0.5 × 0.5 m closed box at 32 cells, liquid up to `top` (past the lid: full), and `extra`
/// entries.
fn tank(top: f64, extra: &str) -> String {
    format!(
        r#"
        name = "tank"
        [domain]
        max = [1.0, 0.5, 0.5]
        resolution = 32
        ceiling = true
        [[liquid]]
        shape = "box"
        min = [-0.1, -0.1, -0.1]
        max = [1.1, {top}, 0.6]
        {extra}
        "#
    )
}

fn run(toml: &str, method: &str, frames: u32) -> (Simulation, Vec<StepStats>) {
    let mut sim = Simulation::new(scene(toml, &[&format!("solver.method={method}")])).unwrap();
    let stats = run_frames(&mut sim, frames);
    assert!(all_finite(&sim), "{method}");
    (sim, stats)
}

/// The sum of one entry of the book over the steps.
fn total(stats: &[StepStats], entry: impl Fn(&exnb::sim::ledger::Ledger) -> f64) -> f64 {
    stats.iter().map(|s| entry(&s.ledger)).sum()
}

/// Every step's book closes on the volume the step measured, and chains to the next.
fn assert_closes(stats: &[StepStats], what: &str) {
    for w in stats.windows(2) {
        assert_eq!(w[0].ledger.end, w[0].liquid_volume, "{what}");
        assert!(
            (w[1].ledger.start - w[0].ledger.end).abs() <= 1e-12 * w[0].ledger.end.max(1e-9),
            "{what}: step {} starts at {} after {}",
            w[1].step,
            w[1].ledger.start,
            w[0].ledger.end
        );
    }
}

/// A drain over half the pool deletes that half in its first step and books it; what flows in
/// afterwards is booked as it goes, and the controller does not grow the pool back.
#[test]
fn a_drain_over_half_a_pool_takes_that_half_and_keeps_it_gone() {
    let toml = pool(
        r#"
        [[drain]]
        shape = "box"
        min = [-0.1, -0.1, -0.1]
        max = [0.5, 0.6, 0.6]
        "#,
    );
    for method in METHODS {
        let (sim, stats) = run(&toml, method, 10);
        assert_closes(&stats, method);
        let v0 = sim.initial_volume;
        let first = stats[0].ledger.drains;
        assert!(
            (first / (-0.5 * v0) - 1.0).abs() < 0.05,
            "{method}: first step books {first} of {}",
            -0.5 * v0
        );
        let drains = total(&stats, |l| l.drains);
        let drift = total(&stats, |l| l.drift + l.controller);
        let end = sim.liquid_volume();
        // The rest of the pool runs into the hole: at most half is left, and what is left is
        // what the book says (its drift a few per cent of the pool).
        assert!(end < 0.5 * v0 + 0.02 * v0, "{method}: {end} of {v0} left");
        assert!(
            (end - (v0 + drains)).abs() < 0.05 * v0,
            "{method}: left {end}, the book says {}",
            v0 + drains
        );
        assert!(drift.abs() < 0.05 * v0, "{method}: drift {drift}");
    }
}

/// A drain over the whole domain takes everything, and says so.
#[test]
fn a_drain_over_the_domain_books_everything() {
    let toml = pool(
        r#"
        [[drain]]
        shape = "box"
        min = [-0.1, -0.1, -0.1]
        max = [1.1, 0.6, 0.6]
        "#,
    );
    for method in METHODS {
        let (sim, stats) = run(&toml, method, 2);
        let v0 = sim.initial_volume;
        let drains = total(&stats, |l| l.drains);
        assert!(sim.liquid_volume() < 1e-3 * v0, "{method}");
        assert!(
            (drains / -v0 - 1.0).abs() < 0.01,
            "{method}: books {drains} of {v0}"
        );
    }
}

/// In a closed tank full to the lid nothing can leave or enter: a rate drain takes nothing and
/// a filling source adds nothing, however long they act.
#[test]
fn a_full_closed_tank_neither_drains_nor_fills() {
    let full = |extra: &str| {
        format!(
            r#"
            name = "full"
            [domain]
            max = [0.5, 0.5, 0.5]
            resolution = 16
            ceiling = true
            [time]
            frames = 10
            [[liquid]]
            shape = "box"
            min = [-0.1, -0.1, -0.1]
            max = [0.6, 0.6, 0.6]
            {extra}
            "#
        )
    };
    let drain = full(
        "[[drain]]\nshape = \"box\"\nmin = [0.1, 0.0, 0.1]\nmax = [0.2, 0.1, 0.2]\nrate = 0.01\n",
    );
    let source = full(
        "[[source]]\nshape = \"box\"\nmin = [0.2, 0.2, 0.2]\nmax = [0.3, 0.3, 0.3]\nvelocity = [0.0, -1.0, 0.0]\n",
    );
    for method in ["levelset", "nbflip"] {
        for (what, toml) in [("rate drain", &drain), ("filling source", &source)] {
            let (sim, stats) = run(toml, method, 10);
            let v0 = sim.initial_volume;
            let moved = total(&stats, |l| l.sources + l.drains);
            assert!(
                moved.abs() < 0.01 * v0,
                "{method}, {what}: books {moved} in a full closed tank of {v0}"
            );
            let end = sim.liquid_volume();
            assert!(
                (end / v0 - 1.0).abs() < 0.01,
                "{method}, {what}: {end} of {v0}"
            );
        }
    }
}

/// A 0.3 m cube thrown at 2 m/s through the open x_max face of a unit box without gravity (32
/// cells, controller off): it leaves as a rigid block would, ⅓ of it in the box at 0.25 s and
/// none from 0.3 s, and the book's `boundaries` holds what crossed the face.
#[test]
fn a_block_thrown_through_an_open_face_leaves_at_its_speed() {
    let toml = r#"
        name = "thrown"
        [domain]
        resolution = 32
        ceiling = true
        [domain.boundary]
        x_max = "open"
        [time]
        fps = 40.0
        [physics]
        gravity = [0.0, 0.0, 0.0]
        [solver]
        volume_correction = false
        [[liquid]]
        shape = "box"
        min = [0.4, 0.4, 0.4]
        max = [0.7, 0.7, 0.7]
        velocity = [2.0, 0.0, 0.0]
        "#;
    for method in METHODS {
        let mut sim = Simulation::new(scene(toml, &[&format!("solver.method={method}")])).unwrap();
        // Before it reaches the face: what the book must account for from there on.
        let mut stats = run_frames(&mut sim, 5);
        let arriving = sim.liquid_volume();
        stats.extend(run_frames(&mut sim, 5));
        let third = sim.liquid_volume() / arriving;
        assert!(
            (0.2..0.45).contains(&third),
            "{method}: {third} of the block in the box at 0.25 s (a rigid block: 1/3)"
        );
        stats.extend(run_frames(&mut sim, 6));
        assert_closes(&stats, method);
        assert!(
            sim.liquid_volume() < 0.01 * arriving,
            "{method}: {} m³ still in the box at 0.4 s",
            sim.liquid_volume()
        );
        let left = -total(&stats, |l| l.boundaries);
        assert!(
            (0.8..1.05).contains(&(left / arriving)),
            "{method}: booked {left} m³ through the face of {arriving}"
        );
    }
}

/// A dam break in a box whose x_max face is open: the liquid that runs out is booked and stays
/// gone with the controller on (its volume is the initial volume less the outflow, within 2 %), where
/// a controller aiming at the initial volume would rebuild it in the box.
#[test]
fn liquid_that_runs_out_of_an_open_side_stays_gone() {
    let toml = r#"
        name = "open_side"
        [domain]
        max = [1.0, 0.5, 0.5]
        resolution = 32
        ceiling = true
        [domain.boundary]
        x_max = "open"
        [[liquid]]
        shape = "box"
        min = [-0.1, -0.1, -0.1]
        max = [0.4, 0.4, 0.6]
        "#;
    for method in METHODS {
        let (sim, stats) = run(toml, method, 30);
        assert_closes(&stats, method);
        let v0 = sim.initial_volume;
        let left = -total(&stats, |l| l.boundaries);
        assert!(left > 0.4 * v0, "{method}: only {left} of {v0} m³ ran out");
        let expected = v0 - left;
        let end = sim.liquid_volume();
        assert!(
            (end / expected - 1.0).abs() < 0.02,
            "{method}: {end} m³ in the box, {expected} expected ({v0} less {left} out)"
        );
    }
}

/// A wall driven 0.6 m into a full closed tank: incompressible liquid with nowhere to go. What it
/// covers is destroyed (0.15 of 0.25 m³), booked as `obstacles`, and the controller does not
/// fight it (it rests while the liquid fills its room); the run says so.
#[test]
fn a_wall_crushing_a_full_tank_books_what_it_destroys() {
    let wall = r#"
        [[obstacle]]
        shape = "box"
        min = [-1.5, -0.1, -0.1]
        max = [0.0, 0.6, 0.6]
        [[obstacle.key]]
        time = 0.0
        [[obstacle.key]]
        time = 1.0
        translate = [0.6, 0.0, 0.0]
        "#;
    let toml = tank(0.6, wall);
    for method in METHODS {
        let (sim, stats) = run(&toml, method, 30);
        assert_closes(&stats, method);
        let v0 = sim.initial_volume;
        let destroyed = -total(&stats, |l| l.obstacles);
        assert!(
            (destroyed / (0.6 * v0) - 1.0).abs() < 0.02,
            "{method}: booked {destroyed} m³ destroyed of {}",
            0.6 * v0
        );
        let end = sim.liquid_volume();
        assert!(
            (end / (0.4 * v0) - 1.0).abs() < 0.02,
            "{method}: {end} m³ left"
        );
        let controller = total(&stats, |l| l.controller).abs();
        let drift = total(&stats, |l| l.drift).abs();
        assert!(
            controller < 1e-3 * v0 && drift < 0.01 * v0,
            "{method}: controller {controller}, drift {drift} of {v0} m³"
        );
    }
    let dir = scratch("crushing_wall");
    let path = write_file(&dir, "tank.toml", &toml);
    let out = exnb_run(&[
        "run",
        &path,
        "--frames",
        "3",
        "--quiet",
        "--out",
        &format!("{}/out", dir.display()),
    ]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    assert!(
        out.stderr
            .contains("a moving obstacle closes over liquid that has no room left")
            && out.stderr.contains("m3 of liquid that had no room left"),
        "{}",
        out.stderr
    );
}

/// A piston pushed 0.3 m down into a half-full tank displaces liquid, destroying none: nothing
/// is booked to the obstacle and the volume holds.
#[test]
fn a_piston_into_a_pool_with_air_above_destroys_nothing() {
    let piston = r#"
        [[obstacle]]
        shape = "box"
        min = [0.3, 0.35, -0.1]
        max = [0.7, 0.8, 0.6]
        [[obstacle.key]]
        time = 0.0
        [[obstacle.key]]
        time = 1.0
        translate = [0.0, -0.3, 0.0]
        "#;
    let toml = tank(0.3, piston);
    for method in METHODS {
        let (sim, stats) = run(&toml, method, 30);
        assert_closes(&stats, method);
        assert_eq!(total(&stats, |l| l.obstacles), 0.0, "{method}");
        let end = sim.liquid_volume() / sim.initial_volume;
        assert!((end - 1.0).abs() < 0.01, "{method}: {end} of the volume");
    }
}

/// An obstacle sequence whose third frame covers the whole domain closes over a small drop in a
/// large closed box: every method books the drop as destroyed by the obstacle and the run says
/// so. Before, the room was not counted when most of the box held no tiles, and the drop
/// vanished unbooked.
#[test]
fn a_sequence_frame_covering_the_domain_books_the_liquid_it_destroys() {
    let dir = scratch("covering_sequence");
    let h = 1.0 / 48.0;
    let corner = ([0.9, 0.9, 0.9], [0.95, 0.95, 0.95]);
    let all = ([-0.2, -0.2, -0.2], [1.2, 1.2, 1.2]);
    for (n, (lo, hi)) in [corner, corner, all, all].into_iter().enumerate() {
        write_box_level_set(&dir.join(format!("wall.{:04}.vdb", n + 1)), lo, hi, h);
    }
    let toml = format!(
        r#"
        name = "covered"
        [time]
        frames = 3
        [domain]
        resolution = 48
        ceiling = true
        [[liquid]]
        shape = "sphere"
        center = [0.5, 0.3, 0.5]
        radius = 0.1
        [[obstacle]]
        vdb = "{}/wall.####.vdb"
        "#,
        dir.display()
    );
    for method in METHODS {
        let (sim, stats) = run(&toml, method, 3);
        assert_closes(&stats, method);
        let v0 = sim.initial_volume;
        let destroyed = -total(&stats, |l| l.obstacles);
        assert!(
            (destroyed / v0 - 1.0).abs() < 0.05,
            "{method}: booked {destroyed} m³ destroyed of {v0}"
        );
        let end = sim.liquid_volume();
        assert!(end < 0.01 * v0, "{method}: {end} m³ left of {v0}");
        // Half-way between frames every cell is half solid, with room enough: the controller
        // answers that step's loss (13 % of the drop with the level set) until the room closes.
        let controller = total(&stats, |l| l.controller).abs();
        assert!(controller < 0.2 * v0, "{method}: controller {controller}");
    }
    let path = write_file(&dir, "covered.toml", &toml);
    let out = exnb_run(&[
        "run",
        &path,
        "--frames",
        "3",
        "--quiet",
        "--out",
        &format!("{}/out", dir.display()),
    ]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    assert!(
        out.stderr
            .contains("a moving obstacle closes over liquid that has no room left"),
        "{}",
        out.stderr
    );
}
