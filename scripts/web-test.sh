#!/usr/bin/env bash
# Every test of the browser package: native tests, wasm tests under Node and in headless
# Chromium with WebGPU (wasm-pack), the release build of the page's package and the page's end-to-end
# test (playwright-core driving Debian's chromium). Installs what is missing first
# (scripts/setup-web.sh). Honours CARGO_TARGET_DIR.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$HOME/.cargo/bin:$PATH"

step() { printf '\n==> %s\n' "$*"; }

scripts/setup-web.sh

step "cargo test -p macaw-web (native)"
cargo test -p macaw-web

# With the `webgpu` feature, as in Chromium below (one wasm build for both).
step "wasm-pack test --node web --features webgpu"
wasm-pack test --node web --features webgpu

step "wasm-pack test --headless --chrome web --features webgpu"
CHROMEDRIVER="${CHROMEDRIVER:-/usr/bin/chromedriver}" WASM_BINDGEN_TEST_TIMEOUT=300 \
    wasm-pack test --headless --chrome web --features webgpu

step "wasm-pack build (release, target web) -> web/www/pkg"
scripts/web-build.sh

step "page end to end (node --test web/e2e/)"
(cd web && node --test e2e/)
