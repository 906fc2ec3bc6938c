#!/usr/bin/env bash
# Installs the Debian 12 packages ConeDEM needs, and nothing when they are all present.
#   scripts/install-deps.sh          build + run dependencies
#   scripts/install-deps.sh --test   also what the test suite needs (browser test)
set -euo pipefail
packages=(g++ cmake make pkg-config libeigen3-dev nlohmann-json3-dev libnlopt-cxx-dev
          libcpp-httplib-dev libsqlite3-dev sqlite3)
if [[ "${1:-}" == "--test" ]]; then
  # The browser test: Debian's Chromium, driven from Node by playwright-core (tests/browser).
  packages+=(catch2 chromium)
fi
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [[ "${1:-}" == "--test" ]]; then
  # Node and npm by command, not by package: a Node from another source (which bundles npm and
  # conflicts with Debian's npm package) serves as well, and must not be replaced.
  command -v node >/dev/null || missing+=(nodejs)
  command -v npm >/dev/null || missing+=(npm)
fi
if ((${#missing[@]})); then
  echo "install-deps: installing ${missing[*]}"
  SUDO=""
  [[ $(id -u) -ne 0 ]] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
