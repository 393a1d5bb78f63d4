//! Stability at the extremes: huge and tiny steps, thin sheets, fast impacts, empty and full
//! domains, a one-tile domain, odd gravity, liquid against every wall, EXNB parameters at their
//! limits. Each run must stay finite, keep its volume bounded and its energy bounded by what the
//! scene can supply.

mod common;

use common::*;
use exnb::sim::stats::StepStats;
use exnb::sim::Simulation;

/// Runs `frames` frames and checks the run stayed sane; returns the statistics.
fn sane(toml: &str, overrides: &[&str], frames: u32, what: &str) -> (Simulation, Vec<StepStats>) {
    let mut sim = Simulation::new(scene(toml, overrides)).unwrap_or_else(|e| panic!("{what}: {e}"));
    let v0 = sim.initial_volume;
    let stats = run_frames(&mut sim, frames);
    assert!(all_finite(&sim), "{what}: a field went non-finite");
    // Energy: no faster than the initial speed plus a fall through the whole domain, with room.
    let g = sim.scene.physics.gravity;
    let gmag = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
    let size = sim.domain.size();
    let diag = (size[0] * size[0] + size[1] * size[1] + size[2] * size[2]).sqrt();
    let v_init = stats.first().map_or(0.0, |s| s.max_speed);
    let bound = 2.0 * (v_init + (2.0 * gmag * diag).sqrt()) + 0.5;
    for s in &stats {
        assert!(
            s.max_speed.is_finite() && s.max_speed <= bound,
            "{what}: speed {} > {bound} at t = {}",
            s.max_speed,
            s.time
        );
        assert!(s.kinetic_energy.is_finite());
        if v0 > 0.0 {
            let r = s.liquid_volume / v0;
            // Bounded, not conserved: the particle methods gain volume in splashes (a block
            // thrown sideways against a wall: +31 % in 0.5 s with the controller on, 32 cells).
            assert!(
                (0.6..=1.5).contains(&r),
                "{what}: volume ratio {r} at t = {}",
                s.time
            );
        }
    }
    (sim, stats)
}

#[test]
fn huge_and_tiny_cfl_numbers() {
    for method in ["levelset", "exnb"] {
        let m = format!("solver.method={method}");
        // CFL 10 with no cap on the step: the step is limited by the CFL number alone, and the
        // statistics report the CFL number actually taken.
        let (_, stats) = sane(
            BLOCK,
            &[&m, "solver.cfl=10", "time.max_dt=1.0"],
            15,
            &format!("{method} cfl 10"),
        );
        assert!(
            stats.iter().any(|s| s.cfl > 3.0),
            "{method}: the large steps were never taken"
        );
        assert!(
            stats.iter().all(|s| s.cfl <= 10.0 + 1e-6),
            "{method}: a step beyond the CFL limit"
        );
        sane(
            BLOCK,
            &[&m, "solver.cfl=0.1"],
            2,
            &format!("{method} cfl 0.1"),
        );
    }
}

/// Five hundred steps of 20 µs must not accumulate error. The first step of a particle method
/// replaces the block's sharp edges by the particle surface, which rounds them with its 2-cell
/// kernel, so the drift is measured from there: −0.01 % over the next 499 steps for exnb, −0.49 %
/// for the level set (reinitialisation rounding the edges, nearly all of it in the first ten
/// steps).
#[test]
fn five_hundred_tiny_steps() {
    for method in ["levelset", "exnb"] {
        let m = format!("solver.method={method}");
        // The same block on the same grid (h = 1/32, edges 0.4 cells past a centre), in a
        // domain cut down to the 3³ tiles around it so that many steps stay cheap.
        let cut = [
            "domain.min=[0.125, 0.125, 0.125]",
            "domain.max=[0.875, 0.875, 0.875]",
            "domain.resolution=24",
        ];
        let mut o = vec![m.as_str()];
        o.extend(cut);
        let mut sim = Simulation::new(scene(BLOCK, &o)).unwrap();
        assert_eq!(sim.domain.h(), 1.0 / 32.0);
        let v0 = sim.initial_volume;
        sim.step(2e-5);
        let v1 = sim.liquid_volume();
        assert!(
            (v1 / v0 - 1.0).abs() < 0.015,
            "{method}: first step changed the volume by {:.4}",
            v1 / v0 - 1.0
        );
        for _ in 1..500 {
            sim.step(2e-5);
        }
        assert!(all_finite(&sim));
        let r = sim.liquid_volume() / v1;
        eprintln!(
            "{method}: first step {:+.4}, then {:+.5}",
            v1 / v0 - 1.0,
            r - 1.0
        );
        assert!(
            (r - 1.0).abs() < 0.01,
            "{method}: volume ratio {r} over 499 steps of 20 µs"
        );
        // 10 ms of free fall: about 0.1 m/s.
        let v = exnb::velocity::max_liquid_speed(&sim.grid.topology, &sim.grid.phi, &sim.grid.vel);
        assert!(
            (0.05..0.2).contains(&v),
            "{method}: speed {v} after 10 ms of fall"
        );
    }
}

