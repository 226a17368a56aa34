#!/usr/bin/env bash
# Rebuild the viewer's three.js bundle (package data of ffsm) from the npm registry's packages,
# at the versions pinned in package.json. Needs node and npm; the result is committed, so neither
# is needed to install or run ffsm.
set -euo pipefail
cd "$(dirname "$0")"
npm install --no-audit --no-fund --no-save
out=../src/ffsm/results/assets
version=$(node -p 'require("three/package.json").version')
npx esbuild entry.js --bundle --minify --format=iife --global-name=THREE --target=es2020 \
  --legal-comments=none --banner:js="/* three.js ${version} (MIT, see three.LICENSE), bundled for ffsm */" \
  --outfile="$out/three.min.js"
cp node_modules/three/LICENSE "$out/three.LICENSE"
ls -l "$out/three.min.js"
