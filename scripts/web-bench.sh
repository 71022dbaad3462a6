#!/usr/bin/env bash
# The browser package's numbers (web/README.md): wasm size raw and gzip, wasm load, model
# load, adaptation and acting at Cheetah sizes with the standard configuration, measured in
# headless Chromium. Builds the release package first. Usage: scripts/web-bench.sh [out.json]
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/web-build.sh
node web/e2e/bench.mjs "$@"
