#!/usr/bin/env bash
# The test command: installs what the tests need on a fresh Debian machine (OpenVDB's own tools and
# Python binding, which check the files exnb writes), then runs the whole suite in release mode.
# Extra arguments go to `cargo test` (e.g. `tools/test.sh --test grid`).
set -euo pipefail
cd "$(dirname "$0")/.."

need=()
command -v vdb_print >/dev/null 2>&1 || need+=(libopenvdb-tools)
/usr/bin/python3 -c "import pyopenvdb" >/dev/null 2>&1 || need+=(python3-openvdb)
if [ ${#need[@]} -gt 0 ]; then
  echo "tools/test.sh: installing ${need[*]}" >&2
  sudo=""
  [ "$(id -u)" = 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${need[@]}"
fi

exec cargo test --release "$@"
