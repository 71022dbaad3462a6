#!/usr/bin/env bash
# Builds the wasm package of the demo page: web/www/pkg/ (wasm-pack, target web, release).
# Extra arguments go to wasm-pack build (e.g. --dev, --profiling).
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"
wasm-pack build --target web --release --no-pack --out-dir www/pkg "$@" web
