//! Validation against outside references, through the same `exnb::validation` cases that
//! `exnb validate` and `tools/study.py` run. Each bound is what the method reaches on this code
//! (measured values in the comments), so a regression in accuracy fails here.

mod common;

use common::*;
use exnb::sim::Simulation;
use exnb::validation::{self, CaseResult};

fn case(name: &str, method: &str, resolution: u32, extra: &[&str]) -> CaseResult {
    let mut o = vec![
        format!("solver.method=\"{method}\""),
        format!("domain.resolution={resolution}"),
    ];
    o.extend(extra.iter().map(|s| s.to_string()));
    let r = validation::run(name, &o, &mut |_| {}).unwrap_or_else(|e| panic!("{name}: {e}"));
    eprintln!(
        "{name} {method} {resolution} {extra:?}: {} = {:.4} ({:?}), {:.1} s",
        r.error_name, r.error, r.measures, r.wall_s
    );
    r
}

fn m(r: &CaseResult, key: &str) -> f64 {
    *r.measures
        .get(key)
        .unwrap_or_else(|| panic!("{} has no measure {key}", r.case))
}

/// Linear theory, ω² = g k tanh(k d): the level set's period error 1.5 % at 32, 0.64 % at 64
/// (0.22 % at 128), so within 3 % at the default resolution and shrinking.
#[test]
fn sloshing_period_matches_linear_theory_and_converges() {
    let coarse = case("sloshing", "levelset", 32, &[]);
    let fine = case("sloshing", "levelset", 64, &[]);
    assert!(m(&fine, "zero_crossings") >= 4.0);
    assert!(fine.error < 0.03, "64: period error {:.4}", fine.error);
    assert!(
        fine.error < coarse.error,
        "no convergence: {:.4} at 32, {:.4} at 64",
        coarse.error,
        fine.error
    );
    // Inviscid and linear: the wave neither dies nor grows beyond its second-order crest (ka/2).
    let crest = m(&fine, "late_crest_ratio");
    assert!((0.9..1.15).contains(&crest), "crest ratio {crest:.3}");
}

/// The particle methods on the same wave: exnb never heats this gentle flow and is the level set
/// (1.5 % at 32, where this checks it, as at 64: 0.64 %); nbflip, which needs 64 cells here,
/// 0.81 % with its volume within 0.01 % over 3.2 s (before cut cells were seeded to their share it
/// read 0.05 % while its particle surface swelled the pool by 7.7 %).
#[test]
fn sloshing_period_of_the_particle_methods() {
    let exnb = case("sloshing", "exnb", 32, &[]);
    assert!(exnb.error < 0.03, "exnb period error {:.4}", exnb.error);
    assert_eq!(exnb.max_particles, 0, "a gentle wave should not heat");
    let nb = case("sloshing", "nbflip", 64, &[]);
    assert!(nb.error < 0.03, "nbflip period error {:.4}", nb.error);
    assert!(nb.mean_particles > 0.0);
    let drift = m(&nb, "volume_drift");
    assert!(drift.abs() < 0.01, "nbflip volume drift {drift:.3}");
}

