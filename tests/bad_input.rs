//! Bad input: every case exits with status 2 and one message naming the file, the line or key and
//! what is expected; nothing panics and nothing is written.

mod common;

use common::*;

/// Runs `exnb run` with `args` and returns (status, stderr); asserts that `out` stays unwritten.
fn run_bad(args: &[&str], dir: &std::path::Path) -> (i32, String) {
    let out = dir.join("out");
    let out = out.to_str().unwrap();
    let mut a = vec!["run"];
    a.extend_from_slice(args);
    a.extend_from_slice(&["--out", out, "--quiet"]);
    let o = exnb_run(&a);
    assert!(
        !std::path::Path::new(out).exists(),
        "an output directory was created for {args:?}"
    );
    (o.code, o.stderr)
}

/// Asserts status 2, a single `error:` line, and that every `needle` is in the message.
fn assert_refused(args: &[&str], dir: &std::path::Path, needles: &[&str]) {
    let (code, err) = run_bad(args, dir);
    assert_eq!(code, 2, "status for {args:?}: {err}");
    assert_eq!(
        err.matches("error:").count(),
        1,
        "one message for {args:?}: {err}"
    );
    for n in needles {
        assert!(err.contains(n), "{args:?}: expected `{n}` in: {err}");
    }
}

#[test]
fn missing_file() {
    let d = scratch("missing");
    let p = d.join("nowhere.toml").display().to_string();
    assert_refused(&[&p], &d, &["nowhere.toml", "cannot read"]);
}

#[test]
fn toml_syntax_error_names_the_line() {
    let d = scratch("syntax");
    let p = write_file(&d, "s.toml", "name = \"x\"\n[solver]\ncfl = \n");
    assert_refused(&[&p], &d, &["s.toml", "line 3"]);
}

#[test]
fn unknown_key_is_named() {
    let d = scratch("unknown");
    let p = write_file(&d, "s.toml", "name = \"x\"\n[solver]\ncfll = 2.0\n");
    assert_refused(
        &[&p],
        &d,
        &["s.toml", "line 3", "unknown field `cfll`", "`cfl`"],
    );
    let p = write_file(&d, "t.toml", "name = \"x\"\nspeed = 2.0\n");
    assert_refused(&[&p], &d, &["t.toml", "unknown field `speed`"]);
}

#[test]
fn wrong_type_says_what_is_expected() {
    let d = scratch("type");
    let p = write_file(&d, "s.toml", "name = \"x\"\n[solver]\ncfl = \"fast\"\n");
    assert_refused(&[&p], &d, &["s.toml", "line 3", "expected a number"]);
}

#[test]
fn impossible_values_name_their_key() {
    let d = scratch("values");
    let cases: [(&str, &[&str]); 7] = [
        (
            "name = \"x\"\n[domain]\nresolution = 0\n",
            &["`domain.resolution`", "got 0"],
        ),
        (
            "name = \"x\"\n[domain]\nresolution = -4\n",
            &["`domain.resolution`", "got -4"],
        ),
        ("name = \"x\"\n[solver]\ncfl = 0.0\n", &["`solver.cfl`"]),
        ("name = \"x\"\n[solver]\ncfl = -1.0\n", &["`solver.cfl`"]),
        (
            "name = \"x\"\n[time]\nmax_substeps = 200000000\n",
            &["`time.max_substeps`"],
        ),
        (
            "name = \"x\"\n[particles]\nsubstep_cells = 0.0\n",
            &["`particles.substep_cells`", "0.05 to 64"],
        ),
        (
            "name = \"x\"\n[domain]\nmin = [0.0, 0.0, 0.0]\nmax = [1.0, 0.0, 1.0]\n",
            &["`domain.max`", "zero"],
        ),
    ];
    for (i, (text, needles)) in cases.iter().enumerate() {
        let p = write_file(&d, &format!("v{i}.toml"), text);
        let mut n = needles.to_vec();
        n.push(&p);
        assert_refused(&[&p], &d, &n);
    }
}

