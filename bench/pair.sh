#!/usr/bin/env bash
# Two benchmark runs compared at the same moments. On this kind of host a process's speed can
# change by 2 x from one second to the next (docs/benchmarks.md, "Where the machine's variation
# comes from"), so runs one after the other compare the host's states as much as the code.
# Here A runs pinned to core 0 while B runs pinned to core 1, then the other way round; the
# ratio B / A of each arrangement is taken, and their geometric mean cancels the two cores'
# difference in speed. Both runs share the host's state, its caches and its memory bandwidth:
# the figures are those of a loaded machine, which is how two-core machines run calibrations.
#
# usage: bench/pair.sh ROUNDS 'A command' 'B command'
#   each command prints `conedem bench ... --json` lines (the last with particle_steps_per_s
#   is read), e.g.
#   bench/pair.sh 6 'old/conedem bench penetrate --fast --steps 500' 'build/conedem bench penetrate --fast --steps 500'
# Prints per round the four rates and the round's ratio, then the median of the rounds' ratios.
set -euo pipefail
[ $# -eq 3 ] || { echo "usage: bench/pair.sh ROUNDS 'A command' 'B command'" >&2; exit 2; }
rounds=$1
[[ $rounds =~ ^[1-9][0-9]*$ ]] || { echo "pair.sh: ROUNDS must be a positive integer, not '$rounds'" >&2; exit 2; }
[ "$(nproc)" -ge 2 ] || { echo "pair.sh: needs two cores" >&2; exit 1; }
cmd_a=$2 cmd_b=$3
case "$cmd_a $cmd_b" in *--json*) ;; *) cmd_a="$cmd_a --json" cmd_b="$cmd_b --json" ;; esac
rate() {
  python3 -c '
import json, sys
rate = None
for line in sys.stdin:
    line = line.strip()
    if line.startswith("{"):
        d = json.loads(line)
        if "particle_steps_per_s" in d and "problem" in d:
            rate = d["particle_steps_per_s"]
if rate is None:
    sys.exit("pair.sh: no particle_steps_per_s in the output")
print(rate)'
}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
ratios=()
printf '%-6s %12s %12s %12s %12s %8s\n' round "A@core0" "B@core1" "A@core1" "B@core0" "B/A"
for r in $(seq "$rounds"); do
  taskset -c 0 bash -c "$cmd_a" > "$tmp/a0" & pa=$!
  taskset -c 1 bash -c "$cmd_b" > "$tmp/b1"
  wait "$pa"
  taskset -c 1 bash -c "$cmd_a" > "$tmp/a1" & pa=$!
  taskset -c 0 bash -c "$cmd_b" > "$tmp/b0"
  wait "$pa"
  a0=$(rate < "$tmp/a0") b1=$(rate < "$tmp/b1") a1=$(rate < "$tmp/a1") b0=$(rate < "$tmp/b0")
  ratio=$(python3 -c "import math; print(math.sqrt(($b1 / $a0) * ($b0 / $a1)))")
  ratios+=("$ratio")
  printf '%-6s %12.4g %12.4g %12.4g %12.4g %8.3f\n' "$r" "$a0" "$b1" "$a1" "$b0" "$ratio"
done
python3 -c "
import statistics, sys
r = sorted(float(x) for x in sys.argv[1:])
print(f'median B/A over {len(r)} rounds: {statistics.median(r):.3f} (range {r[0]:.3f}-{r[-1]:.3f})')" "${ratios[@]}"
