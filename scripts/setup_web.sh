#!/usr/bin/env bash
# Node tools of the AR export, from package-lock.json: the Khronos glTF-Validator (the export
# tests run it), three.js and esbuild.  esbuild bundles the viewer (gateway/static/viewer.js with
# three and the two add-ons it imports) into one minified ES module, gateway/static/vendor/
# viewer.bundle.js (git-ignored), with a gzip copy the gateway sends to browsers that take gzip:
# one 0.17 MB download instead of a 2.2 MB module graph, and nothing from a CDN.
# Idempotent: `npm ci` only when node_modules is older than the lock file; the bundle is rebuilt
# every time (0.3 s), so an edited viewer.js is picked up by re-running `make setup-web`.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v npm >/dev/null 2>&1; then
    echo "setup-web: npm not found (scripts/setup_system.sh installs it)" >&2
    exit 1
fi
if [ ! -f node_modules/.package-lock.json ] || [ package-lock.json -nt node_modules/.package-lock.json ]; then
    npm ci --no-audit --no-fund --loglevel=error
fi

vendor=gateway/static/vendor
rm -rf "$vendor/three"  # the unbundled module copies of earlier set-ups
mkdir -p "$vendor"
node_modules/.bin/esbuild gateway/static/viewer.js --bundle --format=esm --minify --target=es2022 \
    --sourcemap=linked --log-level=warning --outfile="$vendor/viewer.bundle.js"
gzip -9 -n -k -f "$vendor/viewer.bundle.js"
cp node_modules/three/LICENSE "$vendor/three.LICENSE"
version() { node -p "JSON.parse(require('fs').readFileSync('node_modules/$1/package.json')).version"; }
size() { node -p "(require('fs').statSync('$1').size / 1e6).toFixed(2)"; }
echo "setup-web: gltf-validator $(version gltf-validator), three $(version three), esbuild $(version esbuild);" \
    "$vendor/viewer.bundle.js $(size "$vendor/viewer.bundle.js") MB ($(size "$vendor/viewer.bundle.js.gz") MB gzip)"
