//! Sources and drains: liquid entering and leaving at the rates a scene asks for, the volume
//! controller following them, and bad entries refused with the key named.

mod common;

use common::*;
use exnb::sim::stats::StepStats;
use exnb::sim::Simulation;

/// A closed 0.5 m box with a 0.15 m pool; `flows` adds `[[source]]` / `[[drain]]` entries.
fn tank(flows: &str) -> String {
    format!(
        r#"
        name = "tank"
        [domain]
        max = [0.5, 0.5, 0.5]
        resolution = 32
        ceiling = true
        [[liquid]]
        shape = "box"
        min = [-0.1, -0.1, -0.1]
        max = [0.6, 0.15, 0.6]
        {flows}
        "#
    )
}

/// A submerged source emitting `RATE` from 0.1 s.
const SOURCE: &str = r#"
        [[source]]
        shape = "box"
        min = [0.2, 0.02, 0.2]
        max = [0.3, 0.08, 0.3]
        rate = 0.004
        start = 0.1
"#;

const RATE: f64 = 0.004;

/// A submerged drain taking `RATE` from 0.1 s, at the other end of the tank.
const DRAIN: &str = r#"
        [[drain]]
        shape = "box"
        min = [0.38, 0.0, 0.2]
        max = [0.46, 0.06, 0.3]
        rate = 0.004
        start = 0.1
"#;

fn run(toml: &str, method: &str, controller: bool, t: f64) -> (Simulation, Vec<StepStats>) {
    let sc = scene(
        toml,
        &[
            &format!("solver.method={method}"),
            &format!("solver.volume_correction={controller}"),
        ],
    );
    let mut sim = Simulation::new(sc).unwrap();
    let stats = run_until(&mut sim, t);
    (sim, stats)
}

#[test]
fn a_rate_source_fills_a_closed_box_at_its_rate() {
    // The level set and exnb (no particles in this calm pool) to 2 %. The particle methods'
    // surface gains and loses volume with the shape of the mound over the source (±10 % of
    // what was added, swinging with the mound's sloshing), so over a longer run, to 5 %.
    // The controller on and off with the level set and nbflip; exnb and flip, whose particle
    // regions here are the level set's and nbflip's, with it off.
    for (method, tol, t, controls) in [
        ("levelset", 0.02, 0.6, &[true, false][..]),
        ("exnb", 0.02, 0.6, &[false][..]),
        ("nbflip", 0.05, 1.0, &[true, false][..]),
        ("flip", 0.05, 1.0, &[false][..]),
    ] {
        for &controller in controls {
            let (sim, stats) = run(&tank(SOURCE), method, controller, t);
            let v0 = stats[0].liquid_volume;
            let grown = stats.last().unwrap().liquid_volume - v0;
            // What the source reports is what it asked of the projections, each step's booked
            // in the next step, whose advection moves it (the last step's is still to come),
            // and the controller's target moved by it.
            let asked = RATE * (t - 0.1 - stats.last().unwrap().dt);
            let added: f64 = stats.iter().filter_map(|s| s.flows).map(|f| f.added).sum();
            assert!(
                (added / asked - 1.0).abs() < 1e-9,
                "{method}: reported {added} for {asked}"
            );
            assert!((sim.flowed_volume / asked - 1.0).abs() < 1e-9);
            assert!(
                (grown / asked - 1.0).abs() < tol,
                "{method}, controller {controller}: grew {grown:.6} m³ for {asked:.6}"
            );
            // Nothing before it starts.
            assert!(stats
                .iter()
                .filter(|s| s.time <= 0.1)
                .all(|s| s.flows.unwrap().added == 0.0));
            assert!(all_finite(&sim));
        }
    }
}

/// A rate source emits its rate wherever it is: in air (its liquid falls out of its shape) and
/// inside an open drain (which empties its shape every step). Before, each refill of its shape
/// counted on top of the rate: 5-29x the rate in air, ~20x in the drain.
#[test]
fn a_rate_source_emits_its_rate_in_air_and_inside_an_open_drain() {
    let in_air = r#"
        [[source]]
        shape = "box"
        min = [0.2, 0.3, 0.2]
        max = [0.3, 0.36, 0.3]
        rate = 0.004
        velocity = [0.0, -1.0, 0.0]
"#;
    let in_drain = r#"
        [[source]]
        shape = "box"
        min = [0.2, 0.02, 0.2]
        max = [0.3, 0.08, 0.3]
        rate = 0.004
        [[drain]]
        shape = "box"
        min = [0.15, 0.0, 0.15]
        max = [0.35, 0.1, 0.35]
"#;
    let t = 0.4;
    for (place, flows) in [("in air", in_air), ("in a drain", in_drain)] {
        for method in ["levelset", "nbflip", "exnb", "flip"] {
            let (sim, stats) = run(&tank(flows), method, true, t);
            // Each step's divergence is booked in the next step: the last step's is to come.
            let asked = RATE * (t - stats.last().unwrap().dt);
            let added: f64 = stats.iter().filter_map(|s| s.flows).map(|f| f.added).sum();
            assert!(
                (added / asked - 1.0).abs() < 0.03,
                "{method}, {place}: emitted {added:.6} m³ for {asked:.6}"
            );
            assert!(all_finite(&sim));
        }
    }
    // What a source is ahead of its rate is in the checkpoint.
    let d = scratch("rate-source-resume");
    let path = write_file(&d, "rate_source.toml", &tank(in_air));
    let files = ["tank.0004.vdb", "checkpoint.bin"];
    assert_resumes_to_the_same_bytes(&path, "nbflip", 2, 4, &files);
}

