#!/usr/bin/env python3
"""Markdown tables from `exnb bench scale` JSON: one row per size, then per phase its time, ns per
active voxel and ratio to the floor (results/README.md quotes these tables).

    exnb bench scale --out scale.json > /dev/null && tools/scale_table.py scale.json
"""
import json
import sys


def main(path):
    rows = [r for r in json.load(open(path)) if "error" not in r]
    print("| cells | active voxels | particles | step | ns/voxel | effective CFL (steps / ideal) | CG iter | s/iter (× floor) | MG setup | memory_bytes | peak RSS | RSS/memory (less the program's own) | RSS B/voxel |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        c = r["cells"]
        print(
            f"| {c[0]}×{c[1]}×{c[2]} | {r['active_voxels']/1e6:.2f} M | {r['particles']/1e6:.2f} M "
            f"| {r['step_s']:.3f} s | {r['ns_per_active_voxel']:.0f} | {r['effective_cfl']:.2f} / {r['cfl']:g}"
            f"{' (%.2f)' % r['steps_over_ideal'] if 'steps_over_ideal' in r else ''} "
            f"| {r['cg_iterations']:.1f} | {r['cg_iteration_s']*1e3:.1f} ms ({r['cg_iteration_over_floor']:.1f}×) "
            f"| {r.get('cg_setup_s', float('nan'))*1e3:.0f} ms "
            f"| {r['memory_bytes']/1e6:.0f} MB | {r['peak_rss_bytes']/1e6:.0f} MB | {r['rss_over_memory']:.2f}"
            f"{' (%.2f)' % r['rss_growth_over_memory'] if 'rss_growth_over_memory' in r else ''} "
            f"| {r['rss_per_active_voxel']:.0f} |"
        )
    print()
    phases = []
    for r in rows:
        for p in r["phases"]:
            if p["phase"] not in phases:
                phases.append(p["phase"])
    head = " | ".join(f"{r['cells'][0]}" for r in rows)
    print(f"| phase (time, ns/voxel, × floor) | {head} |")
    print("|---|" + "---|" * len(rows))
    for ph in phases:
        cells = []
        for r in rows:
            p = next((p for p in r["phases"] if p["phase"] == ph), None)
            cells.append(
                "–" if p is None else
                f"{p['seconds']*1e3:.0f} ms, {p['ns_per_active_voxel']:.0f}, {p['over_floor']:.0f}×"
            )
        kind = "" if next(p for r in rows for p in r["phases"] if p["phase"] == ph)["grid_phase"] else " (per particle)"
        print(f"| {ph}{kind} | " + " | ".join(cells) + " |")
    bw = ", ".join(f"{r['copy_bandwidth']/1e9:.1f}" for r in rows)
    print(f"\nCopy bandwidth measured by each run (GB/s, read + written): {bw}; {rows[0]['threads']} threads.")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "scale.json")
