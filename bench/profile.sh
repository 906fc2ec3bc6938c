#!/usr/bin/env bash
# Where the time of a benchmark case goes: builds ConeDEM with debug info (Release flags plus -g,
# in build-prof/), samples one run with `perf record` and prints the share per function.
#
# usage: bench/profile.sh [bench arguments...]      (default: dense --n 25000 --steps 1000)
#   e.g. bench/profile.sh penetrate --steps 600
#   PROF_BUILD  build folder (default: <repo>/build-prof)
#   CONEDEM     profile this binary instead of building one (must carry debug info)
# Needs linux-perf (installed from Debian when missing). Setup (lattice, sample loading) is in the
# profile too: read the stepping-loop functions (World::*, pair_law, bond_law) against each other.
set -euo pipefail
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
[ $# -gt 0 ] || set -- dense --n 25000 --steps 1000
command -v perf >/dev/null || apt-get install -y linux-perf >/dev/null
if [ -z "${CONEDEM:-}" ]; then
  PROF_BUILD=${PROF_BUILD:-$REPO/build-prof}
  cmake -S "$REPO" -B "$PROF_BUILD" -DCMAKE_BUILD_TYPE=Release -DCMAKE_CXX_FLAGS=-g -DCONEDEM_BUILD_TESTS=OFF >/dev/null
  cmake --build "$PROF_BUILD" -j"$(nproc)" --target conedem >/dev/null
  CONEDEM=$PROF_BUILD/conedem
fi
data=$(mktemp /tmp/conedem-perf.XXXXXX)
trap 'rm -f "$data"' EXIT
perf record -q -o "$data" "$CONEDEM" bench "$@" >/dev/null 2>&1
perf report -i "$data" --no-children --stdio 2>/dev/null | grep -E '^ +[0-9]' | head -12 |
  sed -E 's/ +conedem +conedem +\[\.\] / /; s/std::vector<[^)]*>//g'
