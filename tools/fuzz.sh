#!/usr/bin/env bash
# Runs exnb's coverage-guided fuzz targets (cargo-fuzz, nightly toolchain) for a given time each.
#   tools/fuzz.sh [SECONDS] [TARGET...]        targets: scene vdb checkpoint parts (default: all)
# Each target runs without a sanitizer (the readers are safe Rust) under a 4 GB address-space
# limit, so an over-allocation fails as a crash; libFuzzer also stops at 2 GB resident and at 10 s
# per input. The working corpus is fuzz/corpus/TARGET (seeded from tests/corpus/TARGET and the
# reference files); every crashing input is copied into tests/corpus/TARGET, where
# tests/fuzz_corpus.rs replays it on stable Rust. Prints each target's execution count.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-60}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(scene vdb checkpoint parts)
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz
status=0
for t in "${targets[@]}"; do
  mkdir -p "fuzz/corpus/$t" "fuzz/artifacts/$t" "tests/corpus/$t"
  cp -n tests/corpus/"$t"/* "fuzz/corpus/$t/" 2>/dev/null || true
  [ "$t" = vdb ] && cp -n tests/data/openvdb-reference/*.vdb "fuzz/corpus/$t/"
  log="fuzz/artifacts/$t/run.log"
  (
    cd fuzz
    ulimit -v 4194304
    cargo +nightly fuzz run --sanitizer none --release "$t" "corpus/$t" -- \
      -max_total_time="$secs" -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 \
      -artifact_prefix="artifacts/$t/"
  ) >"$log" 2>&1 || status=1
  runs=$(grep -E '^stat::number_of_executed_units' "$log" | awk '{print $2}' | tail -n 1)
  echo "$t: ${runs:-?} executions in ${secs} s$([ $status = 0 ] || echo ', FOUND A CRASH: see '"$log")"
  for a in fuzz/artifacts/"$t"/crash-* fuzz/artifacts/"$t"/oom-* fuzz/artifacts/"$t"/timeout-*; do
    [ -e "$a" ] && cp "$a" "tests/corpus/$t/"
  done
done
exit $status
