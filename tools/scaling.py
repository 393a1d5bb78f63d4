#!/usr/bin/env python3
"""Distributed runs measured (a benchmark, not a test): the dam break at each size and for each
method on 1 rank x 2 threads, 2 ranks x 1 thread and 4 ranks x 1 thread (oversubscribed on 2
cores: its times mean nothing, its halo, particle and reduction volumes are what a 4-way split
sends), then per method a model of strong and weak scaling to 64 and 512 ranks built from those
volumes.

    cargo build --release --features mpi
    tools/scaling.py [--sizes 256,512] [--methods levelset,exnb,nbflip]
                     [--out results/scaling.json] [--bin target/release/exnb]

Per run and per rank: the mean step time (steps after the first), bytes sent and seconds inside
collectives per step, collective calls per step, owned active voxels and ghost tiles. The model
and its assumptions are printed as a markdown section (results/README.md quotes it).
"""
import argparse
import json
import math
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# The dam break's first frame at these fps takes a few steps at each size.
FPS = {128: 25, 256: 40, 512: 40, 1024: 100}


def run(binary, method, size, ranks, threads):
    out = tempfile.mkdtemp(prefix=f"exnb-scaling-{method}-{size}-{ranks}-")
    args = [
        binary, "run", os.path.join(ROOT, "scenes/dam_break.toml"),
        "--method", method, "--resolution", str(size), "--frames", "1",
        "--set", f"time.fps={FPS.get(size, 100)}", "--set", "output.vdb=false",
        "--set", "output.checkpoint_every=0", "--quiet", "--threads", str(threads), "--out", out,
    ]
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_btl_vader_single_copy_mechanism="none")
    if ranks > 1:
        args = ["mpirun", "--oversubscribe", "--bind-to", "none", "-n", str(ranks)] + args
    subprocess.run(args, check=True, env=env)
    steps = [json.loads(l) for l in open(os.path.join(out, "stats.jsonl"))]
    if len(steps) < 2:
        sys.exit(f"size {size}: only {len(steps)} step(s); raise FPS for it")
    later = steps[1:]
    row = {
        "method": method,
        "cells": size,
        "ranks": ranks,
        "threads": threads,
        "steps": len(steps),
        "active_voxels": steps[-1]["active_voxels"],
        "particles": steps[-1]["particles"],
        "step_s": sum(s["timings_ms"]["total"] for s in later) / len(later) / 1e3,
    }
    first, last = steps[0].get("ranks"), steps[-1].get("ranks")
    if last:
        n = len(later)
        row.update({
            "ring": last["ring"],
            "imbalance": last["imbalance"],
            "bytes_per_step": [(b - a) / n for a, b in zip(first["bytes_sent"], last["bytes_sent"])],
            "wait_s_per_step": [(b - a) / n for a, b in zip(first["wait_s"], last["wait_s"])],
            "collectives_per_step": (last["collectives"] - first["collectives"]) / n,
            "exchanges_per_step": (last["exchanges"] - first["exchanges"]) / n,
            "peers": last["peers"],
            "gathered_bytes_per_step": (last["gathered_bytes"] - first["gathered_bytes"]) / n,
            "owned_voxels": last["owned_voxels"],
            "ghost_tiles": last["ghost_tiles"],
            "owned_particles": last.get("owned_particles"),
            "particles_sent_per_step": [(b - a) / n for a, b in
                                        zip(first["particles_sent"], last["particles_sent"])],
        })
    return row


