#!/usr/bin/env bash
# Create the git-ignored virtual environment .venv-check/ with gymnasium and MuJoCo 3.17.0,
# used only by the reference checks of `cargo test -p native` (tests/python/gym_reference.py)
# and optionally by `native bench-envs --gym`. Idempotent: an existing, complete venv with
# the pinned versions is left alone.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv-check"
PY="${PYTHON:-$(command -v python3 || command -v python)}"
# Pinned versions: MuJoCo must equal the library the Rust side links (3.17.0).
PKGS=(mujoco==3.17.0 gymnasium==1.4.0 numpy imageio packaging)

ok() {
    [[ -x "$VENV/bin/python" ]] || return 1
    "$VENV/bin/python" - <<'PY' 2>/dev/null
import importlib.metadata as md, sys
want = {"mujoco": "3.17.0", "gymnasium": "1.4.0"}
for name, ver in want.items():
    if md.version(name) != ver:
        sys.exit(1)
import gymnasium, mujoco, imageio, packaging  # noqa: F401
PY
}

if ok; then
    echo "setup-python-check: $VENV is ready"
    exit 0
fi

if [[ ! -x "$VENV/bin/python" ]]; then
    rm -rf "$VENV"
    "$PY" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "${PKGS[@]}"

if ! ok; then
    echo "setup-python-check: the venv at $VENV did not pass the version check" >&2
    exit 1
fi
echo "setup-python-check: $VENV is ready"