#[test]
fn a_sheet_one_voxel_thick_falls_without_blowing_up() {
    let sheet = r#"
        name = "sheet"
        [domain]
        max = [1.0, 1.0, 1.0]
        resolution = 32
        [[liquid]]
        shape = "box"
        min = [0.1, 0.6, 0.1]
        max = [0.9, 0.63125, 0.9]
    "#;
    for method in ["levelset", "nbflip", "exnb"] {
        let mut sim = Simulation::new(scene(sheet, &[&format!("solver.method={method}")])).unwrap();
        let stats = run_frames(&mut sim, 15);
        assert!(all_finite(&sim), "{method}");
        // A sheet one cell thick is below what a level set holds, so only boundedness is asked.
        for s in &stats {
            assert!(s.max_speed < 10.0, "{method}: speed {}", s.max_speed);
            assert!(
                s.liquid_volume < 2.0 * sim.initial_volume.max(1e-9),
                "{method}: volume grew to {}",
                s.liquid_volume
            );
        }
    }
}

/// Liquid a cell or so across, falling freely for 0.5 s (1.23 m) in a tall domain (h = 1/32 m),
/// in every particle method with the defaults (the volume controller on).
///
/// A sheet exactly one cell thick: the start seeds it (thin cells get their share spread across
/// the cell, `particles::seed`), so its level set holds it: the volume stays near what it was and
/// its top falls as ½gt² says.
///
/// A drop 1.5 cells across: once its centre nears a cell corner its exact distance is positive at
/// every cell centre, so no level set on this grid can hold it. It lives on as its particles
/// (ballistic, the paper's treatment of particles the level set overlooks): none is lost, and
/// their mean falls as ½gt² says (to 1.5 cells: while the level set still reads part of it, the
/// volume controller pushes against its fall).
#[test]
fn thin_liquid_survives_half_a_second_of_free_fall_in_every_particle_method() {
    let h = 1.0 / 32.0;
    let sheet = r#"
        name = "thin_sheet"
        [domain]
        max = [1.0, 2.0, 1.0]
        resolution = 64   # along y: h = 1/32 m
        [[liquid]]
        shape = "box"
        min = [0.2, 1.78125, 0.2]
        max = [0.8, 1.8125, 0.8]
    "#;
    let drop = r#"
        name = "thin_drop"
        [domain]
        max = [1.0, 2.0, 1.0]
        resolution = 64
        [[liquid]]
        shape = "sphere"
        center = [0.515625, 1.796875, 0.515625]
        radius = 0.0234375
    "#;
    for method in ["nbflip", "exnb", "flip"] {
        let m = format!("solver.method={method}");
        let mut sim = Simulation::new(scene(sheet, &[&m])).unwrap();
        let v0 = sim.initial_volume;
        let stats = run_until(&mut sim, 0.5);
        for s in &stats {
            let r = s.liquid_volume / v0;
            assert!(
                (0.75..=1.35).contains(&r),
                "{method} sheet: volume ratio {r:.3} at t = {:.3}",
                s.time
            );
        }
        let t = stats.last().unwrap().time;
        let g = sim.scene.physics.gravity[1].abs();
        let expected = 1.8125 - 0.5 * g * t * t;
        // Measured 1.3 cells behind ½gt² with nbflip and flip, 2.2 with exnb: the steps'
        // first-order fall (½gΔt·t, 0.65 cells here), the surface's offset over its particles,
        // and for exnb the grid's own level set in the cold cells beside the sheet.
        let got = exnb::validation::probe::surface_height(&sim, 16, 16);
        assert!(
            got.is_some_and(|y| (y - expected).abs() < 3.0 * h),
            "{method} sheet: top at {got:?}, free fall puts it at {expected:.4} (t = {t:.3})"
        );

        let mut sim = Simulation::new(scene(drop, &[&m])).unwrap();
        let stats = run_until(&mut sim, 0.5);
        let (first, last) = (stats[0].particles, stats.last().unwrap().particles);
        assert!(
            first >= 4 && last >= first,
            "{method} drop: {first} particles after the first step, {last} at 0.5 s"
        );
        let p = sim.particles.as_ref().unwrap();
        let ys: Vec<f32> = p
            .buckets
            .iter()
            .flat_map(|b| b.pos.iter().map(|q| q[1]))
            .chain(p.spray.pos.iter().map(|q| q[1]))
            .collect();
        let mean = ys.iter().map(|&y| y as f64).sum::<f64>() / ys.len() as f64;
        let y = sim.domain.transform.index_to_world([0.0, mean, 0.0])[1];
        let expected = 1.796875 - 0.5 * g * t * t;
        assert!(
            (y - expected).abs() < 1.5 * h,
            "{method} drop: particles' mean at y = {y:.4}, free fall puts it at {expected:.4}"
        );
    }
}

