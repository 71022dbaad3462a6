#!/usr/bin/env bash
# The demo page, offline: http://127.0.0.1:${PORT:-8000}/web/www/ (the repository root is
# served, so the page reads the committed model from /models/ and its npm packages from
# /web/node_modules/). Works from a fresh clone: installs what is missing first
# (scripts/setup-web.sh: the wasm tools, Debian's chromium, `npm ci` in web/), then builds the
# wasm package web/www/pkg/ if it is missing (scripts/web-build.sh, release, `webgpu` feature)
# or with --build. Query parameters of the page: see web/www/main.js and web/README.md.
set -euo pipefail
cd "$(dirname "$0")/.."
build=
for arg in "$@"; do
    case "$arg" in
        --build) build=1 ;;
        *) echo "usage: scripts/web-serve.sh [--build]" >&2; exit 2 ;;
    esac
done
scripts/setup-web.sh
if [ -n "$build" ] || ! [ -f web/www/pkg/macaw_web_bg.wasm ]; then
    nice -n 10 scripts/web-build.sh
fi
exec node web/serve.mjs "${PORT:-8000}"