#[test]
fn a_source_and_a_drain_of_one_rate_hold_the_volume() {
    let toml = tank(&format!("{SOURCE}{DRAIN}"));
    for (method, controller) in [
        ("levelset", true),
        ("levelset", false),
        ("exnb", true),
        ("nbflip", false),
        ("flip", true),
    ] {
        let (_, stats) = run(&toml, method, controller, 0.6);
        let v0 = stats[0].liquid_volume;
        for s in stats.iter().filter(|s| s.time > 0.3) {
            let err = s.liquid_volume / v0 - 1.0;
            assert!(
                err.abs() < 0.02,
                "{method}, controller {controller}: volume {err:+.4} at t = {}",
                s.time
            );
        }
        let f = stats.last().unwrap().flows.unwrap();
        assert!(f.net.abs() < 1e-9, "{method}: net {}", f.net);
        assert!((f.removed - RATE * stats.last().unwrap().dt).abs() < 1e-12);
    }
}

#[test]
fn a_filling_source_keeps_a_tap_running_into_an_empty_box() {
    // No initial liquid and no gravity: the tap alone makes the liquid, a jet of 5 cells'
    // radius at 1 m/s, and stops at `end`.
    let toml = r#"
        name = "tap"
        [domain]
        max = [0.5, 0.5, 0.5]
        resolution = 64
        [physics]
        gravity = [0.0, 0.0, 0.0]
        [[source]]
        shape = "cylinder"
        from = [0.25, 0.35, 0.25]
        to = [0.25, 0.42, 0.25]
        radius = 0.04
        velocity = [0.0, -1.0, 0.0]
        end = 0.2
    "#;
    let flux = 1.0 * std::f64::consts::PI * 0.04f64.powi(2);
    // What the tap reports per second once the jet runs, over its speed times its section, and
    // what the liquid really gained over what it reports (the controller's target follows the
    // report). The particle surface's skin, a quarter to half a cell around the particles, adds
    // about a fifth to a jet of 5 cells' radius (1.27 measured for nbflip and flip, 1.09 for
    // exnb, 0.93 for the level set): the surface's own volume error on thin liquid (issue #25),
    // which the controller corrects.
    for (method, gain) in [
        ("levelset", 0.1),
        ("exnb", 0.15),
        ("nbflip", 0.35),
        ("flip", 0.35),
    ] {
        let (sim, stats) = run(toml, method, false, 0.3);
        let running: Vec<&StepStats> = stats.iter().skip(3).filter(|s| s.time <= 0.2).collect();
        let added: f64 = running.iter().map(|s| s.flows.unwrap().added).sum();
        let seconds: f64 = running.iter().map(|s| s.dt).sum();
        let ratio = added / seconds / flux;
        assert!(
            ratio > 0.9 && ratio < 1.15,
            "{method}: the tap reports {ratio:.3} of its flux"
        );
        let gained = running.last().unwrap().liquid_volume - stats[2].liquid_volume;
        assert!(
            (gained / added - 1.0).abs() < gain,
            "{method}: the liquid gained {gained:.3e} m³ where the tap reports {added:.3e}"
        );
        // The first step fills the tap itself, and what leaves it in that step.
        let first = stats[0].flows.unwrap().added;
        let tap = flux * 0.07 + flux * stats[0].dt;
        assert!(
            (first / tap - 1.0).abs() < 0.1,
            "{method}: first fill {first} of {tap}"
        );
        // The liquid is there, and the source stopped at `end`.
        let net = stats.last().unwrap().flows.unwrap().net;
        assert!(sim.liquid_volume() > 0.5 * net, "{method}");
        assert!(stats
            .iter()
            .filter(|s| s.time > 0.2 + 1e-9)
            .all(|s| s.flows.unwrap().added == 0.0));
        if method != "levelset" {
            assert!(
                stats.last().unwrap().particles > 0,
                "{method} seeded nothing"
            );
        }
        assert!(all_finite(&sim));
    }
}

