#!/usr/bin/env bash
# Builds the wasm package of the demo page: web/www/pkg/ (wasm-pack, target web, release;
# an npm package: package.json, the module, the wasm and the TypeScript types macaw_web.d.ts),
# with the `webgpu` feature (adaptation on the GPU where the browser has WebGPU; the page
# falls back to the CPU). MACAW_WEB_FEATURES= (empty) builds the CPU-only package.
# Extra arguments go to wasm-pack build (e.g. --dev, --profiling instead of --release).
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
features="${MACAW_WEB_FEATURES-webgpu}"
profile=--release
for arg in "$@"; do
    case "$arg" in --dev | --profiling | --release) profile= ;; esac
done
wasm-pack build --target web $profile --out-dir www/pkg "$@" web \
    ${features:+--features "$features"}
