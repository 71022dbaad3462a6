#!/usr/bin/env bash
# Tests of the 3D rollout demo (demo/viser) in .venv-viser/, made by setup-viser.sh
# when missing. Extra arguments go to pytest.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/setup-viser.sh"
cd "$ROOT/demo/viser"
exec "$ROOT/.venv-viser/bin/python" -m pytest -p no:cacheprovider "$@"
