//! The pressure solve: second-order accuracy of the ghost-fluid free surface against a manufactured
//! solution, exact hydrostatics around obstacles, agreement of every solver, and multigrid
//! iteration counts that do not grow with resolution.

mod common;

use common::*;
use exnb::grid::{tile_origin, tile_voxels, Coord, Field, Topology};
use exnb::pressure::{
    max_abs, pcg_refined, Direct, Jacobi, Mic0, Multigrid, MultigridParams, Poisson,
};
use exnb::scene::Scene;
use exnb::sim::Simulation;
use exnb::solids::face_weights;

/// The liquid region: an ellipsoid tilted against the grid, ψ < 0 inside.
fn psi(p: [f64; 3]) -> f64 {
    let (c, s) = (0.8f64.cos(), 0.8f64.sin());
    let x = c * p[0] - s * p[1];
    let y = s * p[0] + c * p[1];
    (x / 0.8).powi(2) + (y / 0.55).powi(2) + (p[2] / 0.65).powi(2) - 1.0
}

/// The exact pressure: zero on the free surface ψ = 0, smooth inside.
fn exact(p: [f64; 3]) -> f64 {
    psi(p) * (2.0 + (1.3 * p[0]).cos() * (0.7 * p[2]).sin())
}

/// ∇² of `exact`, by central differences of a much finer step (the function is smooth).
fn laplacian(p: [f64; 3]) -> f64 {
    let e = 1e-4;
    let mut sum = 0.0;
    for a in 0..3 {
        let mut lo = p;
        let mut hi = p;
        lo[a] -= e;
        hi[a] += e;
        sum += exact(hi) - 2.0 * exact(p) + exact(lo);
    }
    sum / (e * e)
}

/// Solves ∇²p = f on the ellipsoid with p = 0 on its surface at `n` cells across [-1, 1]³ and
/// returns the max-norm error at the liquid cell centres.
fn manufactured_error(n: i64) -> (f64, f64) {
    let scene = Scene::parse(
        "name = \"mms\"\n[domain]\nmin = [-1.0, -1.0, -1.0]\nmax = [1.0, 1.0, 1.0]\n",
        "<mms>",
        &[format!("domain.resolution={n}")],
    )
    .unwrap();
    let domain = scene.domain;
    let h = domain.h();
    let tiles: Vec<Coord> = (0..domain.cells[0] / 8)
        .flat_map(|x| {
            (0..domain.cells[1] / 8)
                .flat_map(move |y| (0..domain.cells[2] / 8).map(move |z| [x, y, z]))
        })
        .collect();
    let topo = Topology::from_tiles(tiles);
    let mut phi = Field::new(&topo, 1.0f32);
    for s in 0..topo.len() {
        let o = tile_origin(topo.coord(s));
        for (k, v) in phi.tile_mut(s).iter_mut().enumerate() {
            *v = psi(domain.transform.voxel_center(exnb::grid::voxel_coord(o, k))) as f32;
        }
    }
    let w = face_weights(&domain, &topo, None);
    let op = Poisson::assemble(&topo, &phi, w);
    // A P = Σ w (P_i − P_j) ≈ −h² ∇²p.
    let mut b = Field::new(&topo, 0.0f32);
    for s in 0..topo.len() {
        let o = tile_origin(topo.coord(s));
        for (k, c) in tile_voxels(o) {
            if op.diag.tile(s)[k] > 0.0 {
                let p = domain.transform.voxel_center(c);
                b.tile_mut(s)[k] = (-h * h * laplacian(p)) as f32;
            }
        }
    }
    let mut x = Field::new(&topo, 0.0f32);
    let mg = Multigrid::new(&topo, &op, MultigridParams::default());
    let info = pcg_refined(&topo, &op, &b, &mut x, &mg, 1e-9, 400);
    assert!(info.converged, "{n}: solve stopped at {}", info.residual);
    let mut err = 0.0f64;
    let mut sq = 0.0f64;
    let mut count = 0usize;
    for s in 0..topo.len() {
        let o = tile_origin(topo.coord(s));
        for (k, c) in tile_voxels(o) {
            if op.diag.tile(s)[k] > 0.0 {
                let p = domain.transform.voxel_center(c);
                let e = (x.tile(s)[k] as f64 - exact(p)).abs();
                err = err.max(e);
                sq += e * e;
                count += 1;
            }
        }
    }
    (err, (sq / count as f64).sqrt())
}

/// The error on a tilted ellipsoid falls at second order. Measured (32, 64, 128 cells): RMS error
/// orders 1.99 and 2.00; the max-norm order fluctuates between 1.7 and 2.0 from one triple of
/// resolutions to the next (how the grid cuts the surface changes), so the max norm is checked by
/// its least-squares slope over the three.
#[test]
fn ghost_fluid_free_surface_is_second_order() {
    let sizes = [32i64, 64, 128];
    let e: Vec<(f64, f64)> = sizes.iter().map(|&n| manufactured_error(n)).collect();
    let rms_orders = [(e[0].1 / e[1].1).log2(), (e[1].1 / e[2].1).log2()];
    let max_slope = (e[0].0 / e[2].0).log2() / 2.0;
    eprintln!("errors (max, rms) {e:?}; rms orders {rms_orders:?}; max-norm slope {max_slope:.2}");
    assert!(
        rms_orders.iter().all(|&o| o >= 1.8),
        "rms orders {rms_orders:?}"
    );
    assert!(max_slope >= 1.8, "max-norm slope {max_slope:.2}");
}

