#!/usr/bin/env bash
# Bundles the browser view's libraries (three.js, pinned in view/package-lock.json) into view/static/vendor,
# with three.js's licence, so the page needs no CDN at run time (field laptops may be offline).
# Idempotent: nothing happens while the bundle matches the lock file. Needs node and npm (the npm registry).
set -euo pipefail
cd "$(dirname "$0")/../view"
vendor=static/vendor
want=$(sha256sum package-lock.json | cut -c1-16)
if [ "$(cat "$vendor/.stamp" 2>/dev/null)" = "$want" ]; then
    exit 0
fi
if ! command -v npm >/dev/null; then
    echo "build_view: npm is missing: install Node.js (Debian: sudo apt-get install -y nodejs npm), then run make setup" >&2
    exit 1
fi
echo "build_view: bundling three.js from view/package-lock.json into view/$vendor"
npm ci --ignore-scripts --no-audit --no-fund --loglevel=error
mkdir -p "$vendor"
three=node_modules/three
cp "$three/build/three.module.js" "$three/build/three.core.js" "$three/LICENSE" "$vendor/"
cp "$three/examples/jsm/controls/OrbitControls.js" "$three/examples/jsm/renderers/CSS2DRenderer.js" "$vendor/"
node -e "console.log('three.js ' + require('./$three/package.json').version + ', MIT licence (LICENSE)')" >"$vendor/VERSION"
echo "$want" >"$vendor/.stamp"
