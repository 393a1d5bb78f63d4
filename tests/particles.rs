//! The particle methods (`nbflip`, `flip`): APIC transfers, energy, particle economy, volume,
//! ballistic particles and determinism.

mod common;

use common::*;
use exnb::grid::{local_coord, tile_of, tile_origin, Sampler};
use exnb::particles::cell_of;
use exnb::sim::Simulation;
use nalgebra::Matrix3;

/// A liquid ball in zero gravity inside a closed box.
const BALL: &str = r#"
    name = "ball"
    [domain]
    max = [1.0, 1.0, 1.0]
    resolution = 32
    [physics]
    gravity = [0.0, 0.0, 0.0]
    [solver]
    volume_correction = false
    [[liquid]]
    shape = "sphere"
    center = [0.5, 0.5, 0.5]
    radius = 0.25
"#;

/// World position of a particle (positions are in cell-centred index space).
fn world(sim: &Simulation, p: [f32; 3]) -> [f64; 3] {
    let h = sim.domain.h();
    let o = sim.domain.transform.origin;
    [
        o[0] + (p[0] as f64 + 0.5) * h,
        o[1] + (p[1] as f64 + 0.5) * h,
        o[2] + (p[2] as f64 + 0.5) * h,
    ]
}

/// Sets grid and particles to the rigid motion u(x) = v + ω ẑ × (x − c), c the domain centre,
/// with the exact APIC affine matrix.
fn set_rigid_motion(sim: &mut Simulation, v: [f64; 3], omega: f64) {
    let h = sim.domain.h();
    let u = |x: [f64; 3]| {
        let r = [x[0] - 0.5, x[1] - 0.5];
        [v[0] - omega * r[1], v[1] + omega * r[0], v[2]]
    };
    let g = &mut sim.grid;
    for a in 0..3 {
        for s in 0..g.topology.len() {
            let o = tile_origin(g.topology.coord(s));
            for n in 0..512 {
                let c = exnb::grid::voxel_coord(o, n);
                let mut x = sim.domain.transform.voxel_center(c);
                x[a] -= 0.5 * h;
                g.vel[a].tile_mut(s)[n] = u(x)[a] as f32;
            }
        }
    }
    // ∂u/∂x per cell: only the rotation contributes.
    let mut c = Matrix3::zeros();
    c[(0, 1)] = (-omega * h) as f32;
    c[(1, 0)] = (omega * h) as f32;
    let origin = sim.domain.transform.origin;
    let p = sim.particles.as_mut().unwrap();
    for b in &mut p.buckets {
        for i in 0..b.len() {
            let q = b.pos[i];
            let x = [
                origin[0] + (q[0] as f64 + 0.5) * h,
                origin[1] + (q[1] as f64 + 0.5) * h,
                origin[2] + (q[2] as f64 + 0.5) * h,
            ];
            let w = u(x);
            b.vel[i] = [w[0] as f32, w[1] as f32, w[2] as f32];
            b.affine[i] = c;
        }
    }
}

/// Angular momentum about the vertical axis through the domain centre carried by the liquid
/// particles (per unit particle mass), and their linear momentum.
fn particle_momenta(sim: &Simulation) -> (f64, [f64; 3]) {
    let mut l = 0.0f64;
    let mut m = [0.0f64; 3];
    for b in &sim.particles.as_ref().unwrap().buckets {
        for i in 0..b.len() {
            let x = world(sim, b.pos[i]);
            let v = b.vel[i];
            l += (x[0] - 0.5) * v[1] as f64 - (x[1] - 0.5) * v[0] as f64;
            for a in 0..3 {
                m[a] += v[a] as f64;
            }
        }
    }
    (l, m)
}

