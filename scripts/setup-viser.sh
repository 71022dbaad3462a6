#!/usr/bin/env bash
# Create the git-ignored virtual environment .venv-viser/ for the 3D rollout demo
# (demo/viser: viser 1.1.1, MuJoCo 3.17.0, numpy, pytest) and install the demo into it
# (editable, so edits to demo/viser take effect). Idempotent: an existing venv that has
# the pinned versions and the demo installed is left alone.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv-viser"
PY="${PYTHON:-$(command -v python3 || command -v python)}"

ok() {
    [[ -x "$VENV/bin/python" ]] || return 1
    DEMO="$ROOT/demo/viser" "$VENV/bin/python" - <<'PY' 2>/dev/null
import importlib.metadata as md, os, sys
want = {"viser": "1.1.1", "mujoco": "3.17.0"}
for name, ver in want.items():
    if md.version(name) != ver:
        sys.exit(1)
import macaw_viser, numpy, pytest  # noqa: F401
# The installed demo must be this checkout's (editable install).
if not os.path.realpath(macaw_viser.__file__).startswith(os.path.realpath(os.environ["DEMO"])):
    sys.exit(1)
PY
}

if ok; then
    echo "setup-viser: $VENV is ready"
    exit 0
fi

if [[ ! -x "$VENV/bin/python" ]]; then
    rm -rf "$VENV"
    "$PY" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -e "$ROOT/demo/viser[test]"

if ! ok; then
    echo "setup-viser: the venv at $VENV did not pass the version check" >&2
    exit 1
fi
echo "setup-viser: $VENV is ready"
