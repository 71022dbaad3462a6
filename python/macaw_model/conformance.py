"""Adapted policies through the native conformance command.

``native conformance --model M --batch B --out O`` (``native/src/cli/conformance.rs``,
computed by ``core/src/conformance.rs``) adapts the model on every task of a batch file with
one value step then one policy step (by default with the host engine, the one that trains and
adapts, ``macaw_core::host::HostModel``; ``--engine tensor`` with burn's
``macaw_core::adapt::adapt``; second order, the head adapted too) and writes a safetensors
file with, among others,

* ``adapted.<tensor>`` ``[T, ...]`` for every network tensor: for a weight-transform layer
  ``adapted.<p>.z`` ``[T, c]``, ``adapted.<p>.w`` ``[T, P, c]`` (the adapted W^wt, its
  rank-one corrections already added) and ``adapted.<p>.b`` ``[T, P]``; for a plain layer
  ``adapted.<p>.w`` ``[T, d_in, d_out]`` and ``adapted.<p>.b`` ``[T, d_out]``;
* ``grad.<tensor>`` (the meta-gradient), ``loss.value_inner`` / ``loss.policy_inner`` /
  ``loss.value_outer`` / ``loss.policy_outer`` ``[T]`` and ``objective`` ``[1]``.

The adapted parameters are complete: theta_t = W^wt_t z_t + b^wt_t gives the adapted W*
and b* of task t, so :meth:`macaw_model.MacawModel.adapted_policies` needs nothing else.

The batch file the command reads has ``inner.obs`` ``[T, N, obs]``, ``inner.actions``
``[T, N, act]``, ``inner.mc_return`` ``[T, N]``, ``inner.terminal_obs`` ``[T, N, obs]``,
``inner.terminal_discount`` ``[T, N]`` and the same five under ``outer.``. The exported
adaptation batches (``models/<env>/batches/task-<k>.safetensors``) hold one task without
prefix (``obs`` ``[N, obs]``, ...): :func:`conformance_batch` turns one or more of them into
a conformance batch (the outer batch is the inner one; it changes only the gradient and
outer losses, never the adapted parameters).
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path
from typing import Sequence

import numpy as np
from safetensors import safe_open
from safetensors.numpy import save_file

BATCH_FIELDS = ("obs", "actions", "mc_return", "terminal_obs", "terminal_discount")
# Fields of one value per transition: `[N]` in batch files, `[T, N]` in conformance batches.
SCALAR_FIELDS = ("mc_return", "terminal_discount")

PathLike = str | os.PathLike


def read_batch(path: PathLike) -> dict[str, np.ndarray]:
    """One task's exported batch (``obs`` ``[N, obs]``, ..., ``terminal_discount`` ``[N]``)."""
    with safe_open(os.fspath(path), framework="numpy") as f:
        names = set(f.keys())
        missing = [n for n in BATCH_FIELDS if n not in names]
        if missing:
            raise ValueError(f"{os.fspath(path)} is not a one-task batch file: no {missing}")
        batch = {n: f.get_tensor(n).astype(np.float32, copy=False) for n in BATCH_FIELDS}
    n = batch["obs"].shape[0]
    for name, t in batch.items():
        want_rank = 1 if name in SCALAR_FIELDS else 2
        if t.ndim != want_rank or t.shape[0] != n:
            raise ValueError(f"{os.fspath(path)}: {name} has shape {list(t.shape)}")
    return batch


def conformance_batch(batches: Sequence[dict[str, np.ndarray]], out: PathLike) -> Path:
    """Writes the conformance batch file of one-task batches (all of the same size): every
    field stacked to ``[T, N, ...]`` under ``inner.`` and, the same values, ``outer.``."""
    if not batches:
        raise ValueError("no batch")
    tensors: dict[str, np.ndarray] = {}
    for field in BATCH_FIELDS:
        stacked = np.ascontiguousarray(np.stack([b[field] for b in batches]), dtype=np.float32)
        tensors[f"inner.{field}"] = stacked
        tensors[f"outer.{field}"] = stacked.copy()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, os.fspath(out))
    return out


def find_native(repo_root: PathLike | None = None) -> Path | None:
    """The native binary: ``$MACAW_NATIVE`` if set, else the repository's
    ``target/debug/native`` if present (``cargo build -p native``), else None."""
    env = os.environ.get("MACAW_NATIVE")
    if env:
        return Path(env)
    root = Path(repo_root) if repo_root else Path(__file__).resolve().parents[2]
    candidate = root / "target" / "debug" / "native"
    if candidate.is_file() and os.access(candidate, os.X_OK):
        return candidate
    return None


def run_conformance(
    model: PathLike,
    batch: PathLike,
    out: PathLike,
    native: PathLike | None = None,
    timeout: float | None = 1800,
    force: bool = False,
    engine: str | None = None,
) -> Path:
    """Runs ``native conformance --model M --batch B --out O`` and returns ``O``; an
    existing ``O`` is an error unless ``force`` (native's ``--force``). ``engine``
    (``"host"`` or ``"tensor"``) is native's ``--engine``; ``None`` leaves native's default,
    the host engine."""
    exe = Path(native) if native else find_native()
    if exe is None:
        raise FileNotFoundError("no native binary: build it (cargo build -p native) or set MACAW_NATIVE")
    cmd = [os.fspath(exe), "conformance", "--model", os.fspath(model), "--batch",
           os.fspath(batch), "--out", os.fspath(out)] + (["--force"] if force else [])
    if engine is not None:
        cmd += ["--engine", engine]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if done.returncode != 0:
        raise RuntimeError(
            f"{' '.join(cmd)} failed with status {done.returncode}:\n{done.stdout}{done.stderr}"
        )
    return Path(out)


def read_conformance(path: PathLike) -> dict[str, np.ndarray]:
    """Every tensor of a conformance output file."""
    with safe_open(os.fspath(path), framework="numpy") as f:
        return {name: f.get_tensor(name) for name in f.keys()}


def read_adapted(path: PathLike) -> dict[str, np.ndarray]:
    """The ``adapted.*`` tensors of a conformance output, under their model-file names
    (``policy.body.0.z`` ``[T, c]``, ...)."""
    prefix = "adapted."
    with safe_open(os.fspath(path), framework="numpy") as f:
        adapted = {
            name[len(prefix):]: f.get_tensor(name) for name in f.keys() if name.startswith(prefix)
        }
    if not adapted:
        raise ValueError(f"{os.fspath(path)} has no adapted.* tensors: not a conformance output")
    return adapted