/// Martin & Moyce (1952), n² = 2: the simulated surge front runs 11 % (RMS) ahead of the
/// measurements for every method at 64 cells, 13 % at 128 (converged to 2 %, so the gap is the
/// experiment's: the gate's opening time and floor friction, the known offset of inviscid
/// simulations). The residual height at the back wall (their Table 6) agrees within 2 % RMS, 4 %
/// at worst, for every method at 64. Against the table used before (of unstated origin; its steps of
/// a ninth suggest n² = 1 heights) every method was 17–25 % off.
#[test]
fn dam_collapse_front_against_martin_and_moyce() {
    let coarse = case("dam_collapse", "levelset", 64, &[]);
    let fine = case("dam_collapse", "levelset", 128, &[]);
    assert!(
        coarse.error < 0.13,
        "levelset front RMS {:.3}",
        coarse.error
    );
    assert!(
        fine.error < 0.15,
        "levelset front RMS {:.3} at 128",
        fine.error
    );
    assert!(
        (fine.error - coarse.error).abs() < 0.04,
        "front not converged: {:.3} at 32, {:.3} at 64",
        coarse.error,
        fine.error
    );
    // Ahead of the experiment at every measured time, never behind.
    for (t, z) in [(0.832, 1.217), (1.997, 2.292), (3.345, 4.134)] {
        let sim = m(&fine, &format!("front_Z_at_T{t}"));
        assert!(sim > z && sim < 1.25 * z, "T = {t}: Z {sim:.3} vs {z}");
    }
    let exnb = case("dam_collapse", "exnb", 64, &[]);
    assert!(exnb.error < 0.13, "exnb front RMS {:.3}", exnb.error);
    let nb = case("dam_collapse", "nbflip", 64, &[]);
    assert!(nb.error < 0.15, "nbflip front RMS {:.3}", nb.error);
    // The lead is a delay: the best-fitting start offset (the gate's lifting, which the
    // simulation lacks) is the same for every method and resolution, T ≈ 0.2 (about 11 ms of
    // the experiment's), and leaves the front within 5 % of the measurements at every point up
    // to T = 3.3 (measured: 1–3 % at worst at 64 and 128).
    for r in [&coarse, &fine, &exnb, &nb] {
        let (offset, worst) = (m(r, "gate_offset_T"), m(r, "front_max_rel_after_offset"));
        assert!(
            (0.15..0.3).contains(&offset) && worst < 0.05,
            "{} at {}: gate offset T = {offset:.3}, front within {worst:.3} after it",
            r.method,
            r.resolution
        );
    }
    for r in [&coarse, &fine, &exnb, &nb] {
        let (rms, worst) = (m(r, "height_rms_rel"), m(r, "height_max_rel"));
        assert!(
            rms < 0.04 && worst < 0.08,
            "{} at {}: residual height {rms:.3} RMS, {worst:.3} at worst",
            r.method,
            r.resolution
        );
    }
}

/// Zalesak's slotted sphere, one turn: shape error (symmetric difference / volume) for the level
/// set with MacCormack 0.66 at 32, 0.41 at 64; semi-Lagrangian 0.82 at 64 (volume −72 %); nbflip
/// 0.13 (volume +0.8 %) and exnb 0.14 (−2.5 %; 0.22 with the paper's semi-Lagrangian level set
/// in its cold parts) at 64. Before cut cells were seeded to their share, nbflip gained 15 % and
/// exnb's grid loss was hidden by that gain (+0.7 %).
#[test]
fn zalesak_slotted_sphere_per_method() {
    let mc = "solver.levelset_advection=\"maccormack\"";
    let mc32 = case("zalesak", "levelset", 32, &[mc]);
    let mc64 = case("zalesak", "levelset", 64, &[mc]);
    assert!(
        mc64.error < 0.8 * mc32.error,
        "MacCormack: {:.3} at 32, {:.3} at 64",
        mc32.error,
        mc64.error
    );
    assert!(mc64.error < 0.5);
    let sl = case("zalesak", "levelset", 64, &[]);
    let nb = case("zalesak", "nbflip", 64, &[]);
    let ex = case("zalesak", "exnb", 64, &[]);
    assert!(
        nb.error < 0.35 && nb.error < mc64.error,
        "nbflip {:.3}",
        nb.error
    );
    assert!(
        ex.error < 0.55 && ex.error < sl.error,
        "exnb {:.3}",
        ex.error
    );
    assert!(m(&nb, "volume_loss").abs() < 0.05, "nbflip volume");
    let ex_loss = m(&ex, "volume_loss");
    assert!(
        ex_loss.abs() < 0.15 && ex_loss.abs() < 0.25 * m(&sl, "volume_loss").abs(),
        "exnb volume loss {ex_loss:.3}"
    );
}