def model(rows, bandwidth=10e9, latency=2e-6):
    """Strong and weak scaling from the largest size's runs of one method (see the printed
    assumptions)."""
    size = max(r["cells"] for r in rows)
    one = next(r for r in rows if r["cells"] == size and r["ranks"] == 1)
    two = next(r for r in rows if r["cells"] == size and r["ranks"] == 2)
    four = next((r for r in rows if r["cells"] == size and r["ranks"] == 4), two)
    voxels = one["active_voxels"]
    # Compute per voxel on one core: the 2-rank run less its time in collectives.
    per_voxel = (two["step_s"] - max(two["wait_s_per_step"])) / (voxels / 2)
    # Halo bytes per rank scale with the surface of a rank's block: (V/P)^(2/3).
    halo_4 = max(four["bytes_per_step"])
    k = halo_4 / (voxels / 4) ** (2 / 3)
    calls = four["collectives_per_step"]
    exchanges = four["exchanges_per_step"]
    # A halo exchange talks to a rank's neighbours only (at most 26 blocks touch a compact one;
    # the measured 4-way split's count stands for small P); the other collectives (reductions,
    # unions, plans) are trees of log2 P rounds.
    peers = max(four["peers"])
    # Reductions in tile order gather a (tile, partial) record per tile of the whole run on every
    # rank: measured bytes per step, proportional to the run's active voxels.
    gathered_per_voxel = four["gathered_bytes_per_step"] / voxels
    out = {"assumptions": {
        "bandwidth_bytes_per_s": bandwidth, "latency_s": latency,
        "compute_s_per_voxel_one_core": per_voxel,
        "halo_bytes_per_rank": f"{k:.3g} * (V/P)^(2/3)",
        "collectives_per_step": calls,
        "halo_exchanges_per_step": exchanges,
        "latency": "exchanges * 2 us * min(P - 1, 26) + other collectives * 2 us * log2 P",
        "gathered_bytes_per_active_voxel_per_step": gathered_per_voxel,
    }, "strong": [], "weak": []}
    for kind in ("strong", "weak"):
        for p in (1, 2, 8, 64, 512):
            v = voxels if kind == "strong" else voxels * p / 2
            per_rank = v / p
            compute = per_voxel * per_rank
            halo = 0 if p == 1 else k * per_rank ** (2 / 3) / bandwidth
            gather = 0 if p == 1 else gathered_per_voxel * v / bandwidth
            neighbours = min(p - 1, max(26, peers))
            latency_s = 0 if p == 1 else latency * (
                exchanges * neighbours + (calls - exchanges) * math.log2(p))
            total = compute + halo + gather + latency_s
            out[kind].append({
                "ranks": p, "active_voxels": v, "compute_s": compute, "halo_s": halo,
                "reduction_gather_s": gather, "latency_s": latency_s, "step_s": total,
                "efficiency": (per_voxel * v / p) / total if total > 0 else 0,
            })
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="256,512")
    ap.add_argument("--methods", default="levelset,exnb,nbflip")
    ap.add_argument("--bin", default=os.path.join(ROOT, "target/release/exnb"))
    ap.add_argument("--out", default=os.path.join(ROOT, "results/scaling.json"))
    a = ap.parse_args()
    rows = []
    methods = a.methods.split(",")
    for method in methods:
        for size in [int(s) for s in a.sizes.split(",")]:
            for ranks, threads in ((1, 2), (2, 1), (4, 1)):
                r = run(a.bin, method, size, ranks, threads)
                rows.append(r)
                print(json.dumps(r), file=sys.stderr)
    models = {m: model([r for r in rows if r["method"] == m]) for m in methods}
    result = {"runs": rows, "model": models}
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    tmp = a.out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(result, f, indent=1)
    os.replace(tmp, a.out)
    print("| method | cells | ranks × threads | step | vs 1 rank | bytes sent / rank / step | in collectives / step | collectives / step | ghost tiles / rank | particles sent / rank / step |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        base = next(x for x in rows if x["cells"] == r["cells"] and x["ranks"] == 1
                    and x["method"] == r["method"])
        mb = "–" if "bytes_per_step" not in r else f"{max(r['bytes_per_step'])/1e6:.1f} MB"
        wait = "–" if "wait_s_per_step" not in r else f"{max(r['wait_s_per_step'])*1e3:.0f} ms"
        calls = "–" if "collectives_per_step" not in r else f"{r['collectives_per_step']:.0f}"
        ghosts = "–" if "ghost_tiles" not in r else f"{max(r['ghost_tiles'])}"
        note = " (oversubscribed)" if r["ranks"] > 2 else ""
        sent = ("–" if not r.get("particles_sent_per_step") or r["method"] == "levelset"
                else f"{max(r['particles_sent_per_step']):.0f}")
        print(f"| {r['method']} | {r['cells']} | {r['ranks']} × {r['threads']}{note} "
              f"| {r['step_s']:.3f} s | {r['step_s']/base['step_s']:.2f} | {mb} | {wait} "
              f"| {calls} | {ghosts} | {sent} |")
    print()
    print("| method | model | ranks | active voxels | compute | halo | reduction gathers | latency | step | efficiency |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for method, m in models.items():
        for kind in ("strong", "weak"):
            for e in m[kind]:
                print(f"| {method} | {kind} | {e['ranks']} | {e['active_voxels']/1e6:.0f} M "
                      f"| {e['compute_s']:.3f} s | {e['halo_s']*1e3:.1f} ms "
                      f"| {e['reduction_gather_s']*1e3:.1f} ms | {e['latency_s']*1e3:.1f} ms "
                      f"| {e['step_s']:.3f} s | {e['efficiency']:.0%} |")


if __name__ == "__main__":
    main()
