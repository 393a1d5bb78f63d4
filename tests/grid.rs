//! The sparse grid: activation and release, neighbour access across tile faces, thread-count
//! determinism, and memory that follows the liquid rather than the nominal domain.

mod common;

use common::*;
use exnb::grid::{tile_origin, Coord, Field, Mask, Topology};
use exnb::sim::Simulation;

/// A deterministic pseudo-random value per voxel.
fn hash(v: Coord) -> f32 {
    let mut x = (v[0] as u32).wrapping_mul(73856093)
        ^ (v[1] as u32).wrapping_mul(19349663)
        ^ (v[2] as u32).wrapping_mul(83492791);
    x ^= x >> 13;
    x = x.wrapping_mul(0x5bd1e995);
    (x >> 8) as f32 / (1u32 << 24) as f32
}

#[test]
fn neighbourhood_reads_equal_hashed_reads_everywhere() {
    // A ragged set of tiles with holes, including negative coordinates.
    let tiles: Vec<Coord> = (-2..3)
        .flat_map(|x| (-2..2).flat_map(move |y| (-1..2).map(move |z| [x, y, z])))
        .filter(|t| hash(*t) < 0.7)
        .collect();
    let topo = Topology::from_tiles(tiles.clone());
    let mut f = Field::new(&topo, -3.5f32);
    for s in 0..topo.len() {
        let o = tile_origin(topo.coord(s));
        for (n, v) in f.tile_mut(s).iter_mut().enumerate() {
            *v = hash(exnb::grid::voxel_coord(o, n));
        }
    }
    let mut checked = 0;
    for s in 0..topo.len() {
        let nb = f.neighborhood(&topo, s);
        let o = tile_origin(topo.coord(s));
        for x in -8..16 {
            for y in -8..16 {
                for z in -8..16 {
                    let g = [o[0] + x, o[1] + y, o[2] + z];
                    assert_eq!(
                        nb.at(x, y, z),
                        f.get(&topo, g),
                        "slot {s} local {x},{y},{z}"
                    );
                    checked += 1;
                }
            }
        }
    }
    assert_eq!(checked, topo.len() * 24 * 24 * 24);
    // Missing tiles read as the background.
    assert_eq!(f.get(&topo, [1000, 0, 0]), -3.5);
}

#[test]
fn activation_keeps_values_and_release_frees_memory() {
    let topo = Topology::from_tiles((0..10).map(|x| [x, 0, 0]));
    let mut f = Field::new(&topo, 0.0f32);
    for s in 0..topo.len() {
        f.tile_mut(s)[5] = s as f32 + 1.0;
    }
    let before = f.memory().bytes;
    // Keep tiles 0..5, release 5..10, activate three new tiles.
    let keep: Vec<Coord> = (0..5)
        .map(|x| [x, 0, 0])
        .chain((0..3).map(|z| [0, 0, z + 7]))
        .collect();
    let (next, remap) = topo.rebuild(keep, |_| Mask::FULL);
    f.remap(&remap);
    assert_eq!(next.len(), 8);
    assert_eq!(remap.new_slots().count(), 3);
    for x in 0..5 {
        assert_eq!(f.get(&next, [x * 8, 0, 5]), x as f32 + 1.0);
    }
    for x in 5..10 {
        assert!(!next.contains([x, 0, 0]));
        assert_eq!(f.get(&next, [x * 8, 0, 5]), 0.0);
    }
    assert_eq!(f.get(&next, [0, 0, 7 * 8 + 5]), 0.0); // new tile at background
    assert!(f.memory().bytes < before);
    assert_eq!(next.active_voxels(), 8 * 512);
}

