//! The step rule for production shots: a floor on the step (`time.max_substeps`) that one fast
//! jet cannot push the whole shot below, liquid faster than the CFL number then followed by the
//! grid's tiles and the particles' substeps, and every step reporting what set it and how far
//! its liquid travelled.

mod common;

use common::*;
use exnb::sim::stats::{StepRule, StepStats};
use exnb::sim::Simulation;

/// A ball of radius 0.15 m thrown along +x at 12 m/s without gravity, in a 2 × 1 × 1 m box of
/// 1/64 m cells: uniform translation, so its volume and its centroid's path (x = 0.3 + 12 t) are
/// known exactly.
const JET: &str = r#"
    name = "jet"
    [domain]
    max = [2.0, 1.0, 1.0]
    resolution = 128
    [physics]
    gravity = [0.0, 0.0, 0.0]
    [time]
    fps = 30.0
    max_dt = 1.0
    [solver]
    cfl = 2.0
    volume_correction = false
    [[liquid]]
    shape = "sphere"
    center = [0.3, 0.5, 0.5]
    radius = 0.15
    velocity = [12.0, 0.0, 0.0]
"#;

/// The liquid's centroid x (m), from the cell fractions of the level set.
fn centroid_x(sim: &Simulation) -> f64 {
    let g = &sim.grid;
    let h = sim.domain.h();
    let (mut v, mut vx) = (0.0f64, 0.0f64);
    for s in 0..g.topology.len() {
        let o = exnb::grid::tile_origin(g.topology.coord(s));
        let mask = g.topology.active_mask(s);
        for (n, c) in exnb::grid::tile_voxels(o) {
            if !mask.get(n) {
                continue;
            }
            let f = exnb::levelset::cell_fraction(g.phi.tile(s)[n], h as f32) as f64;
            v += f;
            vx += f * sim.domain.transform.voxel_center(c)[0];
        }
    }
    vx / v
}

/// At CFL 2 the ball would take 48 steps a frame; with a floor of 4 it takes 4, each carrying it
/// 6.4 cells (more than the band reaches past the surface, so only the tiles added ahead of fast
/// liquid keep its front), and it arrives where and as large as it should in every method.
#[test]
fn a_floor_on_the_step_carries_a_fast_ball_on_its_path() {
    for method in ["levelset", "nbflip", "exnb"] {
        let m = format!("solver.method={method}");
        let mut sim = Simulation::new(scene(JET, &[&m, "time.max_substeps=4"])).unwrap();
        let v0 = sim.initial_volume;
        let x0 = centroid_x(&sim);
        let stats: Vec<StepStats> = run_frames(&mut sim, 1);
        assert!(all_finite(&sim), "{method}");
        assert_eq!(
            stats.len(),
            4,
            "{method}: steps in a frame with max_substeps 4"
        );
        for s in &stats {
            assert_eq!(s.limited_by, StepRule::Floor, "{method}: step {}", s.step);
            // 12 m/s over 1/120 s in 1/64 m cells.
            assert!(
                (s.max_local_cfl - 6.4).abs() < 0.6,
                "{method}: local CFL {}",
                s.max_local_cfl
            );
            assert!(
                s.over_cfl > 0.95,
                "{method}: over-CFL fraction {}",
                s.over_cfl
            );
        }
        if method != "levelset" {
            // 6.4 cells a step in substeps of at most one cell (EXNB-FLIP's ball is cold until
            // its heat seeds particles: none to move).
            let cold = |n: u32| method == "exnb" && n == 0;
            assert!(
                stats
                    .iter()
                    .all(|s| (7..=9).contains(&s.particle_substeps) || cold(s.particle_substeps)),
                "{method}: substeps {:?}",
                stats
                    .iter()
                    .map(|s| s.particle_substeps)
                    .collect::<Vec<_>>()
            );
        }
        let moved = centroid_x(&sim) - x0;
        let exact = 12.0 / 30.0;
        let h = sim.domain.h();
        assert!(
            (moved - exact).abs() < 0.5 * h,
            "{method}: the ball moved {moved} m, not {exact} m"
        );
        // Without the controller (off here): the level set −1.3 %, nbflip +0.7 %, exnb +3.5 %
        // (its ball heats after the first long step and turns to particles, whose seeds are
        // snapped to the surface; at CFL 2 it stays cold, −0.1 %).
        let r = sim.liquid_volume() / v0;
        assert!(
            (r - 1.0).abs() < 0.04,
            "{method}: volume ratio {r} after a frame at 6.4 cells a step"
        );
    }
}

/// Without a floor the same ball takes the CFL number's steps: 2 cells a step (13 a frame), none
/// over it.
#[test]
fn without_a_floor_the_cfl_number_sets_every_step() {
    let mut sim = Simulation::new(scene(
        JET,
        &["solver.method=levelset", "time.max_substeps=0"],
    ))
    .unwrap();
    let stats = run_frames(&mut sim, 1);
    assert!(stats.len() >= 13, "{} steps", stats.len());
    for s in &stats {
        assert!(
            matches!(s.limited_by, StepRule::Cfl | StepRule::FrameEnd),
            "step {}: {:?}",
            s.step,
            s.limited_by
        );
        assert!(
            s.max_local_cfl <= 2.0 + 1e-6,
            "local CFL {}",
            s.max_local_cfl
        );
        assert_eq!(s.over_cfl, 0.0);
    }
}
