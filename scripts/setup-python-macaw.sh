#!/usr/bin/env bash
# Create the git-ignored virtual environment .venv-macaw/ for the Python side (python/:
# the macaw_model package: model files with numpy, adapted policies from `native
# conformance`, offline data to Minari) with pinned numpy, safetensors, minari 0.5.4 (its
# hdf5 storage: h5py; gymnasium for the spaces; pillow, which minari 0.5.4 imports without
# declaring it) and pytest, and install the package into it (editable, so edits to python/
# take effect). No torch. Idempotent: an existing venv that has the pinned versions and this
# checkout's package installed is left alone. Python 3.11 or later (minari 0.5.4 needs it);
# PYTHON picks the interpreter.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv-macaw"
PY="${PYTHON:-$(command -v python3 || command -v python)}"

# name==version; the check below reads the same list.
PINS=(
    numpy==2.4.6
    safetensors==0.8.0
    minari==0.5.4
    h5py==3.16.0
    gymnasium==1.4.0
    pillow==13.0.0
    pytest==9.2.0
)

ok() {
    [[ -x "$VENV/bin/python" ]] || return 1
    PKG="$ROOT/python" "$VENV/bin/python" - "${PINS[@]}" <<'PY' 2>/dev/null
import importlib.metadata as md, os, sys
for pin in sys.argv[1:]:
    name, ver = pin.split("==")
    if md.version(name) != ver:
        sys.exit(1)
import macaw_model, minari, pytest, safetensors  # noqa: F401
from minari.dataset._storages import get_minari_storage
get_minari_storage("hdf5")  # imports h5py and PIL
# The installed package must be this checkout's (editable install).
if not os.path.realpath(macaw_model.__file__).startswith(os.path.realpath(os.environ["PKG"])):
    sys.exit(1)
PY
}

if ok; then
    echo "setup-python-macaw: $VENV is ready"
    exit 0
fi

if ! "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
    echo "setup-python-macaw: $PY is older than Python 3.11 (minari 0.5.4 needs 3.11): set PYTHON" >&2
    exit 1
fi
if [[ ! -x "$VENV/bin/python" ]]; then
    rm -rf "$VENV"
    "$PY" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check \
    "${PINS[@]/#minari==/minari[hdf5]==}" -e "$ROOT/python"

if ! ok; then
    echo "setup-python-macaw: the venv at $VENV did not pass the version check" >&2
    exit 1
fi
echo "setup-python-macaw: $VENV is ready"
