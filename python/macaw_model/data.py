"""The offline data files: ``data/<env>/task-<k>.safetensors`` (``native/src/data/format.rs``).

Tensors, all f32, ``n`` transitions in collection order, trajectories contiguous and in
time order: ``obs`` ``[n, obs]``, ``actions`` ``[n, act]``, ``rewards`` ``[n]``,
``next_obs`` ``[n, obs]``, ``terminals`` ``[n]`` (1 on the last transition of a trajectory
that terminated), ``mc_return`` ``[n]``, ``terminal_obs`` ``[n, obs]``,
``terminal_discount`` ``[n]`` (gamma^(L-t), 0 if the trajectory terminated),
``train_step`` ``[n]`` and ``episode`` ``[n]`` (exact integers; episode ids count up from 0
without gaps). ``__metadata__["macaw_data"]`` is JSON with ``format`` =
``"macaw-task-data"``, ``format_version`` = 1, ``env``, ``task``, ``task_params``,
``gamma``, ``algo``, ``mode``, ``seed``, ``obs_dim``, ``act_dim``.

:func:`write_task_data` writes files the native reader accepts (its derived fields follow
``macaw_core::TaskBuffer::push``), which is how the tests make small inputs.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
from safetensors import safe_open
from safetensors.numpy import save_file

FORMAT = "macaw-task-data"
FORMAT_VERSION = 1
META_KEY = "macaw_data"
MAX_EXACT = 1 << 24

PathLike = str | os.PathLike


@dataclass
class Episode:
    """One trajectory of a task file."""

    index: int
    obs: np.ndarray  # [L, obs]: s_0 .. s_{L-1}
    actions: np.ndarray  # [L, act]
    rewards: np.ndarray  # [L]
    next_obs: np.ndarray  # [L, obs]: s_1 .. s_L
    terminated: bool  # ended by termination (else by the time limit or the end of collection)
    train_step: np.ndarray  # [L]

    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def observations(self) -> np.ndarray:
        """s_0 .. s_L (``[L + 1, obs]``), as Minari stores them."""
        return np.concatenate([self.obs, self.next_obs[-1:]], axis=0)


@dataclass
class TaskData:
    """One task's file: metadata and every tensor."""

    meta: dict
    tensors: dict[str, np.ndarray] = field(repr=False)

    def __len__(self) -> int:
        return len(self.tensors["rewards"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.tensors[name]

    @property
    def num_episodes(self) -> int:
        ep = self.tensors["episode"]
        return int(ep[-1]) + 1 if len(ep) else 0

    def episodes(self) -> list[Episode]:
        t = self.tensors
        ep = t["episode"].astype(np.int64)
        bounds = np.flatnonzero(np.diff(ep)) + 1
        starts = np.concatenate([[0], bounds])
        ends = np.concatenate([bounds, [len(ep)]])
        out = []
        for i, (lo, hi) in enumerate(zip(starts, ends)):
            if hi <= lo:
                continue
            out.append(
                Episode(
                    index=i,
                    obs=t["obs"][lo:hi],
                    actions=t["actions"][lo:hi],
                    rewards=t["rewards"][lo:hi],
                    next_obs=t["next_obs"][lo:hi],
                    terminated=bool(t["terminals"][hi - 1] == 1.0),
                    train_step=t["train_step"][lo:hi],
                )
            )
        return out


def read_task_data(path: PathLike) -> TaskData:
    """Reads and checks one task's file (the checks of the native reader)."""
    p = os.fspath(path)
    with safe_open(p, framework="numpy") as f:
        raw_meta = (f.metadata() or {}).get(META_KEY)
        tensors = {name: f.get_tensor(name) for name in f.keys()}
    if raw_meta is None:
        raise ValueError(f"{p}: no '{META_KEY}' entry: not a macaw data file")
    meta = json.loads(raw_meta)
    if meta.get("format") != FORMAT:
        raise ValueError(f"{p}: format {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{p}: format version {meta.get('format_version')}, expected {FORMAT_VERSION}")
    o, a = int(meta["obs_dim"]), int(meta["act_dim"])
    if "rewards" not in tensors:
        raise ValueError(f"{p}: tensor rewards is missing")
    n = tensors["rewards"].shape[0] if tensors["rewards"].ndim else 0
    shapes = {
        "obs": (n, o), "actions": (n, a), "rewards": (n,), "next_obs": (n, o),
        "terminals": (n,), "mc_return": (n,), "terminal_obs": (n, o),
        "terminal_discount": (n,), "train_step": (n,), "episode": (n,),
    }
    for name, shape in shapes.items():
        t = tensors.get(name)
        if t is None:
            raise ValueError(f"{p}: tensor {name} is missing")
        if t.shape != shape:
            raise ValueError(f"{p}: {name} has shape {list(t.shape)}, expected {list(shape)}")
        if not np.all(np.isfinite(t)):
            raise ValueError(f"{p}: {name} contains NaN or infinite values")
    for name in ("train_step", "episode"):
        v = tensors[name]
        if np.any((v < 0) | (v != np.floor(v)) | (v >= MAX_EXACT)):
            raise ValueError(f"{p}: {name} holds values that are not non-negative integers")
    ep = tensors["episode"].astype(np.int64)
    if n and (ep[0] != 0 or np.any((np.diff(ep) != 0) & (np.diff(ep) != 1))):
        raise ValueError(f"{p}: episode ids must count up from 0 without gaps")
    if np.any((tensors["terminals"] != 0) & (tensors["terminals"] != 1)):
        raise ValueError(f"{p}: terminals must be 0 or 1")
    return TaskData(meta=meta, tensors=tensors)


@dataclass
class Trajectory:
    """A trajectory to write: s_0..s_{L-1}, a_0..a_{L-1}, r_0..r_{L-1}, s_L."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    last_obs: np.ndarray
    terminated: bool = False
    train_step: np.ndarray | None = None


def task_data_tensors(
    trajectories: Sequence[Trajectory], obs_dim: int, act_dim: int, gamma: float
) -> dict[str, np.ndarray]:
    """The ten tensors of a task file, derived fields as ``macaw_core::TaskBuffer::push``
    computes them (returns accumulated in float64, then stored as f32)."""
    cols: dict[str, list] = {k: [] for k in (
        "obs", "actions", "rewards", "next_obs", "terminals", "mc_return",
        "terminal_obs", "terminal_discount", "train_step", "episode")}
    for e, tr in enumerate(trajectories):
        obs = np.asarray(tr.obs, dtype=np.float32)
        act = np.asarray(tr.actions, dtype=np.float32)
        rew = np.asarray(tr.rewards, dtype=np.float32)
        last = np.asarray(tr.last_obs, dtype=np.float32)
        l = len(rew)
        if l == 0 or obs.shape != (l, obs_dim) or act.shape != (l, act_dim) or last.shape != (obs_dim,):
            raise ValueError(
                f"trajectory {e}: obs {obs.shape}, actions {act.shape}, rewards {rew.shape}, "
                f"last_obs {last.shape} for sizes {obs_dim}/{act_dim}"
            )
        ret = np.zeros(l, dtype=np.float64)
        acc = 0.0
        for t in range(l - 1, -1, -1):
            acc = float(rew[t]) + gamma * acc
            ret[t] = acc
        steps = np.zeros(l) if tr.train_step is None else np.asarray(tr.train_step, dtype=np.float64)
        cols["obs"].append(obs)
        cols["actions"].append(act)
        cols["rewards"].append(rew)
        cols["next_obs"].append(np.concatenate([obs[1:], last[None]], axis=0))
        term = np.zeros(l, dtype=np.float32)
        if tr.terminated:
            term[-1] = 1.0
        cols["terminals"].append(term)
        cols["mc_return"].append(ret.astype(np.float32))
        cols["terminal_obs"].append(np.repeat(last[None], l, axis=0))
        disc = np.zeros(l) if tr.terminated else gamma ** np.arange(l, 0, -1, dtype=np.float64)
        cols["terminal_discount"].append(disc.astype(np.float32))
        cols["train_step"].append(steps.astype(np.float32))
        cols["episode"].append(np.full(l, e, dtype=np.float32))
    return {k: np.ascontiguousarray(np.concatenate(v, axis=0), dtype=np.float32) for k, v in cols.items()}


def write_task_data(
    path: PathLike,
    trajectories: Sequence[Trajectory],
    *,
    env: str,
    task: int,
    obs_dim: int,
    act_dim: int,
    gamma: float = 0.99,
    algo: str = "python",
    mode: str = "per-task",
    seed: int = 0,
    task_params: dict | None = None,
) -> Path:
    """Writes a task file in the native format. ``env`` must be a family the native reader
    knows (e.g. ``cheetah-vel``) and ``obs_dim`` / ``act_dim`` its sizes."""
    meta = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "env": env, "task": int(task),
        "task_params": task_params, "gamma": float(gamma), "algo": algo, "mode": mode,
        "seed": int(seed), "obs_dim": int(obs_dim), "act_dim": int(act_dim),
    }
    tensors = task_data_tensors(trajectories, obs_dim, act_dim, gamma)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, os.fspath(path), metadata={META_KEY: json.dumps(meta)})
    return path
