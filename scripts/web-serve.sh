#!/usr/bin/env bash
# Serves the demo page offline: http://127.0.0.1:${PORT:-8000}/web/www/ (the repository root
# is served, so the page reads models from /models/). Builds web/www/pkg first if it is
# missing or with --build. Query parameters of the page: see web/www/main.js.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${1:-}" = "--build" ] || ! [ -f web/www/pkg/macaw_web_bg.wasm ]; then
    scripts/web-build.sh
fi
exec node web/serve.mjs "${PORT:-8000}"
