#!/usr/bin/env bash
# Create the git-ignored virtual environment .venv-torch/ with PyTorch 2.15.0 (CPU use only),
# numpy, safetensors and pytest, for the PyTorch side of the benchmark
# (`cargo run --release -p macaw-core --example bench`, which finds .venv-torch/bin/python by
# itself) and for the independent meta-gradient cross-check in bench/pytorch/tests/.
# Not part of CI: the PyPI wheel pulls the CUDA libraries (about 5 GB on disk) even though
# everything here runs on the CPU. Idempotent: a complete venv with the pinned torch is left
# alone. Heavy steps run under `nice`.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv-torch"
PY="${PYTHON:-$(command -v python3 || command -v python)}"
TORCH_VERSION=2.15.0
PKGS=("torch==$TORCH_VERSION" numpy safetensors pytest)

ok() {
    [[ -x "$VENV/bin/python" ]] || return 1
    TORCH_VERSION="$TORCH_VERSION" "$VENV/bin/python" - <<'PY' 2>/dev/null
import importlib.metadata as md, os, sys
if md.version("torch").split("+")[0] != os.environ["TORCH_VERSION"]:
    sys.exit(1)
import numpy, pytest, safetensors, torch  # noqa: F401
torch.zeros(2).sum().item()
PY
}

if ok; then
    echo "setup-torch: $VENV is ready"
    exit 0
fi

avail_kb=$(df -Pk "$ROOT" | awk 'NR == 2 { print $4 }')
if [[ -n "$avail_kb" && "$avail_kb" -lt $((8 * 1024 * 1024)) ]]; then
    echo "setup-torch: less than 8 GB free on $(df -P "$ROOT" | awk 'NR == 2 { print $6 }'); torch needs about 5 GB" >&2
    exit 1
fi

if [[ ! -x "$VENV/bin/python" ]]; then
    rm -rf "$VENV"
    "$PY" -m venv "$VENV"
fi
nice -n 10 "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "${PKGS[@]}"

if ! ok; then
    echo "setup-torch: the venv at $VENV did not pass the version check" >&2
    exit 1
fi
echo "setup-torch: $VENV is ready"