/// Grid angular momentum about the same axis: Σ over cells of w r × u (cell-centred u), each
/// cell weighted by its liquid fraction w = clamp(½ − φ/h, 0, 1). The weight grows smoothly as a
/// cell joins the liquid: a plain sum over cells with φ < 0 jumps by a whole rim cell (~0.1 % of
/// this ball's momentum) whenever a centre crosses the surface, and swings by ±1 % over these
/// 100 steps on the level set alone, too coarse to resolve a 99 % bound.
fn grid_angular_momentum(sim: &Simulation) -> f64 {
    let g = &sim.grid;
    let h = sim.domain.h() as f32;
    let mut l = 0.0f64;
    for s in 0..g.topology.len() {
        let o = tile_origin(g.topology.coord(s));
        for n in g.topology.active_mask(s).iter_ones() {
            let w = (0.5 - g.phi.tile(s)[n] / h).clamp(0.0, 1.0) as f64;
            if w == 0.0 {
                continue;
            }
            let lc = local_coord(n);
            let c = [o[0] + lc[0], o[1] + lc[1], o[2] + lc[2]];
            let x = sim.domain.transform.voxel_center(c);
            let mut u = [0.0f64; 2];
            for (a, ua) in u.iter_mut().enumerate() {
                let mut hi = c;
                hi[a] += 1;
                *ua = 0.5 * (g.vel[a].get(&g.topology, c) + g.vel[a].get(&g.topology, hi)) as f64;
            }
            l += w * ((x[0] - 0.5) * u[1] - (x[1] - 0.5) * u[0]);
        }
    }
    l
}

fn rotating_ball(method: &str) {
    let mut sim = Simulation::new(scene(BALL, &[&format!("solver.method={method}")])).unwrap();
    set_rigid_motion(&mut sim, [0.0; 3], 2.0);
    // The first step replaces the analytic surface with the particles' one (a tenth of a cell
    // further out on this ball); conservation is measured from there on.
    // Steps short enough that the spinning ball, which nothing holds together, stays a ball:
    // 100 steps turn it by a third of a radian and fling its rim out by half a cell.
    let dt = 1.0 / 600.0;
    sim.step(dt);
    let (l0, _) = particle_momenta(&sim);
    let n0 = sim.particles.as_ref().unwrap().liquid_count() as f64;
    let g0 = grid_angular_momentum(&sim);
    let v0 = sim.liquid_volume();
    assert!(l0 > 0.0 && g0 > 0.0);
    for _ in 0..100 {
        sim.step(dt);
    }
    let (l1, _) = particle_momenta(&sim);
    let g1 = grid_angular_momentum(&sim);
    let v1 = sim.liquid_volume();
    let n1 = sim.particles.as_ref().unwrap().liquid_count() as f64;
    // The issue's bound: measured 0.9946 (flip) and 0.9952 (nbflip). It rests on the surface:
    // particles read a velocity whose first air layer continues the field linearly (held
    // constant, it is slower by ωΔx per cell there), seeds go only where there is room (else the
    // density ratchets up step after step), and position correction contacts at the full spacing.
    assert!(
        g1 / g0 >= 0.99,
        "{method}: grid angular momentum kept {:.4}",
        g1 / g0
    );
    // Measured −0.04 % (flip), +0.01 % (nbflip).
    assert!(
        (v1 / v0 - 1.0).abs() < 0.002,
        "{method}: volume changed by {:+.3} %",
        100.0 * (v1 / v0 - 1.0)
    );
    // The particles' own sum is no measure here: resampling adds particles at the band's inner
    // edge as the spinning ball flattens; they must still carry the same rotation sense and rate.
    assert!(l1 / n1 > 0.5 * l0 / n0, "{method}: particles lost the spin");
    assert!(all_finite(&sim));
}

#[test]
fn apic_keeps_the_angular_momentum_of_a_spinning_ball_full_domain() {
    rotating_ball("flip");
}

#[test]
fn apic_keeps_the_angular_momentum_of_a_spinning_ball_narrow_band() {
    rotating_ball("nbflip");
}

