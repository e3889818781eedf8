#!/usr/bin/env bash
# Node tools of the AR export, from package-lock.json: the Khronos glTF-Validator (the export
# tests run it) and three.js, whose module build and the two add-ons the viewer imports are
# copied into gateway/static/vendor/ (git-ignored): the viewer loads nothing from a CDN.
# Idempotent: `npm ci` only when node_modules is older than the lock file.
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
three=node_modules/three
mkdir -p "$vendor/three/addons/loaders" "$vendor/three/addons/controls" "$vendor/three/addons/utils"
cp "$three/build/three.module.js" "$three/build/three.core.js" "$vendor/three/"
cp "$three/examples/jsm/loaders/GLTFLoader.js" "$vendor/three/addons/loaders/"
cp "$three/examples/jsm/controls/OrbitControls.js" "$vendor/three/addons/controls/"
cp "$three/examples/jsm/utils/BufferGeometryUtils.js" "$three/examples/jsm/utils/SkeletonUtils.js" "$vendor/three/addons/utils/"
cp "$three/LICENSE" "$vendor/three/"
version() { node -p "JSON.parse(require('fs').readFileSync('node_modules/$1/package.json')).version"; }
echo "setup-web: gltf-validator $(version gltf-validator), three $(version three) in $vendor"