/// Enright's deformation at 32³: the level set loses the sheet and nearly all its volume (shape
/// error 0.97 with MacCormack); nbflip brings the sphere back with a shape error of 0.08 (volume
/// +4.7 %), exnb 0.12 (+3.3 %). Before the particle surface read the thickness of sheets, exnb's
/// stretched sheet was 2r̄ thick whatever its particles held: 0.48, +40 %.
///
/// At 64³ nbflip converges (0.026, +2.1 %). exnb's geometric heat reads curvature in cells (c/h,
/// section 3.3.1), so the same sheet, twice as many cells thick, heats only once it is thin in
/// cells, and until then the grid's level set carries it alone: with the paper's semi-Lagrangian
/// advection there it has lost its rims by then (0.23, −16 %). MacCormack wherever θ < 1, the
/// default (`exnb.cold_advection`), keeps them, and exnb's error stays near a tenth at every
/// resolution: 0.092 / 0.096 / 0.095 at 32 / 64 / 96, −1.7 % at 64 (`exnb validate enright
/// --method exnb --resolution N`; MacCormack only where θ = 0 gave 0.122 / 0.138 / 0.116). Time
/// to result's bound at 64 is 0.11.
#[test]
fn enright_deformation_per_method() {
    let mc = "solver.levelset_advection=\"maccormack\"";
    let ls = case("enright", "levelset", 32, &[mc]);
    let nb = case("enright", "nbflip", 32, &[]);
    let ex = case("enright", "exnb", 32, &[]);
    assert!(nb.error < 0.25, "nbflip {:.3}", nb.error);
    assert!(ex.error < 0.25, "exnb {:.3}", ex.error);
    assert!(nb.error < 0.5 * ls.error && ex.error < ls.error);

    let nb64 = case("enright", "nbflip", 64, &[]);
    assert!(
        nb64.error < 0.6 * nb.error && m(&nb64, "volume_loss").abs() < 0.05,
        "nbflip at 64: {:.3}, volume loss {:.3}",
        nb64.error,
        m(&nb64, "volume_loss")
    );
    let ex64 = case("enright", "exnb", 64, &[]);
    let ex64_sl = case(
        "enright",
        "exnb",
        64,
        &["exnb.cold_advection=\"semi-lagrangian\""],
    );
    let (loss, loss_sl) = (m(&ex64, "volume_loss"), m(&ex64_sl, "volume_loss"));
    assert!(
        ex64.error < 0.11 && ex64.error < 1.1 * ex.error && loss.abs() <= 0.05,
        "exnb at 64: {:.3} (at 32: {:.3}), volume loss {loss:.3}",
        ex64.error,
        ex.error
    );
    assert!(
        ex64.error < 0.75 * ex64_sl.error && loss.abs() < 0.5 * loss_sl.abs(),
        "exnb at 64: {:.3} (loss {loss:.3}); with the semi-Lagrangian cold level set {:.3} \
         (loss {loss_sl:.3})",
        ex64.error,
        ex64_sl.error
    );
}

/// A pool at rest around a post, a submerged block and a half-submerged ball, 5 s: the level set
/// and exnb (which never heats still water) keep every speed below 1.5e-4 m/s at 32 cells and
/// 1.8e-4 m/s at 64. That current is the pressure solve's, not the discretisation's: it follows
/// the relative tolerance (default 1e-3), 1.3e-5 m/s at 1e-4 and 2e-7 m/s (f32's floor) at 1e-6,
/// for about 10 % more time per step here.
#[test]
fn still_water_with_obstacles_stays_still() {
    let at_32 = ["levelset", "exnb"].map(|method| {
        let r = case("still_obstacles", method, 32, &[]);
        assert!(
            r.error < 1e-3,
            "{method}: spurious speed {:.2e} m/s",
            r.error
        );
        assert!(m(&r, "volume_drift").abs() < 1e-3);
        assert_eq!(m(&r, "all_converged"), 1.0);
        assert_eq!(m(&r, "particles_at_end"), 0.0);
        assert!((r.simulated_s - 5.0).abs() < 1e-9);
        r
    });
    let coarse = at_32[0].error;
    let fine = case("still_obstacles", "levelset", 64, &["time.frames=60"]);
    assert!(fine.error < 1e-3, "at 64: {:.2e} m/s", fine.error);
    assert!(m(&fine, "volume_drift").abs() < 1e-3);
    let tight = case(
        "still_obstacles",
        "levelset",
        32,
        &["pressure.tolerance=1e-6", "time.frames=60"],
    );
    assert!(
        tight.error < 1e-5 && tight.error < 0.1 * coarse,
        "tolerance 1e-6: {:.2e} m/s (1e-3: {coarse:.2e})",
        tight.error
    );
}

