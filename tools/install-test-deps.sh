#!/usr/bin/env bash
# Installs what the tests need on a fresh Debian machine, if missing: OpenVDB's own tools and
# Python binding, which check the files exnb writes, and OpenMPI with libclang (the `mpi` feature
# builds rsmpi's bindings against the system's MPI; its tests run exnb under mpirun), and Blender
# (tests/render.rs renders written frames with tools/render.py). The test
# command (README.md, .ci/run) is
#   tools/install-test-deps.sh && cargo test --release --features mpi
set -euo pipefail
cd "$(dirname "$0")/.."

need=()
command -v vdb_print >/dev/null 2>&1 || need+=(libopenvdb-tools)
/usr/bin/python3 -c "import pyopenvdb" >/dev/null 2>&1 || need+=(python3-openvdb)
command -v mpirun >/dev/null 2>&1 || need+=(openmpi-bin)
[ -e /usr/lib/x86_64-linux-gnu/openmpi/include/mpi.h ] || [ -e /usr/include/mpi.h ] ||
  command -v mpicc >/dev/null 2>&1 || need+=(libopenmpi-dev)
ls /usr/lib/llvm-*/lib/libclang.so >/dev/null 2>&1 || need+=(libclang-dev clang)
command -v blender >/dev/null 2>&1 || need+=(blender)
if [ ${#need[@]} -gt 0 ]; then
  echo "tools/install-test-deps.sh: installing ${need[*]}" >&2
  sudo=""
  [ "$(id -u)" = 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${need[@]}"
fi

