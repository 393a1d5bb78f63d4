#!/usr/bin/env python3
"""How well a run's steps used the CFL number it asked for, from its `stats.jsonl`.

    tools/steps.py out/flip05/stats.jsonl --cfl 5 --max-dt 1

Prints JSON: steps, simulated seconds, mean seconds per step, wall seconds per simulated
second, mean particles, mean effective CFL (max |u|·dt/h of each step), and `steps_over_ideal`:
the steps taken over the steps the plain CFL limit (`cfl` cells at each step's own largest
speed, capped at `max_dt`) would need for the same time; 1 means every step travelled the CFL
number. `--after T` leaves out the steps before simulated time T (the flow starting from rest).
"""
import argparse
import json


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stats")
    ap.add_argument("--cfl", type=float, required=True, help="the run's solver.cfl")
    ap.add_argument("--max-dt", type=float, default=float("inf"), help="the run's time.max_dt")
    ap.add_argument("--after", type=float, default=0.0, help="skip steps starting before this time")
    a = ap.parse_args()
    rows = [json.loads(l) for l in open(a.stats) if l.strip()]
    rows = [r for r in rows if "step" in r and r["dt"] > 0 and r["time"] - r["dt"] >= a.after - 1e-12]
    if not rows:
        raise SystemExit(f"{a.stats}: no steps after t = {a.after}")
    n = len(rows)
    sim = sum(r["dt"] for r in rows)
    wall = sum(r["timings_ms"]["total"] for r in rows) * 1e-3
    ideal = sum(max(r["cfl"] / a.cfl, r["dt"] / a.max_dt) for r in rows)
    print(json.dumps({
        "steps": n,
        "simulated_s": round(sim, 6),
        "step_s": round(wall / n, 4),
        "wall_per_simulated_s": round(wall / sim, 2),
        "particles": round(sum(r["particles"] for r in rows) / n),
        "effective_cfl": round(sum(r["cfl"] for r in rows) / n, 3),
        "steps_over_ideal": round(n / ideal, 3),
    }, indent=1))


if __name__ == "__main__":
    main()
