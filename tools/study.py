#!/usr/bin/env python3
"""The speed-accuracy study: what each knob buys and what it costs, on one validation case.

Runs `exnb validate CASE` (one process per run, so each run's peak memory is its own) over
method x resolution x pressure tolerance x particles per cell x CFL number, and writes

    DIR/study.csv    one row per run: the knobs, the case's headline error and its other measures,
                     seconds per simulated second, peak resident memory, particle count
    DIR/study.json   the same rows with every field `exnb validate` printed
    DIR/study.png    error (log, up) against cost (log, right), one colour per method (red exnb,
                     blue nbflip, green levelset, grey flip); black rings mark the Pareto front,
                     the runs no other run beats on both error and cost
    DIR/pareto.txt   the Pareto-front runs, cheapest first

By default the sweep is one knob at a time around a baseline (the case's scene file values, method
--base, default exnb), plus every method at every resolution: about twenty runs. --grid runs the
full product.

Usage:
    tools/study.py [--case sloshing] [--out DIR] [--methods levelset,nbflip,exnb]
                   [--resolutions 32,64] [--tolerances 1e-3,1e-6] [--ppc 4,8,16] [--cfl 1,2,4]
                   [--base exnb] [--grid] [--reuse] [--exnb PATH]

Cases: sloshing (error: |period / linear theory - 1|), dam_collapse (error: RMS relative error of
the surge front against Martin & Moyce 1952), zalesak and enright (error: symmetric difference
with the exact shape after the cycle / volume), still_obstacles (error: largest spurious speed).
Particles per cell does not apply to levelset and is not varied for it. Only the Python standard
library is used.
"""
import argparse
import csv
import json
import math
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from table1 import Canvas  # noqa: E402  (the hand-written PNG canvas)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
COLOURS = {"exnb": (220, 40, 40), "nbflip": (40, 80, 220), "levelset": (30, 160, 60), "flip": (120, 120, 120)}
KNOBS = ["method", "resolution", "tolerance", "ppc", "cfl"]


def exnb_binary(path):
    if path:
        return path
    subprocess.run(["cargo", "build", "--release", "--quiet"], cwd=ROOT, check=True)
    return os.path.join(ROOT, "target", "release", "exnb")


def run(exe, case, knobs, out, reuse):
    name = "-".join(f"{k}{knobs[k]}" for k in KNOBS if knobs.get(k) is not None)
    path = os.path.join(out, "runs", f"{name}.json")
    if reuse and os.path.exists(path):
        with open(path) as f:
            return json.load(f)
    cmd = [exe, "validate", case, "--method", knobs["method"], "--quiet", "--out", path]
    if knobs.get("resolution") is not None:
        cmd += ["--resolution", str(knobs["resolution"])]
    if knobs.get("tolerance") is not None:
        cmd += ["--set", f"pressure.tolerance={knobs['tolerance']}"]
    if knobs.get("ppc") is not None:
        cmd += ["--set", f"particles.per_cell={knobs['ppc']}"]
    if knobs.get("cfl") is not None:
        cmd += ["--set", f"solver.cfl={knobs['cfl']}"]
    print("study:", " ".join(cmd[1:]), file=sys.stderr, flush=True)
    r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if r.returncode != 0:
        print(f"study: run failed ({r.returncode}): {r.stderr.strip()}", file=sys.stderr)
        return None
    with open(path) as f:
        return json.load(f)


def sweep(a):
    methods = a.methods.split(",")
    res = [int(x) for x in a.resolutions.split(",")]
    tols = [float(x) for x in a.tolerances.split(",")]
    ppcs = [int(x) for x in a.ppc.split(",")]
    cfls = [float(x) for x in a.cfl.split(",")]
    runs = []
    if a.grid:
        for m in methods:
            for r in res:
                for t in tols:
                    for p in (ppcs if m != "levelset" else [None]):
                        for c in cfls:
                            runs.append(dict(method=m, resolution=r, tolerance=t, ppc=p, cfl=c))
    else:
        base = a.base
        for m in methods:
            for r in res:
                runs.append(dict(method=m, resolution=r))
        for t in tols:
            runs.append(dict(method=base, tolerance=t))
        if base != "levelset":
            for p in ppcs:
                runs.append(dict(method=base, ppc=p))
        for c in cfls:
            runs.append(dict(method=base, cfl=c))
    seen, out = set(), []
    for k in runs:
        key = tuple(k.get(n) for n in KNOBS)
        if key not in seen:
            seen.add(key)
            out.append(k)
    return out


def pareto(rows):
    """Indices of the rows no other row beats on both error and cost."""
    front = []
    for i, r in enumerate(rows):
        if not any((o["error"] <= r["error"] and o["cost"] <= r["cost"]) and
                   (o["error"] < r["error"] or o["cost"] < r["cost"]) for o in rows):
            front.append(i)
    return sorted(front, key=lambda i: rows[i]["cost"])