#[test]
fn the_overwrite_and_position_correction_never_add_energy() {
    // A closed box full of swirling liquid, no gravity: nothing may feed the motion. The first
    // projection removes the flow through the walls; from then on the energy may only fall.
    let full = r#"
        name = "full_box"
        [domain]
        max = [1.0, 1.0, 1.0]
        resolution = 24
        [physics]
        gravity = [0.0, 0.0, 0.0]
        [solver]
        method = "flip"
        volume_correction = false
        [[liquid]]
        shape = "box"
        min = [0.0, 0.0, 0.0]
        max = [1.0, 1.0, 1.0]
    "#;
    let mut sim = Simulation::new(scene(full, &[])).unwrap();
    set_rigid_motion(&mut sim, [0.0; 3], 2.0);
    let mut energy = vec![sim.step(1.0 / 120.0).kinetic_energy];
    for _ in 0..60 {
        energy.push(sim.step(1.0 / 120.0).kinetic_energy);
    }
    assert!(energy[0] > 0.1, "no motion to dissipate: {}", energy[0]);
    for w in energy.windows(2) {
        assert!(
            w[1] <= w[0] * 1.001,
            "kinetic energy rose from {} to {}",
            w[0],
            w[1]
        );
    }
    // And it is not simply damped away: APIC keeps most of the swirl.
    assert!(
        energy[60] > 0.8 * energy[0],
        "energy {} of {}",
        energy[60],
        energy[0]
    );
}

#[test]
fn a_translating_ball_is_transferred_exactly() {
    let v = [0.3, -0.2, 0.1];
    for method in ["flip", "nbflip"] {
        let mut sim = Simulation::new(scene(BALL, &[&format!("solver.method={method}")])).unwrap();
        set_rigid_motion(&mut sim, v, 0.0);
        for _ in 0..20 {
            sim.step(1.0 / 120.0);
        }
        let mut worst = 0.0f64;
        for b in &sim.particles.as_ref().unwrap().buckets {
            for i in 0..b.len() {
                for (u, w) in b.vel[i].iter().zip(v) {
                    worst = worst.max((*u as f64 - w).abs());
                }
                assert!(
                    b.affine[i].abs().max() < 1e-4,
                    "{method}: affine {}",
                    b.affine[i]
                );
            }
        }
        assert!(worst < 1e-4, "{method}: velocity error {worst}");
    }
}

/// Centroid x and volume of the liquid (cells with φ < 0), in metres.
fn liquid_centroid_x(sim: &Simulation) -> f64 {
    let g = &sim.grid;
    let (mut sx, mut n) = (0.0f64, 0.0f64);
    for s in 0..g.topology.len() {
        let o = tile_origin(g.topology.coord(s));
        for k in g.topology.active_mask(s).iter_ones() {
            if g.phi.tile(s)[k] < 0.0 {
                sx += sim
                    .domain
                    .transform
                    .voxel_center(exnb::grid::voxel_coord(o, k))[0];
                n += 1.0;
            }
        }
    }
    sx / n
}

#[test]
fn narrow_band_uses_far_fewer_particles_than_full_flip_for_the_same_surface() {
    let run = |method: &str| {
        let over = [
            format!("solver.method={method}"),
            "domain.resolution=64".to_string(),
        ];
        let o: Vec<&str> = over.iter().map(|s| s.as_str()).collect();
        let mut sim = Simulation::new(repo_scene("dam_break.toml", &o)).unwrap();
        assert_eq!(sim.domain.cells, [64, 32, 16]);
        let stats = run_until(&mut sim, 0.5);
        let peak = stats.iter().map(|s| s.particles).max().unwrap();
        (peak as f64, sim.liquid_volume(), liquid_centroid_x(&sim))
    };
    let (nb, nb_vol, nb_x) = run("nbflip");
    let (fl, fl_vol, fl_x) = run("flip");
    // The band is 3 cells of a pool 6 cells deep at this resolution, so nearly half the liquid is
    // inside it: measured 0.36 (24K vs 68K peak); the ratio falls as the resolution rises (0.18 at
    // the default 128, tested below).
    assert!(nb / fl <= 0.5, "particles nbflip {nb} vs flip {fl}");
    assert!(
        (nb_vol / fl_vol - 1.0).abs() < 0.05,
        "volume {nb_vol} vs {fl_vol}"
    );
    // The surge's centroid, relative to the domain's length.
    assert!((nb_x - fl_x).abs() < 0.05, "centroid x {nb_x} vs {fl_x}");
}

