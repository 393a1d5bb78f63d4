#!/usr/bin/env python3
"""Measures how well each method holds the liquid's volume on the repository's scenes.

Runs every (scene, method) for a number of simulated seconds with `exnb run` (no volumes written,
no checkpoints), reads each run's stats.jsonl and reports the worst and final relative volume
error against the initial volume, the mean time per step and the mean particle count. Prints a
table and writes every number to OUT/volume.json (atomically).

Usage:
    tools/volume.py [--out DIR] [--seconds S] [--scenes a,b] [--methods a,b]
                    [--resolution N] [--set KEY=VALUE]... [--exnb PATH]

    --seconds S      simulated seconds per run (default 2)
    --resolution N   cells along each scene's longest axis (default: each scene's own)
    --set KEY=VALUE  passed to every run (e.g. --set solver.volume_correction=false)
Only the Python standard library is used.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENES = ["dam_break", "drop_pool", "obstacle_course"]
METHODS = ["exnb", "nbflip", "levelset"]


def fps(scene_file):
    """The scene's frame rate (`[time] fps`), 30 if it does not say."""
    section = None
    with open(scene_file) as f:
        for line in f:
            line = line.split("#", 1)[0].strip()
            if line.startswith("["):
                section = line.strip("[]").strip()
            elif section == "time" and line.startswith("fps"):
                return float(line.split("=", 1)[1])
    return 30.0


def measure(exnb, scene, method, seconds, resolution, sets):
    scene_file = os.path.join(ROOT, "scenes", f"{scene}.toml")
    frames = max(1, round(seconds * fps(scene_file)))
    with tempfile.TemporaryDirectory(prefix="exnb-volume-") as out:
        cmd = [exnb, "run", scene_file, "--method", method, "--frames", str(frames), "--quiet",
               "--set", "output.vdb=false", "--set", "output.checkpoint_every=0"]
        if resolution:
            cmd += ["--resolution", str(resolution)]
        for s in sets:
            cmd += ["--set", s]
        shown = " ".join(["exnb", "run", os.path.relpath(scene_file, ROOT)] + cmd[3:])
        cmd += ["--out", out]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            sys.exit(f"tools/volume.py: `{shown}` failed:\n{r.stderr.strip()}")
        with open(os.path.join(out, "summary.json")) as f:
            summary = json.load(f)
        with open(os.path.join(out, "stats.jsonl")) as f:
            steps = [json.loads(line) for line in f]
    v0 = summary["volume_start"]
    errors = [s["liquid_volume"] / v0 - 1.0 for s in steps]
    return {
        "scene": scene,
        "method": method,
        "cells": summary["cells"],
        "frames": frames,
        "steps": len(steps),
        "worst": max(errors, key=abs),
        "final": errors[-1],
        "mean_step_ms": sum(s["timings_ms"]["total"] for s in steps) / len(steps),
        "mean_particles": sum(s["particles"] for s in steps) / len(steps),
        "command": shown,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="results/volume")
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--resolution", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], dest="sets")
    ap.add_argument("--exnb", default=os.path.join(ROOT, "target", "release", "exnb"))
    a = ap.parse_args()
    if not os.path.exists(a.exnb):
        sys.exit(f"tools/volume.py: {a.exnb} not found: run `cargo build --release` first")
    if not a.seconds > 0:
        sys.exit("tools/volume.py: --seconds must be positive")
    scenes = a.scenes.split(",")
    for scene in scenes:
        if not os.path.exists(os.path.join(ROOT, "scenes", f"{scene}.toml")):
            sys.exit(f"tools/volume.py: --scenes: no scenes/{scene}.toml")
    rows = []
    print(f"{'scene':16} {'method':9} {'cells':>12} {'worst':>8} {'final':>8} {'ms/step':>8} {'particles':>10}")
    for scene in scenes:
        for method in a.methods.split(","):
            r = measure(a.exnb, scene, method, a.seconds, a.resolution, a.sets)
            rows.append(r)
            cells = "×".join(str(c) for c in r["cells"])
            print(f"{scene:16} {method:9} {cells:>12} {100 * r['worst']:+7.2f}% {100 * r['final']:+7.2f}%"
                  f" {r['mean_step_ms']:8.0f} {r['mean_particles']:10.0f}", flush=True)
    os.makedirs(a.out, exist_ok=True)
    path = os.path.join(a.out, "volume.json")
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump({"seconds": a.seconds, "sets": a.sets, "runs": rows}, f, indent=1)
    os.replace(tmp, path)
    print(f"tools/volume.py: wrote {path}")


if __name__ == "__main__":
    main()
