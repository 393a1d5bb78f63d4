#!/usr/bin/env python3
"""Per-rank peak memory of distributed runs (a benchmark, not a test): the dam break's first
frame with its OpenVDB file and a checkpoint, on one process and on N ranks (oversubscribed on
this machine's cores: the times mean nothing here, the memory does), with the frame and the
checkpoint assembled on rank 0 and as rank files (`output.rank_files`).

    cargo build --release --features mpi
    tools/rank_memory.py [--sizes 384,512] [--methods levelset,exnb] [--ranks 4]
                         [--splash 96] [--splash-frames 15]
                         [--out results/rank-memory/rank_memory.json] [--bin target/release/exnb]

Per rank: its peak resident set (`summary.json`'s `peak_rss_bytes`, the kernel's VmHWM at the
end of the run, so after the frame and checkpoint were written) and its state's bytes (the last
step's `ranks.memory_bytes`: owned and ghost tiles, particles, spray, the projection's working
set). A rank's excess is its peak minus its state; the floor is the peak of the same ranks
running a scene with almost no state (the dam break at 32), what every process costs: code,
MPI's buffers, thread stacks, the allocator's arenas.

Then the spray: the obstacle course (EXNB-FLIP, the splashiest paper scene) at `--splash` cells
for `--splash-frames` frames on 1, 2 and N ranks, no files: per rank, the ballistic particles it
holds (`ranks.owned_spray`) at the step with the most, its state and its peak.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
           OMPI_MCA_btl_vader_single_copy_mechanism="none")


def run(binary, method, size, ranks, rank_files):
    out = tempfile.mkdtemp(prefix=f"exnb-rankmem-{method}-{size}-{ranks}-")
    args = [
        binary, "run", os.path.join(ROOT, "scenes/dam_break.toml"),
        "--method", method, "--resolution", str(size), "--frames", "1",
        "--set", "output.checkpoint_every=1", "--set", f"output.rank_files={str(rank_files).lower()}",
        "--quiet", "--threads", "1", "--out", out,
    ]
    if ranks > 1:
        args = ["mpirun", "--oversubscribe", "--bind-to", "none", "-n", str(ranks)] + args
    subprocess.run(args, check=True, env=ENV)
    summary = json.load(open(os.path.join(out, "summary.json")))
    last = [json.loads(l) for l in open(os.path.join(out, "stats.jsonl"))][-1]
    state = last["ranks"]["memory_bytes"] if last.get("ranks") else [last["memory_bytes"]]
    peaks = summary["peak_rss_bytes"]
    subprocess.run(["rm", "-rf", out])
    return {
        "method": method, "cells": size, "ranks": ranks, "rank_files": rank_files,
        "peak_rss_mb": [p / 2**20 for p in peaks],
        "state_mb": [s / 2**20 for s in state],
        "excess_mb": [(p - s) / 2**20 for p, s in zip(peaks, state)],
        "output_mb": summary["output_bytes"] / 2**20,
    }


def splash(binary, size, frames, ranks):
    out = tempfile.mkdtemp(prefix=f"exnb-rankmem-splash-{size}-{ranks}-")
    args = [
        binary, "run", os.path.join(ROOT, "scenes/obstacle_course.toml"), "--method", "exnb",
        "--resolution", str(size), "--frames", str(frames), "--set", "output.vdb=false",
        "--set", "output.checkpoint_every=0", "--quiet", "--threads", "1", "--out", out,
    ]
    if ranks > 1:
        args = ["mpirun", "--oversubscribe", "--bind-to", "none", "-n", str(ranks)] + args
    subprocess.run(args, check=True, env=ENV)
    steps = [json.loads(l) for l in open(os.path.join(out, "stats.jsonl"))]
    summary = json.load(open(os.path.join(out, "summary.json")))
    subprocess.run(["rm", "-rf", out])
    top = max(steps, key=lambda s: s["ballistic_particles"])
    held = top["ranks"]["owned_spray"] if top.get("ranks") else [top["ballistic_particles"]]
    state = top["ranks"]["memory_bytes"] if top.get("ranks") else [top["memory_bytes"]]
    return {
        "what": "splash", "cells": size, "ranks": ranks, "time": top["time"],
        "spray": top["ballistic_particles"], "spray_per_rank": held,
        "state_mb": [s / 2**20 for s in state],
        "peak_rss_mb": [p / 2**20 for p in summary["peak_rss_bytes"]],
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="384,512")
    ap.add_argument("--methods", default="levelset,exnb")
    ap.add_argument("--ranks", type=int, default=4)
    ap.add_argument("--splash", type=int, default=96)
    ap.add_argument("--splash-frames", type=int, default=15)
    ap.add_argument("--bin", default=os.path.join(ROOT, "target/release/exnb"))
    ap.add_argument("--out", default=os.path.join(ROOT, "results/rank-memory/rank_memory.json"))
    a = ap.parse_args()
    rows = []
    floor = run(a.bin, "levelset", 32, a.ranks, True)
    floor["what"] = "floor"
    rows.append(floor)
    for size in [int(v) for v in a.sizes.split(",") if v]:
        for method in a.methods.split(","):
            for ranks, rank_files in [(1, False), (a.ranks, False), (a.ranks, True)]:
                r = run(a.bin, method, size, ranks, rank_files)
                rows.append(r)
                print(f"{method:8s} {size:4d} ranks {ranks} rank_files {rank_files!s:5s} "
                      f"peak {' '.join(f'{p:6.0f}' for p in r['peak_rss_mb'])} MB  "
                      f"state {' '.join(f'{s:6.0f}' for s in r['state_mb'])} MB  "
                      f"excess max {max(r['excess_mb']):5.0f} MB", file=sys.stderr)
    for ranks in sorted({1, 2, a.ranks}):
        r = splash(a.bin, a.splash, a.splash_frames, ranks)
        rows.append(r)
        print(f"splash   {a.splash:4d} ranks {ranks} spray {r['spray']} at t = {r['time']:.3f} s, "
              f"per rank {r['spray_per_rank']}  state "
              f"{' '.join(f'{s:5.0f}' for s in r['state_mb'])} MB", file=sys.stderr)
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    tmp = a.out + ".tmp"
    with open(tmp, "w") as f:
        json.dump({"floor_peak_mb": max(floor["peak_rss_mb"]), "runs": rows}, f, indent=1)
    os.replace(tmp, a.out)
    print(f"floor (dam break at 32 on {a.ranks} ranks): {max(floor['peak_rss_mb']):.0f} MB a rank",
          file=sys.stderr)


if __name__ == "__main__":
    main()