#[test]
fn an_open_drain_takes_what_flows_into_it() {
    // A 10 cm hole in the floor of the tank. The drain reports the flux into its shape; the tank
    // loses about that (the level set's own drift aside), and at about Torricelli's rate for its
    // depth, √(2gH) over the hole (no contraction modelled: the outflow's own pressure is air's).
    let toml = tank(
        r#"
        [[drain]]
        shape = "box"
        min = [0.2, -0.1, 0.2]
        max = [0.3, 0.03, 0.3]
    "#,
    );
    for method in ["levelset", "exnb"] {
        for controller in [true, false] {
            let (sim, stats) = run(&toml, method, controller, 0.2);
            let v0 = stats[0].liquid_volume;
            let removed: f64 = stats[1..].iter().map(|s| s.flows.unwrap().removed).sum();
            let lost = v0 - sim.liquid_volume();
            assert!(
                (lost / removed - 1.0).abs() < 0.2,
                "{method}, controller {controller}: lost {lost} m³, the drain reports {removed}"
            );
            let seconds = stats.last().unwrap().time - stats[0].time;
            let torricelli = (2.0 * 9.8 * 0.12f64).sqrt() * 0.1 * 0.1;
            let rate = removed / seconds;
            assert!(
                rate > 0.5 * torricelli && rate < 1.5 * torricelli,
                "{method}: {rate} m³/s against Torricelli's {torricelli}"
            );
        }
    }
}

#[test]
fn bad_sources_and_drains_are_refused_with_the_key_named() {
    let cases = [
        (
            "[[source]]\nshape = \"sphere\"\ncenter = [5.0, 5.0, 5.0]\nradius = 0.1\n",
            "`source[0]`",
            "outside the domain",
        ),
        (
            "[[source]]\nshape = \"sphere\"\ncenter = [0.2, 0.3, 0.2]\nradius = 0.05\nstart = 0.5\nend = 0.2\n",
            "`source[0].end`",
            "after `start`",
        ),
        (
            "[[source]]\nshape = \"sphere\"\ncenter = [0.2, 0.3, 0.2]\nradius = 0.05\nrate = -1.0\n",
            "`source[0].rate`",
            "above 0",
        ),
        (
            "[[drain]]\nshape = \"box\"\nmin = [0.1, 0.0, 0.1]\nmax = [0.2, 0.05, 0.2]\nvelocity = [1.0, 0.0, 0.0]\n",
            "`drain[0].velocity`",
            "does not apply",
        ),
        (
            "[[drain]]\nshape = \"box\"\nmin = [0.1, 0.0, 0.1]\nmax = [0.2, 0.05, 0.2]\nstart = -1.0\n",
            "`drain[0].start`",
            "0 to 1e9 s",
        ),
    ];
    let dir = scratch("bad-flows");
    for (entry, key, what) in cases {
        let path = write_file(&dir, "bad.toml", &tank(entry));
        let out = exnb_run(&["run", &path, "--frames", "1", "--quiet"]);
        assert_eq!(out.code, 2, "{entry}: {}", out.stderr);
        assert!(
            out.stderr.contains(&path) && out.stderr.contains(key) && out.stderr.contains(what),
            "{entry}: {}",
            out.stderr
        );
    }
}

#[test]
fn a_scene_without_sources_reports_no_flows() {
    let (sim, stats) = run(&tank(""), "levelset", true, 0.1);
    assert!(stats.iter().all(|s| s.flows.is_none()));
    assert_eq!(sim.flowed_volume, 0.0);
    let line = serde_json::to_string(&stats[0]).unwrap();
    assert!(!line.contains("flows"), "{line}");
}

#[test]
fn a_run_with_sources_resumes_to_the_same_bytes() {
    // The faucet's tap starts at 0.1 s: the checkpoint at frame 4 holds what it and the drain
    // have moved, which the controller's target needs.
    let files = ["faucet.0006.vdb", "checkpoint.bin"];
    assert_resumes_to_the_same_bytes("scenes/faucet.toml", "nbflip", 4, 6, &files);
}

/// A source that cannot emit is named before the run: one thinner than a cell, one wholly inside
/// a static obstacle; one that reaches out of the obstacle is not warned about.
#[test]
fn sources_that_cannot_emit_are_warned_about() {
    let with = |source: &str| {
        let toml = tank(&format!(
            r#"
            [[obstacle]]
            shape = "box"
            min = [0.3, 0.3, 0.3]
            max = [0.45, 0.45, 0.45]
            [[source]]
            shape = "box"
            velocity = [0.0, -1.0, 0.0]
            {source}
            "#
        ));
        scene(&toml, &[]).warnings
    };
    let thin = with("min = [0.1, 0.3, 0.1]\nmax = [0.2, 0.305, 0.2]");
    assert!(
        thin.iter()
            .any(|w| w.contains("`source[0]`") && w.contains("thinner than a cell")),
        "{thin:?}"
    );
    let buried = with("min = [0.33, 0.33, 0.33]\nmax = [0.4, 0.4, 0.4]");
    assert!(
        buried
            .iter()
            .any(|w| w.contains("`source[0]`") && w.contains("inside the obstacles")),
        "{buried:?}"
    );
    let reaching_out = with("min = [0.2, 0.33, 0.33]\nmax = [0.4, 0.4, 0.4]");
    assert!(reaching_out.is_empty(), "{reaching_out:?}");
}