#[test]
fn active_tiles_follow_a_falling_drop() {
    let toml = r#"
        name = "drop"
        [domain]
        max = [1.0, 1.0, 1.0]
        resolution = 64
        [time]
        fps = 50.0
        [[liquid]]
        shape = "sphere"
        center = [0.5, 0.8, 0.5]
        radius = 0.08
        velocity = [0.0, -2.0, 0.0]
    "#;
    let mut sim = Simulation::new(scene(toml, &["solver.method=levelset"])).unwrap();
    let tiles_at_start: Vec<Coord> = sim.grid.topology.coords().to_vec();
    let top_start = tiles_at_start.iter().map(|t| t[1]).max().unwrap();
    run_frames(&mut sim, 10); // 0.2 s: the drop falls about 0.6 m
    let coords = sim.grid.topology.coords();
    let top_now = coords.iter().map(|t| t[1]).max().unwrap();
    let bottom_now = coords.iter().map(|t| t[1]).min().unwrap();
    let bottom_start = tiles_at_start.iter().map(|t| t[1]).min().unwrap();
    // Tiles were released above and activated below.
    assert!(top_now < top_start, "top tile {top_now} vs {top_start}");
    assert!(
        bottom_now < bottom_start,
        "bottom tile {bottom_now} vs {bottom_start}"
    );
    // And the count stays that of a drop, not of a column.
    assert!(
        coords.len() <= tiles_at_start.len() * 2,
        "{} tiles",
        coords.len()
    );
}

fn fields_bits(sim: &Simulation) -> Vec<u32> {
    let g = &sim.grid;
    let mut v: Vec<u32> = g
        .phi
        .tiles()
        .iter()
        .flatten()
        .map(|x| x.to_bits())
        .collect();
    for f in &g.vel {
        v.extend(f.tiles().iter().flatten().map(|x| x.to_bits()));
    }
    v.extend(g.pressure.tiles().iter().flatten().map(|x| x.to_bits()));
    v
}

#[test]
fn results_are_bit_identical_whatever_the_thread_count() {
    let run = |threads: usize| {
        with_threads(threads, || {
            let sc = repo_scene(
                "dam_break.toml",
                &["domain.resolution=48", "solver.method=levelset"],
            );
            let mut sim = Simulation::new(sc).unwrap();
            let stats = run_frames(&mut sim, 4);
            let energy: Vec<u64> = stats.iter().map(|s| s.kinetic_energy.to_bits()).collect();
            (
                sim.grid.topology.coords().to_vec(),
                fields_bits(&sim),
                energy,
            )
        })
    };
    let one = run(1);
    let two = run(2);
    let three = run(3);
    assert!(!one.2.is_empty());
    assert_eq!(one.0, two.0, "topology differs between 1 and 2 threads");
    assert!(
        one.1 == two.1,
        "field values differ between 1 and 2 threads"
    );
    assert_eq!(
        one.2, two.2,
        "kinetic energy differs between 1 and 2 threads"
    );
    assert!(one.1 == three.1 && one.2 == three.2, "3 threads differ");
}

#[test]
fn a_small_drop_in_a_4096_cubed_domain_costs_what_the_drop_costs() {
    // h = 1/4096 m; a sphere of radius 16 voxels.
    let toml = r#"
        name = "tiny_drop"
        [domain]
        max = [1.0, 1.0, 1.0]
        resolution = 4096
        [[liquid]]
        shape = "sphere"
        center = [0.5, 0.5, 0.5]
        radius = 0.00390625
    "#;
    let mut sim = Simulation::new(scene(toml, &[])).unwrap();
    assert_eq!(sim.domain.cells, [4096, 4096, 4096]);
    let mib = |b: usize| b as f64 / (1024.0 * 1024.0);
    let start = sim.grid.memory_bytes();
    assert!(mib(start) < 16.0, "{:.2} MiB at the start", mib(start));
    let stats = run_frames(&mut sim, 1);
    assert!(stats.len() >= 2);
    for s in &stats {
        assert!(
            (s.memory_bytes as f64) < 16.0 * 1024.0 * 1024.0,
            "{:.2} MiB at step {}",
            mib(s.memory_bytes as usize),
            s.step
        );
        // The accounting covers the active tiles only: ~2 KiB per tile per channel at most.
        assert!(s.active_tiles < 2000, "{} tiles", s.active_tiles);
    }
    let v0 = sim.initial_volume;
    let exact = 4.0 / 3.0 * std::f64::consts::PI * 0.00390625f64.powi(3);
    assert!((v0 / exact - 1.0).abs() < 0.02, "volume {v0} vs {exact}");
}
