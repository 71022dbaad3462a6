#!/usr/bin/env bash
# Installs what the browser package (web/) needs to build and test, reusing what is there:
# the wasm32 target, wasm-bindgen-cli 0.2.130 (must match the crate's pinned wasm-bindgen),
# wasm-pack 0.15.1, Debian's chromium + chromium-driver, and the npm packages of web/
# (`npm ci` from the committed package-lock.json). Idempotent: a second run installs nothing.
#
# Installs run at the lowest CPU priority; they are the slow part on a fresh machine
# (cargo installs of the two tools take several minutes each).
set -euo pipefail
cd "$(dirname "$0")/.."

WASM_BINDGEN_VERSION=0.2.130
WASM_PACK_VERSION=0.15.1

step() { printf '\n==> %s\n' "$*"; }
export PATH="$HOME/.cargo/bin:$PATH"

if ! rustup target list --installed | grep -q '^wasm32-unknown-unknown$'; then
    step "rustup target add wasm32-unknown-unknown"
    rustup target add wasm32-unknown-unknown
fi

# `cargo install` builds in a temporary folder of its own (removed afterwards) unless
# CARGO_TARGET_DIR is set, so it is unset for the installs.

if [ "$(wasm-bindgen --version 2>/dev/null | awk '{print $2}')" != "$WASM_BINDGEN_VERSION" ]; then
    step "cargo install wasm-bindgen-cli $WASM_BINDGEN_VERSION"
    # Without --locked: its lock file names a webpki-roots version the registry lacks.
    env -u CARGO_TARGET_DIR nice -n 19 cargo install wasm-bindgen-cli \
        --version "$WASM_BINDGEN_VERSION" --force
fi

if [ "$(wasm-pack --version 2>/dev/null | awk '{print $2}')" != "$WASM_PACK_VERSION" ]; then
    step "cargo install wasm-pack $WASM_PACK_VERSION"
    env -u CARGO_TARGET_DIR nice -n 19 cargo install wasm-pack \
        --version "$WASM_PACK_VERSION" --locked --force
fi

if ! command -v chromium >/dev/null || ! [ -x /usr/bin/chromedriver ]; then
    step "apt-get install chromium chromium-driver"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    nice -n 19 apt-get install -y -qq chromium chromium-driver >/dev/null
fi

if ! command -v node >/dev/null || ! command -v npm >/dev/null; then
    step "apt-get install nodejs npm"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    nice -n 19 apt-get install -y -qq nodejs npm >/dev/null
fi

# npm packages of the page and its browser test (`npm ci` from the committed lock file),
# again only when the lock file changed since the last install; never fetch a browser.
if [ -f web/package-lock.json ] && ! cmp -s web/package-lock.json web/node_modules/.macaw-installed-lock; then
    step "npm ci (web/)"
    (cd web && PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 nice -n 19 npm ci --no-audit --no-fund)
    cp web/package-lock.json web/node_modules/.macaw-installed-lock
fi

step "web tools ready"
printf 'wasm-bindgen %s, wasm-pack %s, %s, chromedriver %s, node %s\n' \
    "$(wasm-bindgen --version | awk '{print $2}')" \
    "$(wasm-pack --version | awk '{print $2}')" \
    "$(chromium --version 2>/dev/null | head -1)" \
    "$(/usr/bin/chromedriver --version 2>/dev/null | awk '{print $2}')" \
    "$(node --version)"
