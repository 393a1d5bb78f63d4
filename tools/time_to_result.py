#!/usr/bin/env python3
"""Time to result: wall and CPU seconds per simulated second, against a baseline build, in one sitting.

Runs each case with this checkout's binary and, when `--baseline WORKTREE` is given, with the binary
and scene files of another commit's worktree (`git worktree add /tmp/base <commit>`, then
`cargo build --release` there), the two interleaved case by case so that both see the machine in
the same state. Each run is one `exnb run` process writing no volumes and no checkpoints. For each
it reports steps, wall and CPU seconds per simulated second, peak memory, mean particles, the
per-phase cost (ms per step, ns per active voxel, ns per particle for the particle phases), the
kinetic energy at the end, the worst volume drift and the largest local CFL number met, and for
paired runs the ratios new / baseline. With `--reference`, each scene the cases name is also run
once with full-domain FLIP at `--reference-cfl` (this checkout's binary, after the timed pairs, not
timed against anything): a reference for the kinetic energy that neither build's method sets, so a
build that matches the baseline's energy is not mistaken for the accurate one. Every run then
reports its kinetic energy at the end against that reference. Writes everything to
OUT/time_to_result.json (atomically).

Usage:
    tools/time_to_result.py [--baseline WORKTREE] [--cases a,b] [--repeat N] [--out DIR]
                            [--seconds S] [--set KEY=VALUE]... [--baseline-set KEY=VALUE]...
                            [--reference] [--reference-cfl C]

Cases (scene, method, resolution, simulated seconds):
    flip05-nbflip   scenes/flip05.toml, nbflip, 128^3, 0.4 s (mantaflow's NB-FLIP example)
    flip05-exnb     scenes/flip05.toml, exnb, 128^3, 0.4 s
    dam256-exnb     scenes/dam_break.toml, exnb, 256x128x64 (the paper's Figure 3), 0.4 s
    dam256-nbflip   scenes/dam_break.toml, nbflip, 256x128x64, 0.4 s
Only the Python standard library is used.
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

from volume import fps  # the scene's frame rate, read as tools/volume.py reads it

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CASES = {
    "flip05-nbflip": ("flip05", "nbflip", None),
    "flip05-exnb": ("flip05", "exnb", None),
    "dam256-exnb": ("dam_break", "exnb", 256),
    "dam256-nbflip": ("dam_break", "nbflip", 256),
}
PARTICLE_PHASES = ["advect", "position_correct", "grid_transfer", "surface_reconstruct", "reseed"]


def run(binary, scenes, case, seconds, sets, spec=None):
    """One `exnb run` of `case` (or of `spec`, a (scene, method, resolution) it names)."""
    scene, method, resolution = spec or CASES[case]
    scene_file = os.path.join(scenes, f"{scene}.toml")
    frames = max(1, round(seconds * fps(scene_file)))
    with tempfile.TemporaryDirectory(prefix="exnb-ttr-") as out:
        cmd = [binary, "run", scene_file, "--method", method, "--frames", str(frames), "--quiet",
               "--set", "output.vdb=false", "--set", "output.checkpoint_every=0"]
        if resolution:
            cmd += ["--resolution", str(resolution)]
        for s in sets:
            cmd += ["--set", s]
        shown = " ".join(["exnb", "run", os.path.relpath(scene_file, ROOT)] + cmd[3:])
        cmd += ["--out", out]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.monotonic()
        r = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.monotonic() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if r.returncode != 0:
            sys.exit(f"tools/time_to_result.py: `{shown}` ({binary}) failed:\n{r.stderr.strip()}")
        with open(os.path.join(out, "summary.json")) as f:
            summary = json.load(f)
        with open(os.path.join(out, "stats.jsonl")) as f:
            steps = [json.loads(line) for line in f if line.strip()]
    steps = [s for s in steps if s.get("dt", 0) > 0]
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    simulated = summary["simulated_seconds"]
    v0 = summary["volume_start"]
    n = len(steps)
    phases = {}
    for s in steps:
        for k, v in s["timings_ms"].items():
            if k != "output":
                phases[k] = phases.get(k, 0.0) + v
    voxels = sum(s["active_voxels"] for s in steps) / n
    particles = sum(s["particles"] for s in steps) / n
    per_phase = {}
    for k, total in sorted(phases.items(), key=lambda kv: -kv[1]):
        ms = total / n
        row = {"ms_per_step": ms, "ns_per_voxel": ms * 1e6 / voxels}
        if k in PARTICLE_PHASES and particles > 0:
            row["ns_per_particle"] = ms * 1e6 / particles
        per_phase[k] = row
    particle_ms = sum(per_phase[k]["ms_per_step"] for k in PARTICLE_PHASES if k in per_phase)
    return {
        "case": case,
        "command": shown,
        "binary": binary,
        "steps": n,
        "simulated_seconds": simulated,
        "wall_seconds": wall,
        "cpu_seconds": cpu,
        "wall_per_simulated_s": wall / simulated,
        "cpu_per_simulated_s": cpu / simulated,
        "step_wall_s": summary["wall_seconds"],
        "mean_step_ms": sum(s["timings_ms"]["total"] for s in steps) / n,
        "peak_memory_bytes": summary["peak_memory_bytes"],
        "mean_active_voxels": voxels,
        "mean_particles": particles,
        "particle_phases_ns_per_particle": particle_ms * 1e6 / particles if particles else None,
        "kinetic_energy_end": steps[-1]["kinetic_energy"],
        "volume_worst": max((s["liquid_volume"] / v0 - 1.0 for s in steps), key=abs),
        "volume_end": steps[-1]["liquid_volume"] / v0 - 1.0,
        "max_cfl": max(s.get("max_local_cfl", s["cfl"]) for s in steps),
        "mean_cfl": sum(s["cfl"] for s in steps) / n,
        "phases": per_phase,
        # Per step: simulated time, kinetic energy (J), relative volume error.
        "series": [[s["time"], s["kinetic_energy"], s["liquid_volume"] / v0 - 1.0] for s in steps],
    }


def scene_of(case):
    """The scene and resolution a case runs: what its FLIP reference shares with it."""
    scene, _, resolution = CASES[case]
    return f"{scene}-{resolution or 'scene'}", scene, resolution


def reference_runs(a, cases, rows):
    """Full-domain FLIP once per scene and resolution the cases name; each timed run in `rows` gets
    `kinetic_energy_vs_reference` (relative)."""
    refs = {}
    for c in cases:
        key, scene, resolution = scene_of(c)
        if key in refs:
            continue
        r = run(a.exnb, os.path.join(ROOT, "scenes"), f"{key}-flip", a.seconds,
                a.sets + [f"solver.cfl={a.reference_cfl}"], spec=(scene, "flip", resolution))
        r["build"] = "reference"
        refs[key] = r
        print(f"{key}-flip reference (CFL {a.reference_cfl:g}): steps {r['steps']}  KE {r['kinetic_energy_end']:8.3f}"
              f"  vol {100 * r['volume_worst']:+.2f} %", flush=True)
    for r in rows:
        ref = refs[scene_of(r["case"])[0]]
        r["kinetic_energy_vs_reference"] = r["kinetic_energy_end"] / ref["kinetic_energy_end"] - 1.0
        print(f"{r['case']:15s} {r['build']:8s} (repeat {r['repeat']}) KE against the FLIP reference"
              f" {100 * r['kinetic_energy_vs_reference']:+.2f} %")
    return list(refs.values())


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", help="a worktree of another commit with target/release/exnb built")
    ap.add_argument("--cases", default="flip05-nbflip,flip05-exnb,dam256-exnb")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=0.4)
    ap.add_argument("--out", default="results/time-to-result")
    ap.add_argument("--set", action="append", default=[], dest="sets")
    ap.add_argument("--baseline-set", action="append", default=[], dest="base_sets")
    ap.add_argument("--exnb", default=os.path.join(ROOT, "target", "release", "exnb"))
    ap.add_argument("--reference", action="store_true",
                    help="also run each scene with full-domain FLIP as the kinetic energy's reference")
    ap.add_argument("--reference-cfl", type=float, default=2.0)
    a = ap.parse_args()
    cases = a.cases.split(",")
    for c in cases:
        if c not in CASES:
            sys.exit(f"tools/time_to_result.py: unknown case {c!r}; known: {', '.join(CASES)}")
    builds = [("new", a.exnb, os.path.join(ROOT, "scenes"), a.sets)]
    if a.baseline:
        base_bin = os.path.join(a.baseline, "target", "release", "exnb")
        if not os.access(base_bin, os.X_OK):
            sys.exit(f"tools/time_to_result.py: {base_bin} is missing: run `cargo build --release` in {a.baseline}")
        builds.insert(0, ("baseline", base_bin, os.path.join(a.baseline, "scenes"), a.base_sets))
    rows = []
    for rep in range(a.repeat):
        for c in cases:
            # Interleaved, the order alternating between repeats.
            order = builds if rep % 2 == 0 else builds[::-1]
            for name, binary, scenes, sets in order:
                r = run(binary, scenes, c, a.seconds, sets)
                r["build"] = name
                r["repeat"] = rep
                rows.append(r)
                print(f"{c:15s} {name:8s} steps {r['steps']:4d}  wall/sim-s {r['wall_per_simulated_s']:7.1f}"
                      f"  cpu/sim-s {r['cpu_per_simulated_s']:7.1f}  ms/step {r['mean_step_ms']:7.1f}"
                      f"  particles {r['mean_particles']:8.0f}  KE {r['kinetic_energy_end']:8.3f}"
                      f"  vol {100 * r['volume_worst']:+.2f} %  max CFL {r['max_cfl']:.1f}", flush=True)
    references = reference_runs(a, cases, rows) if a.reference else []
    ratios = []
    if a.baseline:
        for c in cases:
            for rep in range(a.repeat):
                b = next(r for r in rows if r["case"] == c and r["repeat"] == rep and r["build"] == "baseline")
                n = next(r for r in rows if r["case"] == c and r["repeat"] == rep and r["build"] == "new")
                ratios.append({
                    "case": c,
                    "repeat": rep,
                    "wall_per_simulated_s": n["wall_per_simulated_s"] / b["wall_per_simulated_s"],
                    "cpu_per_simulated_s": n["cpu_per_simulated_s"] / b["cpu_per_simulated_s"],
                    "steps": n["steps"] / b["steps"],
                    "kinetic_energy_end": n["kinetic_energy_end"] / b["kinetic_energy_end"] - 1.0,
                    "volume_worst_difference": n["volume_worst"] - b["volume_worst"],
                })
                x = ratios[-1]
                print(f"{c:15s} new/baseline: wall {x['wall_per_simulated_s']:.3f}  cpu {x['cpu_per_simulated_s']:.3f}"
                      f"  steps {x['steps']:.3f}  KE {100 * x['kinetic_energy_end']:+.2f} %"
                      f"  volume {100 * x['volume_worst_difference']:+.2f} points")
    os.makedirs(a.out, exist_ok=True)
    path = os.path.join(a.out, "time_to_result.json")
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump({"runs": rows, "ratios": ratios, "baseline": a.baseline, "references": references},
                  f, indent=1)
    os.replace(tmp, path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
