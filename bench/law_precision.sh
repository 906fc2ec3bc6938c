#!/usr/bin/env bash
# The contact law (pair_law) and the parallel-bond law (bond_law) timed alone in double and in
# single precision, on one 64-lane batch in a loop: the measurement behind "the bond law in single
# precision" in docs/benchmarks.md. The float forms are not part of the solver: this script copies
# the two laws and their lane helpers out of the current sources (law_precision/extract.py), once
# with `real` = double and once with `real` = float, and builds them with the solver's
# floating-point flags for AVX2. `#pragma omp simd` becomes `#pragma GCC ivdep` in both copies:
# GCC 12 leaves two of the float bond law's loops scalar under omp simd (the double laws run at
# the same speed under either pragma). Prints ns per lane (median of 7 rounds) and the ratio.
#
# usage: bench/law_precision.sh            (needs g++ and a processor with AVX2; pins to core 0)
set -euo pipefail
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
grep -q avx2 /proc/cpuinfo || { echo "law_precision: this processor has no AVX2" >&2; exit 1; }
work=$(mktemp -d /tmp/conedem-law-precision.XXXXXX)
trap 'rm -rf "$work"' EXIT
python3 "$REPO/bench/law_precision/extract.py" "$REPO" "$work"
g++ -std=c++17 -O3 -fopenmp -fno-math-errno -fno-trapping-math -ffp-contract=off -I"$work" \
  "$REPO/bench/law_precision/driver.cpp" -o "$work/law_precision"
pin=()
command -v taskset >/dev/null && pin=(taskset -c 0)
"${pin[@]}" "$work/law_precision"
