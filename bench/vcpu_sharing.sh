#!/usr/bin/env bash
# Does a busy second vCPU slow the first one down (shared execution units or caches)? Each test
# alone on vCPU 0, alone on vCPU 1, then on both at once; repeated. docs/benchmarks.md quotes it.
#   usage: bench/vcpu_sharing.sh [repeats]     (default 6; needs g++ and two vCPUs)
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
bin=$(mktemp /tmp/vcpu_sharing.XXXXXX)
trap 'rm -f "$bin"' EXIT
g++ -O2 -march=native -o "$bin" "$here/vcpu_sharing.cpp"
repeats=${1:-6}
for test in "fma" "chase 256" "chase 1024" "chase 4096" "chase 32768"; do
  for _ in $(seq "$repeats"); do
    a=$(taskset -c 0 "$bin" $test)
    b=$(taskset -c 1 "$bin" $test)
    both=$( (taskset -c 0 "$bin" $test & taskset -c 1 "$bin" $test; wait) | tr '\n' ' ')
    echo "alone on 0: $a | alone on 1: $b | both: $both"
  done
done