const STILL_WITH_OBSTACLES: &str = r#"
    name = "still_obstacles"
    [domain]
    max = [0.5, 0.5, 0.5]
    resolution = 32
    ceiling = true
    [time]
    fps = 30.0
    [[liquid]]
    shape = "box"
    min = [-0.1, -0.1, -0.1]
    max = [0.6, 0.31, 0.6]
    [[obstacle]]
    shape = "sphere"
    center = [0.2, 0.3, 0.25]
    radius = 0.09
    [[obstacle]]
    shape = "box"
    min = [0.3, -0.1, 0.1]
    max = [0.41, 0.12, 0.33]
    [[obstacle]]
    shape = "cylinder"
    from = [0.12, -0.1, 0.38]
    to = [0.12, 0.45, 0.38]
    radius = 0.03
"#;

#[test]
fn still_water_around_obstacles_is_hydrostatic() {
    let mut sim =
        Simulation::new(scene(STILL_WITH_OBSTACLES, &["solver.method=levelset"])).unwrap();
    assert!(sim.grid.solid.is_some());
    let stats = run_until(&mut sim, 1.0);
    let worst = stats.iter().map(|s| s.max_speed).fold(0.0, f64::max);
    assert!(worst < 1e-4, "spurious speed {worst:.3e} m/s");
    // p = ρ g (y_s − y) in every liquid cell that is not inside an obstacle.
    let g = &sim.grid;
    let (rho, grav, ys) = (1000.0, 9.8, 0.31);
    let mut checked = 0;
    let mut worst_p = 0.0f64;
    for s in 0..g.topology.len() {
        let o = tile_origin(g.topology.coord(s));
        let nodes = g.solid.as_ref().unwrap().neighborhood(&g.topology, s);
        for k in g.topology.active_mask(s).iter_ones() {
            if g.phi.tile(s)[k] >= 0.0 || exnb::levelset::cell_in_solid(&nodes, k) {
                continue;
            }
            let y = sim
                .domain
                .transform
                .voxel_center(exnb::grid::voxel_coord(o, k))[1];
            let expect = rho * grav * (ys - y);
            worst_p = worst_p.max((g.pressure.tile(s)[k] as f64 - expect).abs());
            checked += 1;
        }
    }
    assert!(checked > 5000, "{checked} cells");
    // Relative to the pressure at the floor.
    assert!(
        worst_p < 1e-3 * rho * grav * ys,
        "pressure off by {worst_p:.3} Pa"
    );
}

/// A dam-break projection problem at a small resolution.
fn dam_problem() -> (Topology, Poisson, Field<f32>) {
    let (_, topo, op, b) = exnb::bench::pressure::dam_problem(40, 0.25);
    (topo, op, b)
}

#[test]
fn every_solver_agrees_with_the_direct_solve() {
    let (topo, op, b) = dam_problem();
    assert!(op.unknowns > 2000);
    let tol = 1e-6;
    let mut reference = Field::new(&topo, 0.0f32);
    Direct::new(&topo, &op, 0.0)
        .unwrap()
        .solve(&b, &mut reference);
    let scale = max_abs(&op, &reference);
    let mg = Multigrid::new(&topo, &op, MultigridParams::default());
    let mic = Mic0::new(&topo, &op);
    let jac = Jacobi { op: &op };
    let pres: [(&str, &dyn exnb::pressure::Preconditioner); 3] =
        [("mgpcg", &mg), ("mic0", &mic), ("jacobi", &jac)];
    for (name, pre) in pres {
        let mut x = Field::new(&topo, 0.0f32);
        let info = pcg_refined(&topo, &op, &b, &mut x, pre, tol, 5000);
        assert!(info.converged && info.residual <= tol, "{name}: {info:?}");
        let mut diff = 0.0f32;
        for s in 0..topo.len() {
            for k in 0..512 {
                diff = diff.max((x.tile(s)[k] - reference.tile(s)[k]).abs());
            }
        }
        assert!(
            (diff as f64) < 1e-3 * scale,
            "{name}: differs by {diff} of {scale}"
        );
    }
}

#[test]
fn multigrid_iterations_stay_flat_as_resolution_doubles() {
    let its: Vec<u32> = [32, 64, 128]
        .iter()
        .map(|&n| {
            let (_, topo, op, b) = exnb::bench::pressure::box_problem(n);
            let mg = Multigrid::new(&topo, &op, MultigridParams::default());
            let mut x = Field::new(&topo, 0.0f32);
            let info = pcg_refined(&topo, &op, &b, &mut x, &mg, 1e-6, 100);
            assert!(info.converged, "{n}: {info:?}");
            info.iterations
        })
        .collect();
    eprintln!("MGPCG iterations to 1e-6: {its:?}");
    // Measured 7, 7, 9: at most 15 anywhere, and at most 4 more at 128³ than at 32³.
    assert!(its.iter().all(|&i| i <= 15), "{its:?}");
    assert!(its[2] <= its[0] + 4, "{its:?}");
}

#[test]
fn a_tolerance_of_1e8_is_reached_and_reported_honestly() {
    let (topo, op, b) = dam_problem();
    let mg = Multigrid::new(&topo, &op, MultigridParams::default());
    let mut x = Field::new(&topo, 0.0f32);
    let info = pcg_refined(&topo, &op, &b, &mut x, &mg, 1e-8, 200);
    assert!(info.converged && info.residual <= 1e-8, "{info:?}");
    // And a hopeless cap is reported as not converged, never hidden.
    let mut y = Field::new(&topo, 0.0f32);
    let capped = pcg_refined(&topo, &op, &b, &mut y, &Jacobi { op: &op }, 1e-8, 3);
    assert!(!capped.converged && capped.residual > 1e-8, "{capped:?}");
}
