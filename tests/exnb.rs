//! EXNB-FLIP: the heat function, its propagation, θ, the blended surface, and the particle
//! economy against NB-FLIP.

mod common;

use common::*;
use exnb::grid::{tile_origin, Field, Sampler};
use exnb::sim::Simulation;
use exnb::transition;

/// Largest value of a field over the active voxels.
fn field_max(sim: &Simulation, f: &Field<f32>) -> f32 {
    let t = &sim.grid.topology;
    (0..t.len())
        .flat_map(|s| t.active_mask(s).iter_ones().map(move |n| (s, n)))
        .map(|(s, n)| f.tile(s)[n])
        .fold(f32::NEG_INFINITY, f32::max)
}

/// (slot, voxel, cell) of every active liquid cell within one cell of the surface.
fn surface_cells(sim: &Simulation) -> Vec<(usize, usize, [i32; 3])> {
    let g = &sim.grid;
    let h = sim.domain.h() as f32;
    let mut out = Vec::new();
    for s in 0..g.topology.len() {
        let o = tile_origin(g.topology.coord(s));
        for n in g.topology.active_mask(s).iter_ones() {
            let p = g.phi.tile(s)[n];
            if p < 0.0 && p >= -h {
                out.push((s, n, exnb::grid::voxel_coord(o, n)));
            }
        }
    }
    out
}

const FALLING_BOX: &str = r#"
    name = "falling_box"
    [domain]
    max = [1.0, 1.0, 1.0]
    resolution = 48
    [solver]
    method = "exnb"
    [[liquid]]
    shape = "box"
    min = [0.3, 0.5, 0.3]
    max = [0.7, 0.8, 0.7]
    velocity = [0.0, -1.0, 0.0]
"#;

#[test]
fn a_falling_block_makes_no_motion_heat() {
    // Geometry heat off: only the velocity high-pass could light anything up, and a uniformly
    // translating (free-falling) block has no velocity detail.
    let mut sim = Simulation::new(scene(FALLING_BOX, &["exnb.amp_geometry=0"])).unwrap();
    for _ in 0..4 {
        sim.step(1.0 / 120.0);
    }
    let g = &sim.grid;
    let q = transition::velocity_highpass(&g.topology, &sim.domain, &g.vel, 1.0);
    let worst = surface_cells(&sim)
        .iter()
        .map(|&(s, n, _)| q.tile(s)[n])
        .fold(0.0f32, f32::max);
    // Motion heat needs A_u |q| > T_u, i.e. |q| > 0.04 m/s; measured 0.006 m/s (0.6 % of the
    // speed, from the projection at the free surface and the volume controller's divergence,
    // which restores the block's discretised volume within a few steps).
    assert!(worst < 0.01, "|q| = {worst} m/s on a translating block");
    let speed = exnb::velocity::max_liquid_speed(&g.topology, &g.phi, &g.vel);
    assert!(speed > 1.0, "the block is not moving: {speed}");
    assert_eq!(sim.particles.as_ref().unwrap().liquid_count(), 0);
    assert_eq!(field_max(&sim, sim.theta().unwrap()), 0.0);
}

#[test]
fn a_cube_corner_lights_up_and_a_flat_pool_does_not() {
    // Figure 5: the pseudo-curvature responds to corners, not to flat faces.
    let sim = Simulation::new(scene(FALLING_BOX, &["solver.method=levelset"])).unwrap();
    let h = sim.domain.h() as f32;
    let c = transition::pseudo_curvature(&sim.grid.topology, &sim.domain, &sim.grid.phi, 1.0);
    let cells = surface_cells(&sim);
    // Box cells span [0.3, 0.7]·48 = [14.4, 33.6] in x and z, [24, 38.4] in y: cell 14 is the
    // first inside in x and z, cell 37 the last inside in y.
    let corner = cells
        .iter()
        .filter(|(_, _, c)| c[0] == 14 && c[1] == 37 && c[2] == 14)
        .map(|&(s, n, _)| c.tile(s)[n].abs() / h)
        .next()
        .expect("the corner cell is a surface cell");
    let face = cells
        .iter()
        .filter(|(_, _, c)| c[0] == 24 && c[1] == 37 && c[2] == 24)
        .map(|&(s, n, _)| c.tile(s)[n].abs() / h)
        .next()
        .expect("the top face's centre is a surface cell");
    // Geometric heat is A_g |c|/h − T_g = 5 |c|/h − 1: positive at the corner, zero on the face.
    assert!(5.0 * corner - 1.0 > 0.0, "corner |c|/h = {corner}");
    assert!(face < 1e-3, "flat face |c|/h = {face}");

    let pool = Simulation::new(repo_scene("still_pool.toml", &["solver.method=levelset"])).unwrap();
    let c = transition::pseudo_curvature(&pool.grid.topology, &pool.domain, &pool.grid.phi, 1.0);
    let cells = surface_cells(&pool);
    assert!(!cells.is_empty());
    let worst = cells
        .iter()
        .map(|&(s, n, _)| c.tile(s)[n].abs() / pool.domain.h() as f32)
        .fold(0.0f32, f32::max);
    // Reads beyond the walls are clamped, so the flat pool is flat up to the walls too.
    assert!(worst < 1e-3, "flat pool |c|/h = {worst}");
}