def plot(path, rows, front):
    w, h, pad = 640, 420, 40
    canvas = Canvas(w, h)
    put, line = canvas.put, canvas.line
    pos = [r for r in rows if r["error"] > 0 and r["cost"] > 0]
    if not pos:
        canvas.save(path)
        return {}
    lx = [math.log10(r["cost"]) for r in pos]
    ly = [math.log10(r["error"]) for r in pos]
    x0, x1 = math.floor(min(lx)), math.ceil(max(lx) + 1e-9)
    y0, y1 = math.floor(min(ly)), math.ceil(max(ly) + 1e-9)
    x1, y1 = max(x1, x0 + 1), max(y1, y0 + 1)
    sx = lambda v: round(pad + (w - 2 * pad) * (math.log10(v) - x0) / (x1 - x0))
    sy = lambda v: round(h - pad - (h - 2 * pad) * (math.log10(v) - y0) / (y1 - y0))
    line(pad, h - pad, w - pad, h - pad, (0, 0, 0))
    line(pad, pad, pad, h - pad, (0, 0, 0))
    for d in range(x0, x1 + 1):  # decade ticks
        x = round(pad + (w - 2 * pad) * (d - x0) / (x1 - x0))
        line(x, h - pad, x, h - pad + 6, (0, 0, 0))
    for d in range(y0, y1 + 1):
        y = round(h - pad - (h - 2 * pad) * (d - y0) / (y1 - y0))
        line(pad - 6, y, pad, y, (0, 0, 0))
    fr = [rows[i] for i in front if rows[i] in pos]
    for a, b in zip(fr, fr[1:]):
        line(sx(a["cost"]), sy(a["error"]), sx(b["cost"]), sy(b["error"]), (0, 0, 0))
    for r in pos:
        cx, cy, c = sx(r["cost"]), sy(r["error"]), COLOURS.get(r["method"], (0, 0, 0))
        for dx in range(-3, 4):
            for dy in range(-3, 4):
                if dx * dx + dy * dy <= 9:
                    put(cx + dx, cy + dy, c)
    for r in fr:
        cx, cy = sx(r["cost"]), sy(r["error"])
        for k in range(64):
            t = 2 * math.pi * k / 64
            put(round(cx + 6 * math.cos(t)), round(cy + 6 * math.sin(t)), (0, 0, 0))
    canvas.save(path)
    return {"cost_decades": [x0, x1], "error_decades": [y0, y1]}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", default="sloshing")
    ap.add_argument("--out", default=None)
    ap.add_argument("--methods", default="levelset,nbflip,exnb")
    ap.add_argument("--resolutions", default="32,64")
    ap.add_argument("--tolerances", default="1e-3,1e-6")
    ap.add_argument("--ppc", default="4,8,16")
    ap.add_argument("--cfl", default="1,2,4")
    ap.add_argument("--base", default="exnb", help="the method the one-knob sweeps use")
    ap.add_argument("--grid", action="store_true")
    ap.add_argument("--reuse", action="store_true")
    ap.add_argument("--exnb", default=None, help="the exnb binary (default: build target/release/exnb)")
    a = ap.parse_args()
    out = a.out or os.path.join(ROOT, "out", f"study-{a.case}")
    os.makedirs(os.path.join(out, "runs"), exist_ok=True)
    exe = exnb_binary(a.exnb)
    rows = []
    for knobs in sweep(a):
        r = run(exe, a.case, knobs, out, a.reuse)
        if r is None:
            continue
        r["knobs"] = knobs
        r["cost"] = r["wall_per_simulated_s"]
        rows.append(r)
    if not rows:
        sys.exit("study: no run succeeded")
    front = pareto(rows)
    for i, r in enumerate(rows):
        r["pareto"] = i in front
    measure_keys = sorted({k for r in rows for k in r["measures"]})
    cols = KNOBS + ["error_name", "error", "wall_per_simulated_s", "peak_rss_mib", "mean_particles",
                    "steps", "pareto"] + measure_keys
    tmp = os.path.join(out, "study.csv.tmp")
    with open(tmp, "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(cols)
        for r in rows:
            k = r["knobs"]
            vals = [r["method"], r["resolution"], k.get("tolerance", ""), k.get("ppc", ""), k.get("cfl", ""),
                    r["error_name"], f"{r['error']:.6g}", f"{r['cost']:.4g}", f"{r['peak_rss_bytes'] / 2**20:.1f}",
                    f"{r['mean_particles']:.0f}", r["steps"], int(r["pareto"])]
            vals += [f"{r['measures'].get(m, float('nan')):.6g}" for m in measure_keys]
            wr.writerow(vals)
    os.replace(tmp, os.path.join(out, "study.csv"))
    axes = plot(os.path.join(out, "study.png"), rows, front)
    tmp = os.path.join(out, "study.json.tmp")
    with open(tmp, "w") as f:
        json.dump({"case": a.case, "axes": axes, "rows": rows}, f, indent=1)
    os.replace(tmp, os.path.join(out, "study.json"))
    lines = [f"{'method':>9} {'res':>4} {'tol':>7} {'ppc':>4} {'cfl':>4} {'error':>10} {'s/sim s':>8} {'MiB':>6} {'particles':>9}"]
    for i in front:
        r, k = rows[i], rows[i]["knobs"]
        lines.append(f"{r['method']:>9} {r['resolution']:>4} {str(k.get('tolerance', '')):>7} {str(k.get('ppc', '')):>4} "
                     f"{str(k.get('cfl', '')):>4} {r['error']:>10.4g} {r['cost']:>8.3g} "
                     f"{r['peak_rss_bytes'] / 2**20:>6.1f} {r['mean_particles']:>9.0f}")
    text = f"Pareto front of {a.case} ({rows[0]['error_name']} against seconds per simulated second):\n" + "\n".join(lines)
    with open(os.path.join(out, "pareto.txt"), "w") as f:
        f.write(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