/// At the scene's default 128×64×32 the band is about a fifth of the liquid, so the issue's
/// "at most a quarter of flip's particles" is reachable there (measured 0.18: 98K vs 551K peak
/// over the first two frames; at 64×32×16, 0.36 over the first 0.5 s: 24K vs 68K). Two frames
/// only: a full-domain flip run at this size carries 600K particles, about 1 s per step.
#[test]
fn narrow_band_uses_under_a_quarter_of_full_flips_particles_at_the_default_resolution() {
    let peak = |method: &str| {
        let mut sim = Simulation::new(repo_scene(
            "dam_break.toml",
            &[&format!("solver.method={method}")],
        ))
        .unwrap();
        assert_eq!(sim.domain.cells, [128, 64, 32]);
        let stats = run_frames(&mut sim, 2);
        stats.iter().map(|s| s.particles).max().unwrap() as f64
    };
    let (nb, fl) = (peak("nbflip"), peak("flip"));
    assert!(nb / fl <= 0.25, "particles nbflip {nb} vs flip {fl}");
}

#[test]
fn narrow_band_holds_the_dam_break_volume_within_3_percent_with_the_controller() {
    // With the volume controller on, as the authors' framework runs by default; the method's own
    // drift is reported in the notes.
    let mut sim = Simulation::new(repo_scene(
        "dam_break.toml",
        &[
            "solver.method=nbflip",
            "domain.resolution=64",
            "solver.volume_correction=true",
        ],
    ))
    .unwrap();
    let v0 = sim.initial_volume;
    let stats = run_until(&mut sim, 2.0);
    let worst = stats
        .iter()
        .map(|s| (s.liquid_volume / v0 - 1.0).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.03, "worst volume error {worst:.4}");
    assert!(stats.iter().any(|s| s.max_speed > 1.0));
    assert!(all_finite(&sim));
}

/// A ball thrown down into a shallow pool: the impact throws spray.
const SPLASH: &str = r#"
    name = "splash"
    [domain]
    max = [1.0, 1.0, 1.0]
    resolution = 32
    [solver]
    method = "nbflip"
    [[liquid]]
    shape = "sphere"
    center = [0.5, 0.5, 0.5]
    radius = 0.15
    velocity = [0.0, -6.0, 0.0]
    [[liquid]]
    shape = "box"
    min = [0.0, 0.0, 0.0]
    max = [1.0, 0.15, 1.0]
"#;

#[test]
fn ballistic_particles_appear_expire_and_stay_out_of_the_liquid() {
    let life = 0.2;
    let mut sim = Simulation::new(scene(
        SPLASH,
        &[&format!("particles.ballistic_lifetime={life}")],
    ))
    .unwrap();
    let mut seen = 0usize;
    let mut born_and_gone = false;
    for _ in 0..((0.8 * sim.scene.time.fps) as u32) {
        let mut ok = true;
        sim.run_frame(|_| {}).unwrap();
        let p = sim.particles.as_ref().unwrap();
        let g = &sim.grid;
        seen = seen.max(p.spray.len());
        for i in 0..p.spray.len() {
            let l = p.spray.life[i];
            assert!(l > 0.0 && l <= life as f32, "lifetime left {l}");
            // Spray adds no liquid: where it is, the surface says air.
            let q = p.spray.pos[i];
            if let Some(s) = g.topology.slot(tile_of(cell_of(q))) {
                let d = Sampler::new(&g.phi, &g.topology, s).trilinear(q);
                ok &= d >= 0.0;
            }
        }
        assert!(
            ok,
            "a ballistic particle sits inside the liquid at t = {}",
            sim.time
        );
        born_and_gone |= seen > 0 && p.spray.len() < seen;
    }
    assert!(seen > 0, "no ballistic particle after the impact");
    assert!(
        born_and_gone,
        "ballistic particles never left (landed or expired)"
    );
}

