#!/usr/bin/env bash
# numpy's OpenBLAS on one core: a 256 x 100 x 100 f32 matmul and a product of a 10,100 x 100
# matrix with a vector (median of 7 rounds), the two figures the performance notes give for
# the machine their PyTorch timings came from. Compares this machine with that one, and one
# phase of this machine with another (README, Performance). Installs numpy into
# .venv-probe/ the first time.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv-probe/bin/python ]; then
    python3 -m venv .venv-probe
    .venv-probe/bin/pip install --quiet numpy
fi
OPENBLAS_NUM_THREADS=1 .venv-probe/bin/python - <<'PY'
import time
import numpy as np

rng = np.random.default_rng(0)
a = rng.random((256, 100), dtype=np.float32)
b = rng.random((100, 100), dtype=np.float32)
w = rng.random((10100, 100), dtype=np.float32)
z = rng.random(100, dtype=np.float32)


def median_seconds(f, calls):
    rounds = []
    for _ in range(7):
        t0 = time.perf_counter()
        for _ in range(calls):
            f()
        rounds.append((time.perf_counter() - t0) / calls)
    return sorted(rounds)[3]


print(f"matmul 256 x 100 x 100:      {median_seconds(lambda: a @ b, 2000) * 1e6:6.1f} us")
print(f"matrix-vector 10,100 x 100:  {median_seconds(lambda: w @ z, 500) * 1e6:6.1f} us")
PY