/// NB-FLIP around the same obstacles for 3 s, the controller off: its particles stir the pool a
/// little (their surface is rougher than the grid's: 7 cm/s at most, 1.4 cm/s at 3 s, volume
/// +0.6 %; over the case's full 5 s 0.9 cm/s at the end; at 64 cells 0.16 m/s and −0.2 % over
/// 2 s) but nothing runs away. Before the contact
/// line was handed to the grid's surface near obstacles, cut cells were seeded to their share and
/// wall cells read with the walls' clamp, a steady 0.5 m/s jet ran down the ball's equator
/// (1.4 m/s peak at 32, 4 m/s at 64) and the pool swelled 3.7 % in 2 s.
#[test]
fn narrow_band_flip_at_rest_around_obstacles() {
    let r = case("still_obstacles", "nbflip", 32, &["time.frames=90"]);
    let drift = m(&r, "volume_drift");
    let last = m(&r, "final_speed");
    assert!(r.error < 0.15, "nbflip: spurious speed {:.3} m/s", r.error);
    assert!(last < 0.03, "nbflip: still {last:.3} m/s after 5 s");
    assert!(drift.abs() < 0.015, "nbflip: volume drift {drift:+.4}");
    assert_eq!(m(&r, "all_converged"), 1.0);
}

/// Mean particle count and worst relative volume error over a run of a repository scene.
fn economy(scene_file: &str, method: &str, seconds: f64) -> (f64, f64) {
    let mut sim = Simulation::new(repo_scene(
        scene_file,
        &[&format!("solver.method={method}")],
    ))
    .unwrap();
    let v0 = sim.initial_volume;
    let stats = run_until(&mut sim, seconds);
    let mean = stats.iter().map(|s| s.particles as f64).sum::<f64>() / stats.len() as f64;
    let worst = stats
        .iter()
        .map(|s| (s.liquid_volume / v0 - 1.0).abs())
        .fold(0.0, f64::max);
    (mean, worst)
}

/// The paper scenes at their default resolutions (drop 64×32×64 for 0.6 s, past the splash's
/// particle peak; dam break 128×64×32 for 0.5 s, past the surge's impact on the far wall), with
/// the volume controller on (the default, as in the authors' framework): every method within 1 %
/// (measured over 2 s with the controller's τ = 0.005 s, `results/volume-controller/`: drop 0.04 /
/// 0.14 / 0.08 % for levelset / nbflip / exnb, dam break nbflip 0.16 %, exnb 0.17 %; with
/// τ = 0.025 s the dam break reached 0.55 % and 0.64 %, with τ = 0.1 s 2.1 % and 2.9 %; the level
/// set's dam break at this resolution is bounded over 2 s in tests/dam_break.rs), and exnb uses
/// fewer particles than nbflip (mean over the run: drop 29K vs 82K, dam break 32K vs 85K; the
/// paper reports 6.5× and 1.7× fewer). One set of runs serves both the volume (issue #7) and the
/// particle economy (#6).
#[test]
fn paper_scenes_volume_and_particle_economy() {
    for (file, seconds, methods) in [
        ("drop_pool.toml", 0.6, &["levelset", "nbflip", "exnb"][..]),
        ("dam_break.toml", 0.5, &["nbflip", "exnb"][..]),
    ] {
        let mut mean = std::collections::HashMap::new();
        for &method in methods {
            let (n, worst) = economy(file, method, seconds);
            eprintln!("{file} {method}: mean {n:.0} particles, worst volume error {worst:.4}");
            assert!(
                worst < 0.01,
                "{file} {method}: worst volume error {worst:.4}"
            );
            mean.insert(method, n);
        }
        let (nb, ex) = (mean["nbflip"], mean["exnb"]);
        assert!(ex < nb, "{file}: exnb {ex:.0} vs nbflip {nb:.0} particles");
    }
}