#[test]
fn particle_output_is_bit_identical_with_one_and_two_threads() {
    let run = |threads: usize| {
        with_threads(threads, || {
            let mut sim = Simulation::new(repo_scene(
                "dam_break.toml",
                &["solver.method=nbflip", "domain.resolution=48"],
            ))
            .unwrap();
            run_frames(&mut sim, 6);
            let p = sim.particles.as_ref().unwrap();
            let mut bits: Vec<u32> = Vec::new();
            for b in &p.buckets {
                for i in 0..b.len() {
                    bits.extend(b.pos[i].iter().chain(b.vel[i].iter()).map(|v| v.to_bits()));
                }
            }
            bits.extend(p.spray.pos.iter().flatten().map(|v| v.to_bits()));
            bits.extend(sim.grid.phi.tiles().iter().flatten().map(|v| v.to_bits()));
            bits
        })
    };
    let a = run(1);
    let b = run(2);
    assert!(a.len() > 1000);
    assert!(a == b, "1 and 2 threads differ");
}

#[test]
fn liquid_on_a_thin_ledge_does_not_leak_through_it() {
    // A 2-cell-thick shelf under a block of water: the particle surface's mirror images across the
    // shelf must not reach its underside (they once did, and seeding then made that liquid real).
    let ledge = r#"
        name = "ledge"
        [domain]
        max = [1.0, 0.5, 0.5]
        resolution = 48
        [solver]
        method = "nbflip"
        [[liquid]]
        shape = "box"
        min = [0.2, 0.24, 0.1]
        max = [0.5, 0.34, 0.4]
        [[obstacle]]
        shape = "box"
        min = [0.1, 0.2, 0.0]
        max = [0.6, 0.24, 0.5]
    "#;
    let mut sim = Simulation::new(scene(ledge, &[])).unwrap();
    for _ in 0..3 {
        sim.run_frame(|_| {}).unwrap();
        let g = &sim.grid;
        let mut under = 0;
        for s in 0..g.topology.len() {
            let o = tile_origin(g.topology.coord(s));
            for n in g.topology.active_mask(s).iter_ones() {
                let x = sim
                    .domain
                    .transform
                    .voxel_center(exnb::grid::voxel_coord(o, n));
                // Under the shelf, away from its ends (where liquid may pour off later).
                if g.phi.tile(s)[n] < 0.0 && x[1] < 0.2 && (0.2..0.5).contains(&x[0]) {
                    under += 1;
                }
            }
        }
        assert_eq!(under, 0, "liquid under the shelf at t = {}", sim.time);
    }
}