#[test]
fn liquid_outside_the_domain() {
    let d = scratch("outside");
    let text =
        "name = \"x\"\n[[liquid]]\nshape = \"box\"\nmin = [0.1, 0.1, 0.1]\nmax = [0.2, 0.2, 0.2]\n\
                [[liquid]]\nshape = \"sphere\"\ncenter = [5.0, 5.0, 5.0]\nradius = 0.1\n";
    let p = write_file(&d, "s.toml", text);
    assert_refused(&[&p], &d, &["s.toml", "`liquid[1]`", "outside the domain"]);
}

#[test]
fn shapes_need_their_keys() {
    let d = scratch("shapes");
    let p = write_file(
        &d,
        "s.toml",
        "name = \"x\"\n[[obstacle]]\nshape = \"sphere\"\ncenter = [0.5, 0.5, 0.5]\n",
    );
    assert_refused(&[&p], &d, &["`obstacle[0]`", "`radius`"]);
    let p = write_file(&d, "t.toml", "name = \"x\"\n[[liquid]]\nshape = \"cube\"\n");
    assert_refused(&[&p], &d, &["`liquid[0].shape`", "cube"]);
    let p = write_file(&d, "u.toml", "name = \"x\"\n[[liquid]]\nshape = \"box\"\nmin = [0.0,0.0,0.0]\nmax = [0.5,0.5,0.5]\nradius = 1.0\n");
    assert_refused(&[&p], &d, &["`liquid[0].radius` does not apply"]);
    // Waves need a wavelength; carving is for liquid only, and needs something to carve from.
    let p = write_file(&d, "w.toml", "name = \"x\"\n[[liquid]]\nshape = \"wave\"\npoint = [0.0,0.3,0.0]\namplitude = 0.01\nwavelength = 0.0\n");
    assert_refused(&[&p], &d, &["`liquid[0].wavelength`", "> 0"]);
    let p = write_file(&d, "c.toml", "name = \"x\"\n[[obstacle]]\nshape = \"sphere\"\ncenter = [0.5,0.5,0.5]\nradius = 0.1\nsubtract = true\n");
    assert_refused(&[&p], &d, &["`obstacle[0].subtract`", "liquid only"]);
    let p = write_file(&d, "e.toml", "name = \"x\"\n[[liquid]]\nshape = \"sphere\"\ncenter = [0.5,0.5,0.5]\nradius = 0.1\nsubtract = true\n");
    assert_refused(&[&p], &d, &["`liquid`", "subtract = true"]);
}

#[test]
fn bad_overrides_and_options() {
    let d = scratch("overrides");
    assert_refused(&["--set", "solver.cfl"], &d, &["KEY=VALUE"]);
    assert_refused(
        &["--set", "solver.cfll=3"],
        &d,
        &["--set solver.cfll=3", "unknown field `cfll`"],
    );
    assert_refused(&["--set", "solver.cfl=-2"], &d, &["`solver.cfl`"]);
    assert_refused(&["--resolution", "0"], &d, &["`domain.resolution`"]);
    assert_refused(
        &["--method", "magic"],
        &d,
        &["unknown variant `magic`", "levelset"],
    );
    assert_refused(&["--threads", "0"], &d, &["--threads"]);
    // A choice of the wrong type names the choices; an entry of a list the scene lacks says
    // how to add one.
    assert_refused(
        &["--set", "exnb.cold_advection=1"],
        &d,
        &["`exnb.cold_advection`", "expected a string", "`maccormack`"],
    );
    assert_refused(
        &["--set", "source.0.rate=1"],
        &d,
        &["no `source` entries", "[[source]]"],
    );
    // The particle surface on its particles rounds EXNB-FLIP's particle region away.
    assert_refused(
        &["--method", "exnb", "--set", "particles.surface=\"none\""],
        &d,
        &["`particles.surface`", "nbflip and flip only", "half_cell"],
    );
    // The heat's filters reach 3σ, at most a tile: a wider σ would be silently truncated.
    assert_refused(
        &["--set", "exnb.sigma=3"],
        &d,
        &["`exnb.sigma`", "2.667", "got 3"],
    );
}