/// A repository scene at 64 cells along its longest axis, with the volume controller off.
fn uncorrected_at_64(file: &str, method: &str, surface: &str) -> Simulation {
    Simulation::new(repo_scene(
        file,
        &[
            &format!("solver.method={method}"),
            &format!("particles.surface=\"{surface}\""),
            "domain.resolution=64",
            "solver.volume_correction=false",
        ],
    ))
    .unwrap()
}

/// Runs `file` at 64 without the volume controller for each (method, surface, bound) and
/// asserts that its volume ends within the bound.
fn assert_uncorrected_volume(
    file: &str,
    run: impl Fn(&mut Simulation),
    cases: &[(&str, &str, f64)],
) {
    for &(method, surface, bound) in cases {
        let mut sim = uncorrected_at_64(file, method, surface);
        let v0 = sim.initial_volume;
        run(&mut sim);
        let d = sim.liquid_volume() / v0 - 1.0;
        eprintln!("{file} {method} {surface} uncorrected: {d:+.4}");
        assert!(
            d.abs() < bound,
            "{file} {method} {surface} uncorrected: volume {d:+.4}"
        );
    }
}

/// Without the volume controller the dam break (64×32×16, 1 s) drifts +1.4 % (level set),
/// +4.5 % (nbflip) and +3.9 % (exnb), +1.3 % for nbflip with `particles.surface = "none"`.
/// The particle methods drifted +8.5 % and +9.0 % (+4.1 % with "none") before the particle
/// surface read the thickness of sheets: every stretched sheet was 2r̄ thick whatever its
/// particles held. Each figure is one sample of a chaotic flow (a percent either way from a
/// small change of anything), so the bounds are loose; the obstacle course below is the
/// sharper measure.
#[test]
fn uncorrected_volume_drift_on_the_dam_break() {
    assert_uncorrected_volume(
        "dam_break.toml",
        |sim| {
            run_until(sim, 1.0);
        },
        &[
            ("levelset", "half_cell", 0.03),
            ("nbflip", "half_cell", 0.065),
            ("exnb", "half_cell", 0.065),
            ("nbflip", "none", 0.04),
        ],
    );
}

/// The obstacle course splashes into sheets and spray. Without the controller, in 0.4 s at
/// 64×32×32, the level set loses 7 % (its thin sheets) and the particle methods now gain +9.4 %
/// (nbflip), +5.0 % (exnb) and +3.7 % (nbflip with the surface on its particles, "none"). Before
/// the particle surface read sheet thickness they gained +49 %, +45 % and +22 %: each new unit
/// of splash area added about a cell of thickness.
#[test]
fn splashes_keep_their_volume() {
    assert_uncorrected_volume(
        "obstacle_course.toml",
        |sim| {
            run_frames(sim, 12);
        },
        &[
            ("nbflip", "half_cell", 0.15),
            ("exnb", "half_cell", 0.1),
            ("nbflip", "none", 0.08),
        ],
    );
}

/// Bad requests are refused with the case and the key named.
#[test]
fn validation_refuses_unknown_cases_and_bad_overrides() {
    let e = validation::run("no_such_case", &[], &mut |_| {}).unwrap_err();
    assert!(matches!(&e, validation::CaseError::UnknownCase(c) if c == "no_such_case"));
    assert!(e.to_string().contains("sloshing"), "{e}");
    let e = validation::run("sloshing", &["solver.cfl=-1".into()], &mut |_| {}).unwrap_err();
    assert!(matches!(&e, validation::CaseError::Scene(s) if s.message.contains("solver.cfl")));
}
