#!/usr/bin/env bash
# Installs what is missing, builds ConeDEM (Release) and runs the main job.
# Until the REST service lands, the main job is the settle demo: the paper's smallest model
# (0.06 x 0.06 x 0.20 m box) deposited, trimmed and settled, with ParaView output in demo/.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release -DCONEDEM_BUILD_TESTS=OFF >/dev/null
cmake --build build -j"$(nproc)" --target conedem
out="demo/settle-$(date +%Y%m%d-%H%M%S)"
./build/conedem settle --config examples/settle_paper_small.json --out "$out"
echo "settled sample, summary and ParaView series (settle.pvd) in $out"
