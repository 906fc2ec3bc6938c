#!/usr/bin/env bash
# Loopback load test of the REST service: GET /api/jobs over 64 concurrent keep-alive
# connections for 10 s while a settle job runs, measured with wrk (installed from Debian when
# missing). Starts its own server on a temporary database and port, with a few finished runs
# so the listing has content, and stops it afterwards. Prints requests/s and latency
# percentiles; fails if any request failed or answered other than 2xx. Traffic stays on
# 127.0.0.1.
#   bench/load_test.sh [connections] [duration]      (defaults 64 10s)
set -euo pipefail
cd "$(dirname "$0")/.."
connections="${1:-64}"
duration="${2:-10s}"

need=()
command -v wrk >/dev/null || need+=(wrk)
command -v curl >/dev/null || need+=(curl)
if ((${#need[@]})); then
  SUDO=""
  [[ $(id -u) -ne 0 ]] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}"
fi
if [[ ! -x build/conedem ]]; then
  scripts/install-deps.sh
  cmake -S . -B build -DCMAKE_BUILD_TYPE=Release >/dev/null
  cmake --build build -j"$(nproc)" --target conedem
fi

tmp=$(mktemp -d)
server_pid=""
cleanup() {
  if [[ -n $server_pid ]] && kill -0 "$server_pid" 2>/dev/null; then
    kill -TERM "$server_pid"
    wait "$server_pid" || true
  fi
  rm -rf "$tmp"
}
trap cleanup EXIT

./build/conedem serve --port 0 --db "$tmp/conedem.db" --data-dir "$tmp/runs" --quiet >"$tmp/server.log" 2>&1 &
server_pid=$!
port=""
for _ in $(seq 1 100); do
  port=$(sed -n 's|.*listening on http://127.0.0.1:\([0-9]*\)/.*|\1|p' "$tmp/server.log")
  [[ -n $port ]] && break
  sleep 0.1
done
[[ -n $port ]] || { cat "$tmp/server.log"; echo "load_test: the server did not start" >&2; exit 1; }
base="http://127.0.0.1:$port"

# Submits a job; prints its id.
post() {
  curl -sf -X POST -H 'Content-Type: application/json' -d "$1" "$base/api/jobs" | sed -n 's/.*"id":\([0-9]*\).*/\1/p'
}
status_of() { curl -sf "$base/api/jobs/$1" | sed -n 's/.*"status":"\([a-z]*\)".*/\1/p'; }

# Ten short finished runs, so each GET /api/jobs answers a page of eleven.
quick='{"type":"settle","config":{"container":{"side_m":0.03,"height_m":0.03},"particles":{"radius_min_m":0.0025,"radius_max_m":0.003},"settle":{"max_steps":2000},"output":{"vtu":false}}}'
for _ in $(seq 1 10); do post "$quick" >/dev/null; done
for _ in $(seq 1 300); do
  [[ $(curl -sf "$base/api/jobs?status=succeeded&limit=1" | sed -n 's/.*"total":\([0-9]*\).*/\1/p') == 10 ]] && break
  sleep 0.1
done
# The job that runs during the measurement: a settle whose target is never reached.
job=$(post '{"type":"settle","config":{"container":{"side_m":0.05,"height_m":0.05},"particles":{"radius_min_m":0.0025,"radius_max_m":0.003},"settle":{"ratio_target":1e-12,"max_steps":1000000000000}}}')
for _ in $(seq 1 100); do [[ $(status_of $job) == running ]] && break; sleep 0.1; done
[[ $(status_of $job) == running ]] || { echo "load_test: the background job is not running" >&2; exit 1; }

echo "load_test: wrk -t2 -c$connections -d$duration GET /api/jobs, with job $job running ($(nproc) cores)"
wrk -t2 -c"$connections" -d"$duration" --latency --timeout 5s "$base/api/jobs" | tee "$tmp/wrk.txt"

[[ $(status_of $job) == running ]] || { echo "load_test: the background job stopped during the run" >&2; exit 1; }
progress=$(curl -sf "$base/api/jobs/$job" | sed -n 's/.*"progress":\([0-9.e-]*\).*/\1/p')
curl -sf -X POST -d "" "$base/api/jobs/$job/cancel" >/dev/null  # the server wants a Content-Length
echo "load_test: background job progressed to $progress meanwhile; cancelled"
if grep -qE "Non-2xx|Socket errors" "$tmp/wrk.txt"; then
  echo "load_test: FAILED: some requests failed (see above)" >&2
  exit 1
fi
echo "load_test: no errors"