#[test]
fn a_still_pool_cools_to_a_pure_level_set() {
    let mut sim = Simulation::new(repo_scene("still_pool.toml", &["solver.method=exnb"])).unwrap();
    run_until(&mut sim, 0.5);
    assert_eq!(sim.particles.as_ref().unwrap().liquid_count(), 0);
    assert_eq!(field_max(&sim, sim.theta().unwrap()), 0.0);
}

/// Fractions of the liquid particles whose φ lies within 0.02 cells of the particles' surface
/// layer (φ = −½h), and strictly between it and 0.75 cells below the surface.
fn seed_layers(sim: &Simulation) -> (f64, f64) {
    let (g, h) = (&sim.grid, sim.domain.h() as f32);
    let (mut on, mut between, mut all) = (0usize, 0usize, 0usize);
    for (s, b) in sim.particles.as_ref().unwrap().buckets.iter().enumerate() {
        let ph = Sampler::new(&g.phi, &g.topology, s);
        for &p in &b.pos {
            let d = ph.trilinear(p) / h;
            all += 1;
            if (d + 0.5).abs() < 0.02 {
                on += 1;
            } else if d > -0.73 && d < -0.52 {
                between += 1;
            }
        }
    }
    assert!(all > 0, "no particles were seeded");
    (on as f64 / all as f64, between as f64 / all as f64)
}

#[test]
fn seeds_near_the_surface_snap_onto_the_particle_layer() {
    // The block's edges and corners are hot from the start (pseudo-curvature), so the first
    // seeding fills them, from the surface layer down. Algorithm 2 snaps seeds within 0.75Δx of
    // the surface onto it; here onto φ = −½h, where the particle surface puts it back at 0.
    let snapped = Simulation::new(scene(FALLING_BOX, &[])).unwrap();
    let plain = Simulation::new(scene(FALLING_BOX, &["exnb.snap_distance=0"])).unwrap();
    let (on, between) = seed_layers(&snapped);
    let (on0, between0) = seed_layers(&plain);
    // Unsnapped, an eighth of the particles lie in that shell and 1 % on the layer; snapped, the
    // shell is emptied onto the layer. Measured: unsnapped 1.3 % on, 13.2 % between; snapped
    // 15.7 % on, 0.02 % between (seeds whose layer lies in the next tile stop at the tile's
    // face).
    assert!(
        between0 > 0.05 && on0 < 0.03,
        "unsnapped: {on0:.3} on, {between0:.3} between"
    );
    assert!(
        between < 0.05 * between0,
        "snapped: {between:.4} still between"
    );
    assert!(on > 0.8 * between0, "snapped: only {on:.3} on the layer");
}

/// The dam break at 64×32×16 with EXNB-FLIP after `frames` frames, with overrides.
fn dam_break(overrides: &[&str], frames: u32) -> (Simulation, Vec<exnb::sim::stats::StepStats>) {
    let mut o = vec!["domain.resolution=64"];
    o.extend_from_slice(overrides);
    let mut sim = Simulation::new(repo_scene("dam_break.toml", &o)).unwrap();
    let stats = run_frames(&mut sim, frames);
    (sim, stats)
}

#[test]
fn theta_is_a_fraction_and_the_blended_surface_stays_a_distance() {
    let (mut sim, _) = dam_break(&["solver.method=exnb"], 12);
    let h = sim.domain.h() as f32;
    let mut worst_jump = 0.0f32;
    let mut fractions = Vec::new();
    for _ in 0..10 {
        let before = sim.grid.phi.clone();
        let theta_before = sim.theta().unwrap().clone();
        let topo_before = sim.grid.topology.clone();
        let dt = sim.choose_dt().max(1e-4);
        sim.step(dt);
        let g = &sim.grid;
        let theta = sim.theta().unwrap();
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for s in 0..g.topology.len() {
            for n in g.topology.active_mask(s).iter_ones() {
                lo = lo.min(theta.tile(s)[n]);
                hi = hi.max(theta.tile(s)[n]);
            }
        }
        assert!(lo >= 0.0 && hi <= 1.0, "θ in [{lo}, {hi}]");
        assert!(hi > 0.0, "no particle region in a dam break");
        // |∇φ| by central differences at cells near the surface, away from walls.
        let (mut good, mut all) = (0usize, 0usize);
        for (_, _, c) in surface_cells(&sim) {
            if (0..3).any(|a| c[a] < 2 || c[a] >= sim.domain.cells[a] - 2) {
                continue;
            }
            let mut sq = 0.0f32;
            for a in 0..3 {
                let (mut lo_c, mut hi_c) = (c, c);
                lo_c[a] -= 1;
                hi_c[a] += 1;
                let d = (g.phi.get(&g.topology, hi_c) - g.phi.get(&g.topology, lo_c)) / (2.0 * h);
                sq += d * d;
            }
            all += 1;
            good += (0.8..=1.2).contains(&sq.sqrt()) as usize;
        }
        fractions.push(good as f64 / all as f64);
        // Where θ changed, the surface moved no more than the flow can carry it in one step.
        let reach = (sim.scene.solver.cfl as f32 + 1.0) * h;
        for s in 0..g.topology.len() {
            let o = tile_origin(g.topology.coord(s));
            for n in g.topology.active_mask(s).iter_ones() {
                let c = exnb::grid::voxel_coord(o, n);
                let (now, was) = (g.phi.tile(s)[n], before.get(&topo_before, c));
                let th_was = theta_before.get(&topo_before, c);
                if (theta.tile(s)[n] - th_was).abs() > 0.2 && now.abs() < h {
                    worst_jump = worst_jump.max((now - was).abs() / reach);
                }
            }
        }
    }
    let mean = fractions.iter().sum::<f64>() / fractions.len() as f64;
    assert!(
        mean > 0.85,
        "near-surface |∇φ| in [0.8, 1.2] at {mean:.3} of cells"
    );
    assert!(
        worst_jump <= 1.0,
        "the surface jumped {worst_jump:.2} reaches where θ changed"
    );
}

