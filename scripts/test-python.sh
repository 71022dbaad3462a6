#!/usr/bin/env bash
# Tests of the Python side (python/: the macaw_model package) in .venv-macaw/, made by
# setup-python-macaw.sh when missing. Builds the native binary first (cargo build -p native;
# quick when it is current) so that the tests against `native conformance` and the native
# data reader run instead of skipping; MACAW_NATIVE overrides the binary. Extra arguments go
# to pytest. Fails when pytest fails or collects no test (its exit status 5).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/setup-python-macaw.sh"
if [[ -z "${MACAW_NATIVE:-}" ]]; then
    (cd "$ROOT" && cargo build -p native)
    export MACAW_NATIVE="$ROOT/target/debug/native"
fi
cd "$ROOT/python"
status=0
"$ROOT/.venv-macaw/bin/python" -m pytest -p no:cacheprovider "$@" || status=$?
if [[ $status -eq 5 ]]; then
    echo "test-python: pytest collected no tests" >&2
fi
exit "$status"
