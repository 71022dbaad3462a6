#!/usr/bin/env bash
# Create the git-ignored virtual environment .venv-metaworld/ for the Meta-World ML45 task
# family (native/src/envs/metaworld): metaworld 3.1.1, which pins its own MuJoCo wheel
# (3.3.0), so it stays apart from the other environments' MuJoCo. Then build the ML45 setups
# cache the workers read (metaworld.ML45(0) takes most of a minute). Idempotent: a venv with
# the pinned version and the cache is left alone.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv-metaworld"
PY="${PYTHON:-$(command -v python3 || command -v python)}"

ok() {
    [[ -x "$VENV/bin/python" ]] || return 1
    "$VENV/bin/python" - <<'PY' 2>/dev/null
import importlib.metadata as md, os, sys
if md.version("metaworld") != "3.1.1":
    sys.exit(1)
import metaworld, numpy  # noqa: F401
if not os.path.exists(os.path.join(sys.prefix, "macaw-cache", "ml45-seed0.pkl")):
    sys.exit(1)
PY
}

if ok; then
    echo "setup-metaworld: $VENV is ready"
    exit 0
fi

if [[ ! -x "$VENV/bin/python" ]]; then
    rm -rf "$VENV"
    "$PY" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "metaworld==3.1.1" packaging

# The worker builds the cache of ML45(0)'s setups when it starts without one; CLOSE at once.
printf '\005\000\000\000\000' | "$VENV/bin/python" -u -c "$(cat "$ROOT/native/src/envs/metaworld/worker.py")" 0 1 >/dev/null

if ! ok; then
    echo "setup-metaworld: the venv at $VENV did not pass the check" >&2
    exit 1
fi
echo "setup-metaworld: $VENV is ready"