#[test]
fn zero_amplification_is_the_level_set_method() {
    let (a, sa) = dam_break(
        &[
            "solver.method=exnb",
            "exnb.amp_velocity=0",
            "exnb.amp_geometry=0",
        ],
        6,
    );
    // exnb advects its cold level set with `exnb.cold_advection` (MacCormack by default).
    let (b, sb) = dam_break(
        &[
            "solver.method=levelset",
            "solver.levelset_advection=\"maccormack\"",
        ],
        6,
    );
    assert_eq!(a.particles.as_ref().unwrap().liquid_count(), 0);
    assert_eq!(sa.len(), sb.len(), "different step counts");
    for (x, y) in sa.iter().zip(&sb) {
        assert!(
            (x.liquid_volume / y.liquid_volume - 1.0).abs() < 1e-4,
            "volume {} vs {}",
            x.liquid_volume,
            y.liquid_volume
        );
    }
    let h = a.domain.h() as f32;
    let mut worst = 0.0f32;
    for (_, _, c) in surface_cells(&b) {
        let d = (a.grid.phi.get(&a.grid.topology, c) - b.grid.phi.get(&b.grid.topology, c)).abs();
        worst = worst.max(d / h);
    }
    assert!(worst < 0.01, "surfaces differ by {worst} cells");
}

#[test]
fn zero_thresholds_give_the_narrow_band_particles() {
    let count = |s: &Simulation| s.particles.as_ref().unwrap().liquid_count() as f64;
    // Late enough that the whole pool moves: with zero thresholds any motion or curvature heats,
    // but liquid that is exactly at rest still has none.
    let (a, _) = dam_break(
        &[
            "solver.method=exnb",
            "exnb.threshold_velocity=0",
            "exnb.threshold_geometry=0",
        ],
        20,
    );
    let (b, _) = dam_break(&["solver.method=nbflip"], 20);
    let (c, _) = dam_break(&["solver.method=exnb"], 20);
    // Measured +11 %: exnb fills a cell joining its particle region up to the surface, as at the
    // start, where nbflip leaves its surface layer to the particles advected into it.
    assert!(
        (count(&a) / count(&b) - 1.0).abs() < 0.15,
        "exnb with zero thresholds {} vs nbflip {}",
        count(&a),
        count(&b)
    );
    assert!(
        count(&c) < 0.8 * count(&b),
        "exnb {} vs nbflip {}",
        count(&c),
        count(&b)
    );
}

// Fewer particles than NB-FLIP on the paper scenes: tests/validation.rs
// `paper_scenes_volume_and_particle_economy` (its runs also measure every method's volume).

#[test]
fn exnb_output_is_bit_identical_with_one_and_two_threads() {
    let run = |threads: usize| {
        with_threads(threads, || {
            let (sim, _) = dam_break(&["solver.method=exnb", "domain.resolution=48"], 6);
            let p = sim.particles.as_ref().unwrap();
            let mut bits: Vec<u32> = Vec::new();
            for b in &p.buckets {
                for i in 0..b.len() {
                    bits.extend(b.pos[i].iter().map(|v| v.to_bits()));
                    bits.push(b.heat[i].to_bits());
                }
            }
            bits.extend(
                sim.theta()
                    .unwrap()
                    .tiles()
                    .iter()
                    .flatten()
                    .map(|v| v.to_bits()),
            );
            bits.extend(sim.grid.phi.tiles().iter().flatten().map(|v| v.to_bits()));
            bits
        })
    };
    let a = run(1);
    assert!(a.len() > 1000);
    assert!(a == run(2), "1 and 2 threads differ");
}
