#!/usr/bin/env bash
# Installs what is missing, builds everything (Release) and runs the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh --test
jobs=$(nproc)
cmake -S . -B build -DCMAKE_BUILD_TYPE=Release -DCONEDEM_BUILD_TESTS=ON >/dev/null
cmake --build build -j"$jobs"
ctest --test-dir build --output-on-failure -j"$jobs" --timeout 600

# Browser test of the dashboard (tests/browser): playwright-core at the version of the committed
# lock file, installed locally, driving Debian's headless Chromium against a real server.
browser=tests/browser
if [[ ! -f $browser/node_modules/.package-lock.json || $browser/package-lock.json -nt $browser/node_modules/.package-lock.json ]]; then
  (cd "$browser" && npm ci --no-audit --no-fund --loglevel=error)
fi
(cd "$browser" && node --test dashboard.test.mjs run_views.test.mjs)  # uses build/conedem