#[test]
fn a_drop_hitting_a_pool_at_50_metres_per_second() {
    let fast = r#"
        name = "fast_drop"
        [domain]
        max = [1.0, 1.0, 1.0]
        resolution = 32
        [[liquid]]
        shape = "box"
        min = [0.0, 0.0, 0.0]
        max = [1.0, 0.3, 1.0]
        [[liquid]]
        shape = "sphere"
        center = [0.5, 0.6, 0.5]
        radius = 0.08
        velocity = [0.0, -50.0, 0.0]
    "#;
    for method in ["levelset", "exnb"] {
        let (_, stats) = sane(
            fast,
            &[&format!("solver.method={method}")],
            6,
            &format!("{method} 50 m/s"),
        );
        // The steps shrink to the CFL limit at that speed.
        // 2 cells per step at 50 m/s and h = 1/32 m: 1.25 ms instead of the 1/120 s cap.
        assert!(
            stats.iter().any(|s| s.dt < 2e-3),
            "{method}: the step never shrank"
        );
    }
}

#[test]
fn full_empty_and_single_tile_domains() {
    // Closed on every side (a ceiling): the pressure system has no Dirichlet condition at all.
    let full = r#"
        name = "full"
        [domain]
        max = [1.0, 1.0, 1.0]
        resolution = 24
        ceiling = true
        [[liquid]]
        shape = "box"
        min = [-0.1, -0.1, -0.1]
        max = [1.1, 1.1, 1.1]
    "#;
    for method in ["levelset", "nbflip", "exnb", "flip"] {
        let (sim, stats) = sane(
            full,
            &[&format!("solver.method={method}")],
            5,
            &format!("{method} full"),
        );
        // A closed box full of liquid cannot move: gravity is balanced by pressure.
        let last = stats.last().unwrap();
        assert!(
            last.max_speed < 1e-2,
            "{method}: full box moves at {}",
            last.max_speed
        );
        assert!((sim.liquid_volume() / sim.initial_volume - 1.0).abs() < 1e-3);
    }
    let empty = "name = \"empty\"\n[domain]\nresolution = 16\n";
    for method in ["levelset", "exnb"] {
        let (sim, stats) = sane(
            empty,
            &[&format!("solver.method={method}")],
            3,
            &format!("{method} empty"),
        );
        assert_eq!(sim.liquid_volume(), 0.0);
        assert!(stats
            .iter()
            .all(|s| s.active_tiles == 0 && s.particles == 0));
    }
    let tile = r#"
        name = "tile"
        [domain]
        max = [0.1, 0.1, 0.1]
        resolution = 8
        [[liquid]]
        shape = "box"
        min = [0.0, 0.0, 0.0]
        max = [0.1, 0.05, 0.1]
    "#;
    for method in ["levelset", "exnb"] {
        let (sim, _) = sane(
            tile,
            &[&format!("solver.method={method}")],
            5,
            &format!("{method} one tile"),
        );
        assert_eq!(sim.grid.topology.len(), 1);
    }
}

