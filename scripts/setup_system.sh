#!/usr/bin/env bash
# Debian packages the product needs: Mesa EGL/OSMesa for off-screen rendering,
# redis-server for local runs and tests, docker-compose (the Python v1 implementation)
# to validate docker-compose.yml with `config -q` where no Docker engine runs, chromium
# for the viewer's headless browser test, and node + npm (Debian's, only when no node/npm
# is on the PATH already) for the glTF validator and three.js (scripts/setup_web.sh).  Idempotent: installs only what is
# missing, and runs `apt-get update` once, only when something is missing.
set -euo pipefail

# the dev target of deploy/install.toml (every image's runtime libraries plus the local tools)
read -r -a PACKAGES <<< "$("${PYTHON:-python3}" "$(dirname "$0")/install.py" apt dev)"

missing=()
for pkg in "${PACKAGES[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$pkg")
    fi
done
# a node from elsewhere (e.g. a nodesource package, which bundles npm) is kept as it is
if ! command -v node >/dev/null 2>&1 || ! command -v npm >/dev/null 2>&1; then
    missing+=(nodejs npm)
fi

if [ ${#missing[@]} -eq 0 ]; then
    echo "setup-system: all Debian packages present (${PACKAGES[*]})"
    exit 0
fi

if ! command -v apt-get >/dev/null 2>&1; then
    echo "setup-system: missing ${missing[*]} and this is not a Debian system; install them by hand" >&2
    exit 1
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
        echo "setup-system: missing ${missing[*]}; run as root (or with sudo)" >&2
        exit 1
    fi
fi
echo "setup-system: installing ${missing[*]}"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
