#!/usr/bin/env bash
# Two-thread scaling read against each core's own speed. A `conedem bench` case runs with one
# thread pinned to core 0, with two threads on cores 0 and 1, with one thread pinned to core 1,
# and as two one-thread processes at once (one per core), in that order, repeated. On a virtual
# machine the two cores need not be equally fast at the same moment (another guest on a core's
# sibling thread), and a one-thread run lands on whichever core the scheduler picks, so "two threads / one thread" mixes the code's scaling with the host's
# state. Printed per repeat:
#   two/fast     the two-thread rate over the faster core's one-thread rate (the usual ratio)
#   two/(2 slow) over twice the slower core's: a partition balanced by work waits for the slower
#                core, so this is the parallel efficiency the code itself reaches (1 = perfect)
#   slow/fast    how unequal the cores were in that repeat
#   procs/fast   the two processes' summed rate over the faster core: what two cores give work
#                that shares nothing, the reference for two/fast
# and the medians at the end.
#
# usage: bench/cores.sh [repeats] [bench arguments...]    (default: 4 penetrate --fast --steps 1500)
#   e.g. bench/cores.sh 6 settle --n 25000 --steps 1000
#   CONEDEM  the binary (default <repo>/build/conedem)
set -euo pipefail
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
CONEDEM=${CONEDEM:-$REPO/build/conedem}
repeats=${1:-4}
[ $# -gt 0 ] && shift
[[ $repeats =~ ^[1-9][0-9]*$ ]] || { echo "cores.sh: repeats must be a positive integer, not '$repeats'" >&2; exit 2; }
[ $# -gt 0 ] || set -- penetrate --fast --steps 1500
[ "$(nproc)" -ge 2 ] || { echo "cores.sh: needs two cores" >&2; exit 1; }
rate() { python3 -c 'import json, sys; print(json.loads(sys.stdin.readline())["particle_steps_per_s"])'; }
rows=()
for _ in $(seq "$repeats"); do
  a=$(taskset -c 0 "$CONEDEM" bench "$@" --threads 1 --json | rate)
  t=$(taskset -c 0,1 "$CONEDEM" bench "$@" --threads 2 --json | rate)
  b=$(taskset -c 1 "$CONEDEM" bench "$@" --threads 1 --json | rate)
  p0=$(mktemp) p1=$(mktemp)
  taskset -c 0 "$CONEDEM" bench "$@" --threads 1 --json > "$p0" &
  taskset -c 1 "$CONEDEM" bench "$@" --threads 1 --json > "$p1"
  wait
  pa=$(rate < "$p0") pb=$(rate < "$p1")
  rm -f "$p0" "$p1"
  rows+=("$a $b $t $pa $pb")
done
python3 - "${rows[@]}" <<'PY'
import statistics, sys
print("| core 0, 1 thread | core 1, 1 thread | 2 threads | 2 processes | two/fast | two/(2 slow) | slow/fast | procs/fast |")
print("|---|---|---|---|---|---|---|---|")
cols = []
for row in sys.argv[1:]:
    a, b, t, pa, pb = map(float, row.split())
    fast, slow = max(a, b), min(a, b)
    c = (t / fast, t / (2 * slow), slow / fast, (pa + pb) / fast)
    cols.append(c)
    print("| %.3g | %.3g | %.3g | %.3g + %.3g | %.2f | %.2f | %.2f | %.2f |" % ((a, b, t, pa, pb) + c))
med = [statistics.median(c[k] for c in cols) for k in range(4)]
print("| median | | | | %.2f | %.2f | %.2f | %.2f |" % tuple(med))
PY
