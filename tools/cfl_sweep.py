#!/usr/bin/env python3
"""The speed-accuracy trade of the CFL number: each validation case and scene at several CFL
numbers, with the validation scenes' `time.max_dt` cap lifted so that the CFL number sets the
step, and the largest CFL number whose errors all stay within `--tolerance` (default 1.2) times
those at CFL 2 (or at most --floor above them, for errors that are near zero at CFL 2). A
validation case's error is its headline error (its other measures are kept in the JSON); flip05,
whose only reference is its own CFL 2 run, passes where its kinetic energy is within 3 % of that
run's and its worst volume error within 0.5 points.

Cases (each `exnb validate CASE` or `exnb run`, method exnb unless the case says):
    sloshing       period error (exact: linear theory)
    dam_collapse   Martin & Moyce front, RMS residual after the gate-opening offset
    zalesak        slotted-sphere shape error after one turn (exact: the initial shape)
    enright        shape error after Enright's deformation and reversal (exact: the initial sphere)
    dam_break      the paper's dam break at 128x64x32 for 0.4 s: |worst volume error| and the
                   kinetic energy at 0.4 s against full-domain FLIP at CFL 1 (the reference row)
    flip05         mantaflow's NB-FLIP example, nbflip and exnb: kinetic energy at 0.4 s against
                   the same method at CFL 2, and the worst volume error

Writes OUT/cfl_sweep.json and OUT/cfl_sweep.txt (atomically). Only the standard library is used.

Usage:
    tools/cfl_sweep.py [--cfl 2,5,10,15] [--cases a,b] [--out results/cfl-sweep] [--exnb PATH]
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VALIDATION = ["sloshing", "dam_collapse", "zalesak", "enright"]


def validate(exe, case, cfl):
    sets = [f"solver.cfl={cfl}", "time.max_dt=1.0"]
    cmd = [exe, "validate", case, "--method", "exnb", "--quiet"]
    for s in sets:
        cmd += ["--set", s]
    start = time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.monotonic() - start
    if r.returncode != 0:
        sys.exit(f"tools/cfl_sweep.py: `{' '.join(cmd)}` failed:\n{r.stderr.strip()}")
    d = json.loads(r.stdout)
    m = d["measures"]
    if case == "dam_collapse":
        # The front after the gate-opening offset: the experiment's front lags any inviscid run
        # by the gate's opening, which the offset takes out.
        errors = {"front_rms_rel_after_offset": abs(m["front_rms_rel_after_offset"])}
    else:
        errors = {d["error_name"]: abs(d["error"])}
    return {"steps": d["steps"], "wall_s": wall, "errors": errors, "measures": m,
            "command": " ".join(["exnb"] + cmd[1:])}


def run_scene(exe, scene, method, cfl, frames, resolution=None):
    with tempfile.TemporaryDirectory(prefix="exnb-cfl-") as out:
        cmd = [exe, "run", os.path.join(ROOT, "scenes", f"{scene}.toml"), "--method", method,
               "--frames", str(frames), "--quiet", "--set", "output.vdb=false",
               "--set", "output.checkpoint_every=0", "--set", f"solver.cfl={cfl}",
               "--set", "time.max_dt=1.0", "--out", out]
        if resolution:
            cmd += ["--resolution", str(resolution)]
        start = time.monotonic()
        r = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.monotonic() - start
        if r.returncode != 0:
            sys.exit(f"tools/cfl_sweep.py: `{' '.join(cmd)}` failed:\n{r.stderr.strip()}")
        steps = [json.loads(l) for l in open(os.path.join(out, "stats.jsonl")) if l.strip()]
        summary = json.load(open(os.path.join(out, "summary.json")))
    v0 = summary["volume_start"]
    shown = " ".join(["exnb", "run", f"scenes/{scene}.toml"] + cmd[4:-2])
    return {
        "steps": len(steps),
        "wall_s": wall,
        "kinetic_energy": steps[-1]["kinetic_energy"],
        "volume_worst": max(abs(s["liquid_volume"] / v0 - 1.0) for s in steps),
        "command": shown,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cfl", default="2,5,10,15")
    ap.add_argument("--cases", default="sloshing,dam_collapse,zalesak,enright,dam_break,flip05")
    ap.add_argument("--tolerance", type=float, default=1.2)
    ap.add_argument("--floor", type=float, default=0.005,
                    help="an error within this of CFL 2's also passes (near-zero errors)")
    ap.add_argument("--out", default="results/cfl-sweep")
    ap.add_argument("--exnb", default=os.path.join(ROOT, "target", "release", "exnb"))
    ap.add_argument("--from", dest="reuse", help="apply the rule to an earlier cfl_sweep.json")
    a = ap.parse_args()
    cfls = [float(c) for c in a.cfl.split(",")]
    if 2.0 not in cfls:
        sys.exit("tools/cfl_sweep.py: --cfl must include 2 (the reference the rule compares with)")
    rows = []
    if a.reuse:
        rows = json.load(open(a.reuse))["rows"]
        for r in rows:
            if r["case"] in VALIDATION:
                r["errors"] = {k: v for k, v in r["errors"].items() if k != "volume_loss"}
        cfls = sorted({r["cfl"] for r in rows if not r.get("reference")})
    for case in ([] if a.reuse else a.cases.split(",")):
        if case in VALIDATION:
            for c in cfls:
                r = validate(a.exnb, case, c)
                rows.append({"case": case, "method": "exnb", "cfl": c, **r})
                print(f"{case:13s} exnb   cfl {c:5.1f} steps {r['steps']:5d} wall {r['wall_s']:7.1f} s "
                      + " ".join(f"{k} {v:.4f}" for k, v in r["errors"].items()), flush=True)
        elif case == "dam_break":
            ref = run_scene(a.exnb, "dam_break", "flip", 1.0, 12)
            rows.append({"case": case, "method": "flip", "cfl": 1.0, "reference": True, **ref})
            for c in cfls:
                r = run_scene(a.exnb, "dam_break", "exnb", c, 12)
                r["errors"] = {
                    "kinetic_energy_vs_flip": abs(r["kinetic_energy"] / ref["kinetic_energy"] - 1.0),
                    "volume_worst": r["volume_worst"],
                }
                rows.append({"case": case, "method": "exnb", "cfl": c, **r})
                print(f"{case:13s} exnb   cfl {c:5.1f} steps {r['steps']:5d} wall {r['wall_s']:7.1f} s "
                      + " ".join(f"{k} {v:.4f}" for k, v in r["errors"].items()), flush=True)
        elif case == "flip05":
            for method in ["nbflip", "exnb"]:
                runs = {c: run_scene(a.exnb, "flip05", method, c, 12) for c in cfls}
                for c in cfls:
                    r = runs[c]
                    r["errors"] = {
                        "kinetic_energy_vs_cfl2": abs(r["kinetic_energy"] / runs[2.0]["kinetic_energy"] - 1.0),
                        "volume_worst": r["volume_worst"],
                    }
                    rows.append({"case": case, "method": method, "cfl": c, **r})
                    print(f"{case:13s} {method:6s} cfl {c:5.1f} steps {r['steps']:5d} wall {r['wall_s']:7.1f} s "
                          + " ".join(f"{k} {v:.4f}" for k, v in r["errors"].items()), flush=True)
        else:
            sys.exit(f"tools/cfl_sweep.py: unknown case {case!r}")
    # The rule: the largest CFL number whose every error is within tolerance x CFL 2's (or within
    # the floor of it), per case and method.
    choice = {}
    for key in sorted({(r["case"], r["method"]) for r in rows if not r.get("reference")}):
        sub = [r for r in rows if (r["case"], r["method"]) == key and not r.get("reference")]
        base = next(r for r in sub if r["cfl"] == 2.0)
        ok = []
        for r in sub:
            def passes(k, v):
                if key[0] == "flip05":
                    # Its own CFL 2 run is the reference: the 3 % and 0.5 points.
                    return v <= (0.03 if k.startswith("kinetic") else base["errors"][k] + 0.005)
                return v <= max(a.tolerance * base["errors"][k], base["errors"][k] + a.floor)
            good = all(passes(k, v) for k, v in r["errors"].items())
            r["within_rule"] = good
            if good:
                ok.append(r["cfl"])
        # Largest CFL such that it and every smaller swept CFL pass.
        best = 2.0
        for c in sorted(cfls):
            if c < 2.0:
                continue
            if c in ok:
                best = c
            else:
                break
        choice[f"{key[0]}/{key[1]}"] = best
    lines = ["case/method: largest CFL number within the rule (errors <= %.2f x CFL 2's or + %.3f)"
             % (a.tolerance, a.floor)]
    lines += [f"  {k}: {v:g}" for k, v in choice.items()]
    text = "\n".join(lines)
    print(text)
    os.makedirs(a.out, exist_ok=True)
    for name, data in (("cfl_sweep.json", json.dumps({"rows": rows, "choice": choice,
                                                       "tolerance": a.tolerance, "floor": a.floor}, indent=1)),
                       ("cfl_sweep.txt", text + "\n")):
        path = os.path.join(a.out, name)
        with open(path + ".tmp", "w") as f:
            f.write(data)
        os.replace(path + ".tmp", path)
    print(f"wrote {a.out}/cfl_sweep.json")


if __name__ == "__main__":
    main()