/// NB-FLIP's particle surface must put a pool at rest where it is, wherever its surface falls
/// between cell centres, and hold it there (the volume controller off). Seeds fill a cut cell
/// only to its share of n, wall cells are read with the walls' Neumann clamp, and the particle
/// level set stays a distance on its air side. Measured: settled +0.8 / −0.6 / +0.1 %, creep
/// ≤ 0.2 % per second, 3–6 cm/s; before, the same pool settled 2.4 % low with its surface midway
/// between cell centres and crept up 1 %/s with it near one, at 5–10 cm/s.
#[test]
fn narrow_band_flip_keeps_a_pool_at_rest_level_wherever_its_surface_falls() {
    // 6.4, 6.7 and 7.0 cells of water: the surface 0.1 cells below, 0.2 above and 0.5 above a
    // plane of cell centres (midway between two); with both calibrations of the particle surface.
    for (surface, top) in ["half_cell", "none"]
        .into_iter()
        .flat_map(|s| [0.1, 0.1047, 0.1094].map(|t| (s, t)))
    {
        let level = format!("liquid.0.max=[0.6,{top},0.6]");
        let surf = format!("particles.surface=\"{surface}\"");
        let mut sim = Simulation::new(repo_scene(
            "still_pool.toml",
            &[
                "solver.method=nbflip",
                "solver.volume_correction=false",
                &level,
                &surf,
            ],
        ))
        .unwrap();
        let v0 = sim.initial_volume;
        let early = run_until(&mut sim, 0.4);
        let settled = sim.liquid_volume() / v0 - 1.0;
        let late = run_until(&mut sim, 0.6);
        let creep = sim.liquid_volume() / v0 - 1.0 - settled;
        let speed = late.iter().map(|s| s.max_speed).fold(0.0, f64::max);
        eprintln!(
            "{surface} top {top}: settled {settled:+.4}, creep {creep:+.4} in 0.6 s, late speed \
             {speed:.3} m/s, early speed {:.3}",
            early.iter().map(|s| s.max_speed).fold(0.0, f64::max)
        );
        assert!(
            settled.abs() < 0.015,
            "{surface} top {top}: settled {settled:+.4}"
        );
        assert!(
            creep.abs() < 0.003,
            "{surface} top {top}: creep {creep:+.4} in 0.6 s"
        );
        assert!(
            speed < 0.08,
            "{surface} top {top}: {speed:.3} m/s after 0.4 s at rest"
        );
    }
}

/// The price of the surface on its particles (`particles.surface = "none"`): the tighter ball
/// rounds convex features more. A 16-cell cube's first step (10 µs, so only the surface
/// reconstruction acts) measured −0.6 % with the default and −1.8 % with "none".
#[test]
fn the_surface_on_its_particles_rounds_a_cube_more() {
    let first_step = |surface: &str| {
        let surf = format!("particles.surface=\"{surface}\"");
        let o = [
            "solver.method=nbflip",
            "solver.volume_correction=false",
            &surf,
        ];
        let mut sim = Simulation::new(scene(BLOCK, &o)).unwrap();
        let v0 = sim.initial_volume;
        sim.step(1e-5);
        let d = sim.liquid_volume() / v0 - 1.0;
        eprintln!("cube, {surface}: first step {d:+.4}");
        d
    };
    let (wide, tight) = (first_step("half_cell"), first_step("none"));
    assert!(wide.abs() < 0.01, "half_cell: {wide:+.4}");
    assert!(
        tight < wide && tight > -0.03,
        "none: {tight:+.4} vs {wide:+.4}"
    );
}

#[test]
fn a_full_flip_pool_at_rest_keeps_its_particle_count() {
    // Resampling refills cells short of n; a cell short only because particles drifted to a
    // neighbour (which keeps its surplus, up to 2n) has no hole for a seed. Seeded anyway, the
    // count crept up by 9.8 % in 0.6 s here and kept rising, and position correction spread the
    // surplus out. Measured now: 48351 -> 48354 -> 48354 particles.
    let mut sim = Simulation::new(repo_scene(
        "still_pool.toml",
        &["solver.method=flip", "solver.volume_correction=false"],
    ))
    .unwrap();
    let count = |sim: &Simulation| sim.particles.as_ref().unwrap().liquid_count() as f64;
    run_frames(&mut sim, 1);
    let n0 = count(&sim);
    run_until(&mut sim, 0.3);
    let n1 = count(&sim);
    run_until(&mut sim, 0.3);
    let n2 = count(&sim);
    eprintln!("particles {n0} -> {n1} -> {n2}");
    assert!(
        n2 / n0 - 1.0 < 0.01,
        "count grew {:+.2} %",
        100.0 * (n2 / n0 - 1.0)
    );
    assert!(
        (n2 - n1) / n0 < 0.003,
        "count still growing: {:+.2} % in the last 0.3 s",
        100.0 * (n2 - n1) / n0
    );
}
