#!/usr/bin/env bash
# Installs what is missing, builds ConeDEM (Release) and runs the main job: the REST service
# with its dashboard, on http://127.0.0.1:${PORT:-8080}/ (this machine only), with its SQLite
# database and run files under var/. The first start (empty database) seeds it with the real
# Eijkelkamp export as a dataset and a small penetration job against it as the first queued
# job; it finishes well under a minute after the start. Later starts keep what is there. Ctrl-C (or SIGTERM) stops it;
# a job still running then is re-queued at the next start.
#   PORT=9000 scripts/run-main.sh
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release -DCONEDEM_BUILD_TESTS=OFF >/dev/null
cmake --build build -j"$(nproc)" --target conedem
port="${PORT:-8080}"
mkdir -p var
seed=()
export_file=data/eijkelkamp/harper_adams_2026-01-22.txt
if [[ -f $export_file ]]; then
  seed+=(--seed-dataset "$export_file")
else
  echo "run-main: $export_file not found; starting without the seed dataset" >&2
fi
# The demo run: ~900 bonded particles in a 5 cm box, the cone pushed 3 cm at 0.3 m/s and
# compared with the seeded export at 0.01, 0.02 and 0.03 m.
cat > var/seed_job.json <<'JSON'
{"type": "penetration",
 "config": {"seed": 1,
            "container": {"shape": "box", "side_m": 0.05, "height_m": 0.06},
            "particles": {"radius_min_m": 0.0025, "radius_max_m": 0.003},
            "settle": {"ratio_target": 0.01},
            "penetration": {"velocity_m_s": 0.3, "comparison_step_m": 0.005, "depth_m": 0.03}}}
JSON
seed+=(--seed-job var/seed_job.json)
echo "run-main: dashboard at http://127.0.0.1:$port/ once the server says it is listening"
exec ./build/conedem serve --port "$port" --db var/conedem.db --data-dir var/runs --workers 1 "${seed[@]}"