#[test]
fn zero_gravity_sideways_gravity_and_liquid_on_every_wall() {
    let zero = r#"
        name = "zero_g"
        [domain]
        max = [1.0, 1.0, 1.0]
        resolution = 24
        [physics]
        gravity = [0.0, 0.0, 0.0]
        [[liquid]]
        shape = "sphere"
        center = [0.5, 0.5, 0.5]
        radius = 0.2
    "#;
    for method in ["levelset", "exnb"] {
        let (_, stats) = sane(
            zero,
            &[&format!("solver.method={method}")],
            10,
            &format!("{method} zero g"),
        );
        // A ball at rest with nothing acting on it stays at rest: the only motion is the volume
        // controller restoring what the first steps' surface lost (exnb's particle surface sits
        // 2 % inside this 4.8-cell ball: 0.072 m/s at its peak with the controller's
        // two-step floor), and it dies out (0.0048 m/s after the ten frames).
        let peak = stats.iter().map(|s| s.max_speed).fold(0.0, f64::max);
        let last = stats.last().unwrap().max_speed;
        assert!(peak < 0.08, "{method}: a resting ball moved at {peak} m/s");
        assert!(
            last < 0.005,
            "{method}: a resting ball still moves at {last} m/s"
        );
    }
    // Gravity along −x: the block falls sideways and piles up against the −x wall.
    for method in ["levelset", "exnb"] {
        let (sim, _) = sane(
            BLOCK,
            &[
                &format!("solver.method={method}"),
                "physics.gravity=[-9.8, 0.0, 0.0]",
            ],
            15,
            &format!("{method} gravity x"),
        );
        let g = &sim.grid;
        let mut xs = (0.0, 0.0);
        for s in 0..g.topology.len() {
            let o = exnb::grid::tile_origin(g.topology.coord(s));
            for n in g.topology.active_mask(s).iter_ones() {
                if g.phi.tile(s)[n] < 0.0 {
                    xs.0 += (o[0] + exnb::grid::local_coord(n)[0]) as f64;
                    xs.1 += 1.0;
                }
            }
        }
        let mean_x = xs.0 / xs.1 * sim.domain.h();
        assert!(
            mean_x < 0.4,
            "{method}: the liquid's centre is at x = {mean_x}, not against −x"
        );
    }
    // Liquid touching all six walls and an obstacle.
    let touching = r#"
        name = "touching"
        [domain]
        max = [1.0, 1.0, 1.0]
        resolution = 24
        [[liquid]]
        shape = "box"
        min = [-0.1, -0.1, -0.1]
        max = [1.1, 0.5, 1.1]
        [[liquid]]
        shape = "box"
        min = [0.3, 0.5, -0.1]
        max = [0.7, 1.1, 1.1]
        [[obstacle]]
        shape = "sphere"
        center = [0.5, 0.5, 0.5]
        radius = 0.15
    "#;
    for method in ["levelset", "exnb"] {
        sane(
            touching,
            &[&format!("solver.method={method}")],
            10,
            &format!("{method} every wall"),
        );
    }
}

#[test]
fn exnb_parameters_at_their_extremes() {
    let dam = r#"
        name = "dam"
        [domain]
        max = [1.0, 0.5, 0.25]
        resolution = 48
        [[liquid]]
        shape = "box"
        min = [-0.1, -0.1, -0.1]
        max = [0.3, 0.3, 0.35]
    "#;
    let cases: [(&str, &[&str]); 6] = [
        ("no cooling", &["exnb.cooling=0"]),
        ("instant cooling", &["exnb.cooling=1e6"]),
        ("narrow filters", &["exnb.sigma=0.1"]),
        ("wide filters", &["exnb.sigma=2.5"]),
        (
            "no amplification",
            &["exnb.amp_velocity=0", "exnb.amp_geometry=0"],
        ),
        (
            "no thresholds",
            &["exnb.threshold_velocity=0", "exnb.threshold_geometry=0"],
        ),
    ];
    let mut counts = Vec::new();
    for (what, o) in cases {
        let mut over = vec!["solver.method=exnb"];
        over.extend_from_slice(o);
        let (sim, stats) = sane(dam, &over, 8, what);
        let theta = sim.theta().unwrap();
        assert!(
            theta
                .tiles()
                .iter()
                .flatten()
                .all(|v| (0.0..=1.0).contains(v)),
            "{what}: θ out of [0, 1]"
        );
        counts.push((what, stats.iter().map(|s| s.particles).max().unwrap()));
    }
    let count = |w: &str| counts.iter().find(|c| c.0 == w).unwrap().1;
    // Instant cooling keeps only what is hot right now; no cooling keeps every particle ever made.
    assert!(
        count("instant cooling") <= count("no cooling"),
        "{counts:?}"
    );
    assert_eq!(count("no amplification"), 0, "{counts:?}");
    assert!(
        count("no thresholds") >= count("instant cooling"),
        "{counts:?}"
    );
}

#[test]
fn the_obstacle_course_stays_bounded() {
    // Liquid pouring over ledges, a sphere and posts: a cell centre on the surface next to an
    // obstacle once amplified the solver's residual into a runaway velocity (θ floor too low).
    let mut sim = Simulation::new(repo_scene(
        "obstacle_course.toml",
        &[
            "solver.method=nbflip",
            "domain.resolution=48",
            "output.vdb=false",
        ],
    ))
    .unwrap();
    let stats = run_until(&mut sim, 0.8);
    assert!(all_finite(&sim));
    let fastest = stats.iter().map(|s| s.max_speed).fold(0.0, f64::max);
    // A 0.45 m fall gives 3 m/s; splashes locally double that.
    assert!(fastest < 15.0, "max speed {fastest} m/s");
}
