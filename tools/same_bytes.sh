#!/usr/bin/env bash
# Fingerprints what a build of exnb writes for the three paper scenes and all four methods (small
# resolution, a few frames): one sha256 per frame file, per checkpoint and per stats.jsonl with
# the wall-clock timings removed. A refactoring that must not change behaviour gives the same list before and
# after:
#   tools/same_bytes.sh BINARY > before.txt; (change, rebuild); tools/same_bytes.sh BINARY > after.txt
#   diff before.txt after.txt
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-target/release/exnb}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for scene in dam_break drop_pool obstacle_course; do
  for method in levelset nbflip exnb flip; do
    out="$work/$scene-$method"
    "$bin" run "scenes/$scene.toml" --method "$method" --resolution 32 --frames 3 --quiet \
      --set output.particles=true --set output.mesh=true --threads 2 --out "$out"
    for f in "$out"/*.vdb "$out"/*.ply "$out"/checkpoint.bin; do
      echo "$(sha256sum < "$f" | cut -c1-16) $scene $method $(basename "$f")"
    done
    python3 -c '
import json, sys
for line in open(sys.argv[1]):
    d = json.loads(line); d.pop("timings_ms", None); print(json.dumps(d, sort_keys=True))
' "$out/stats.jsonl" | sha256sum | cut -c1-16 | sed "s/\$/ $scene $method stats.jsonl/"
  done
done
