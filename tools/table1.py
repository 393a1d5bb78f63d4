#!/usr/bin/env python3
"""Rebuilds the paper's Table 1 and Figures 6-8 from exnb runs.

Runs the three paper scenes (Figure 1: obstacle course (approximate geometry), Figure 2: drop into a
pool, Figure 3: dam break with cylinders) with levelset, nbflip and exnb, reads each run's
stats.jsonl, prints Table 1's columns (mean per step) and writes one PNG per scene with three panels
(kinetic energy, particle count, milliseconds per step against simulated time; red exnb, blue
nbflip, green levelset). A JSON file beside the table holds every number and the plots' axis ranges.

Usage:
    tools/table1.py [--out DIR] [--factor F] [--frames N] [--scenes a,b] [--methods a,b] [--reuse]

    --factor F   multiply each scene's default resolution by F (1: the defaults; 2: the paper's for
                 Figure 3)
    --frames N   simulate N frames per run (default: each scene's own)
    --reuse      do not rerun a (scene, method) whose stats.jsonl already exists in DIR
Only the Python standard library is used (the PNGs are drawn by hand).
"""
import argparse
import json
import os
import struct
import subprocess
import sys
import zlib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENES = {
    "obstacle_course": ("Figure 1", 96),
    "drop_pool": ("Figure 2", 64),
    "dam_break": ("Figure 3", 128),
}
METHODS = ["exnb", "nbflip", "levelset"]
COLOURS = {"exnb": (220, 40, 40), "nbflip": (40, 80, 220), "levelset": (30, 160, 60)}
PARTICLE_PHASES = ["advect", "grid_transfer", "position_correct", "surface_reconstruct", "reseed", "transition"]


def run(scene, method, resolution, frames, out, reuse):
    d = os.path.join(out, f"{scene}-{method}")
    stats = os.path.join(d, "stats.jsonl")
    if reuse and os.path.exists(stats):
        return stats
    cmd = ["cargo", "run", "--release", "--quiet", "--", "run", os.path.join(ROOT, "scenes", f"{scene}.toml"),
           "--method", method, "--resolution", str(resolution), "--out", d, "--quiet",
           "--set", "output.vdb=false"]
    if frames:
        cmd += ["--frames", str(frames)]
    print("table1:", " ".join(cmd[5:]), file=sys.stderr, flush=True)
    subprocess.run(cmd, cwd=ROOT, check=True)
    return stats


def summarise(stats_path):
    rows = [json.loads(l) for l in open(stats_path)]
    n = len(rows)
    mean = lambda f: sum(f(r) for r in rows) / n
    t = lambda r, k: r["timings_ms"].get(k, 0.0)
    s = {
        "steps": n,
        "projection_s": mean(lambda r: t(r, "projection")) / 1e3,
        "total_s": mean(lambda r: t(r, "total")) / 1e3,
        "particles": mean(lambda r: r["particles"]),
    }
    s["rest_s"] = s["total_s"] - s["projection_s"]
    for k in PARTICLE_PHASES:
        s[k + "_ms"] = mean(lambda r, k=k: t(r, k))
    s["particle_total_ms"] = sum(s[k + "_ms"] for k in PARTICLE_PHASES)
    s["series"] = {
        "time": [r["time"] for r in rows],
        "kinetic_energy": [r["kinetic_energy"] for r in rows],
        "particles": [r["particles"] for r in rows],
        "step_ms": [t(r, "total") for r in rows],
    }
    return s


def png(path, w, h, pixels):
    raw = b"".join(b"\x00" + bytes(pixels[y * w * 3:(y + 1) * w * 3]) for y in range(h))
    chunk = lambda tag, data: struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
    data = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    data += chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b"")
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


class Canvas:
    """A white RGB image to draw pixels and lines on, saved as PNG."""

    def __init__(self, w, h):
        self.w, self.h = w, h
        self.px = bytearray([255] * (w * h * 3))

    def put(self, x, y, c):
        if 0 <= x < self.w and 0 <= y < self.h:
            i = (y * self.w + x) * 3
            self.px[i:i + 3] = bytes(c)

    def line(self, x0, y0, x1, y1, c):
        n = max(abs(x1 - x0), abs(y1 - y0), 1)
        for k in range(n + 1):
            self.put(round(x0 + (x1 - x0) * k / n), round(y0 + (y1 - y0) * k / n), c)

    def save(self, path):
        png(path, self.w, self.h, self.px)


def plot(path, runs):
    """Three panels side by side; each line is one method. Returns the axis ranges."""
    pw, ph, pad = 320, 220, 20
    canvas = Canvas(3 * pw, ph)
    line = canvas.line

    ranges = {}
    for p, key in enumerate(["kinetic_energy", "particles", "step_ms"]):
        ox = p * pw
        series = [(m, s["series"]["time"], s["series"][key]) for m, s in runs.items()]
        tmax = max((max(t) for _, t, _ in series if t), default=1.0) or 1.0
        vmax = max((max(v) for _, _, v in series if v), default=1.0) or 1.0
        ranges[key] = {"time_max_s": tmax, "value_max": vmax}
        line(ox + pad, ph - pad, ox + pw - pad, ph - pad, (0, 0, 0))
        line(ox + pad, pad, ox + pad, ph - pad, (0, 0, 0))
        for m, ts, vs in series:
            pts = [(ox + pad + (pw - 2 * pad) * t / tmax, ph - pad - (ph - 2 * pad) * v / vmax) for t, v in zip(ts, vs)]
            for a, b in zip(pts, pts[1:]):
                line(round(a[0]), round(a[1]), round(b[0]), round(b[1]), COLOURS[m])
    canvas.save(path)
    return ranges


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "table1"))
    ap.add_argument("--factor", type=float, default=1.0)
    ap.add_argument("--frames", type=int, default=0)
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--reuse", action="store_true")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    table = {}
    header = ("Scene", "Method", "Proj[s]", "Rest[s]", "Total[s]", "Particles", "Advect", "GridXfer",
              "PosCorr", "SurfRec", "Reseed", "Transit", "PartTotal[ms]")
    lines = ["  ".join(f"{h:>10}" for h in header)]
    for scene in a.scenes.split(","):
        fig, res = SCENES[scene]
        res = int(round(res * a.factor))
        runs = {}
        for m in a.methods.split(","):
            runs[m] = summarise(run(scene, m, res, a.frames, a.out, a.reuse))
            s = runs[m]
            cells = [fig, m, f"{s['projection_s']:.3f}", f"{s['rest_s']:.3f}", f"{s['total_s']:.3f}",
                     f"{s['particles'] / 1e3:.0f}K" if s["particles"] else "-"]
            cells += [f"{s[k + '_ms']:.1f}" if s["particles"] else "-" for k in PARTICLE_PHASES]
            cells += [f"{s['particle_total_ms']:.1f}" if s["particles"] else "-"]
            lines.append("  ".join(f"{c:>10}" for c in cells))
        png_path = os.path.join(a.out, f"{scene}.png")
        ranges = plot(png_path, runs)
        table[scene] = {"figure": fig, "resolution": res, "plot": png_path, "axes": ranges,
                        "methods": {m: {k: v for k, v in s.items() if k != "series"} for m, s in runs.items()}}
    text = "\n".join(lines)
    print(text)
    with open(os.path.join(a.out, "table1.txt"), "w") as f:
        f.write(text + "\n")
    with open(os.path.join(a.out, "table1.json"), "w") as f:
        json.dump(table, f, indent=1)


if __name__ == "__main__":
    main()
