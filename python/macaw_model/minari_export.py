"""Offline data to Minari (Farama's successor of D4RL), one dataset per task.

    python -m macaw_model.minari_export --data data/cheetah-vel --out minari-datasets [--tasks 2,7]

turns every ``<data>/task-<k>.safetensors`` (see :mod:`macaw_model.data`) into the local
Minari dataset ``macaw/<env>-task<k>-v0`` under ``--out`` (which becomes
``MINARI_DATASETS_PATH``; without ``--out`` the variable, or Minari's default
``~/.minari/datasets``, is used). Each trajectory of the file is one episode:

* ``observations`` ``[L + 1, obs]``: s_0 .. s_{L-1} from ``obs``, then s_L (the last
  ``next_obs``), float32;
* ``actions`` ``[L, act]``, ``rewards`` ``[L]`` (float32);
* ``terminations`` ``[L]``: the file's ``terminals`` (true only on the last step of a
  trajectory that terminated);
* ``truncations`` ``[L]``: true on the last step of a trajectory that did not terminate
  (it ended at the time limit, or collection stopped there).

Spaces are ``Box(-inf, inf, (obs,), float32)`` and ``Box(-1, 1, (act,), float32)``; there
is no Gymnasium environment (the tasks are the native MuJoCo ones), so ``env`` is None and
the description carries the task: family, task id and parameters, gamma, the collecting
algorithm and the source file. The derived MACAW fields (``mc_return``, ``terminal_obs``,
``terminal_discount``) are not stored: they follow from the episodes and gamma.

Load one back with::

    import minari
    ds = minari.load_dataset("macaw/cheetah-vel-task3-v0")   # MINARI_DATASETS_PATH set
    for ep in ds.iterate_episodes():
        ep.observations, ep.actions, ep.rewards, ep.terminations, ep.truncations
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from .data import TaskData, read_task_data

NAMESPACE = "macaw"
TASK_FILE = re.compile(r"^task-(\d+)\.safetensors$")

PathLike = str | os.PathLike


def dataset_id(env: str, task: int, namespace: str = NAMESPACE, version: int = 0) -> str:
    """``<namespace>/<env>-task<k>-v<version>``, e.g. ``macaw/cheetah-vel-task15-v0``."""
    return f"{namespace}/{env}-task{task}-v{version}"


def task_files(data_dir: PathLike, tasks: Sequence[int] | None = None) -> dict[int, Path]:
    """The task files of a data folder by task id (all, or those of ``tasks``)."""
    d = Path(data_dir)
    found = {}
    for p in d.iterdir() if d.is_dir() else []:
        m = TASK_FILE.match(p.name)
        if m:
            found[int(m.group(1))] = p
    if tasks is not None:
        missing = [t for t in tasks if t not in found]
        if missing:
            raise FileNotFoundError(f"no task file for task(s) {missing} in {d}")
        found = {t: found[t] for t in tasks}
    if not found:
        raise FileNotFoundError(f"no task-<k>.safetensors files in {d}")
    return dict(sorted(found.items()))


def episode_buffers(data: TaskData) -> list:
    """The episodes of a task file as minari ``EpisodeBuffer`` objects."""
    from minari.data_collector import EpisodeBuffer

    buffers = []
    for i, ep in enumerate(data.episodes()):
        l = len(ep)
        terminations = np.zeros(l, dtype=bool)
        truncations = np.zeros(l, dtype=bool)
        if ep.terminated:
            terminations[-1] = True
        else:
            truncations[-1] = True
        buffers.append(
            EpisodeBuffer(
                id=i,
                observations=np.ascontiguousarray(ep.observations, dtype=np.float32),
                actions=np.ascontiguousarray(ep.actions, dtype=np.float32),
                rewards=np.ascontiguousarray(ep.rewards, dtype=np.float32),
                terminations=terminations,
                truncations=truncations,
            )
        )
    return buffers


def spaces(obs_dim: int, act_dim: int):
    """The observation and action spaces of the exported datasets."""
    from gymnasium.spaces import Box

    obs = Box(low=-np.inf, high=np.inf, shape=(obs_dim,), dtype=np.float32)
    act = Box(low=-1.0, high=1.0, shape=(act_dim,), dtype=np.float32)
    return obs, act


def export_task(
    path: PathLike,
    *,
    namespace: str = NAMESPACE,
    version: int = 0,
    force: bool = False,
    author: str = "macaw",
    author_email: str = "-",
    code_permalink: str = "native/src/data/format.rs",
):
    """Exports one task file as a Minari dataset (into ``MINARI_DATASETS_PATH``) and returns
    the ``MinariDataset``. An existing dataset of that id is an error unless ``force``."""
    import minari
    from minari.storage.datasets_root_dir import get_dataset_path

    data = read_task_data(path)
    meta = data.meta
    env, task = str(meta["env"]), int(meta["task"])
    did = dataset_id(env, task, namespace, version)
    if force and get_dataset_path(did).exists():
        minari.delete_dataset(did)
    obs_space, act_space = spaces(int(meta["obs_dim"]), int(meta["act_dim"]))
    description = (
        f"macaw offline data of {env} task {task} ({len(data)} transitions, "
        f"{data.num_episodes} episodes), converted from {Path(path).name}. "
        f"Data metadata: {json.dumps(meta, sort_keys=True)}"
    )
    with warnings.catch_warnings():
        # No Gymnasium environment exists for these tasks: minari warns about env specs.
        warnings.filterwarnings("ignore", message=".*env.*", category=UserWarning)
        return minari.create_dataset_from_buffers(
            dataset_id=did,
            buffer=episode_buffers(data),
            env=None,
            algorithm_name=str(meta.get("algo", "unknown")),
            author=author,
            author_email=author_email,
            code_permalink=code_permalink,
            action_space=act_space,
            observation_space=obs_space,
            description=description,
            data_format="hdf5",
        )


def export(
    data_dir: PathLike,
    out: PathLike | None = None,
    tasks: Sequence[int] | None = None,
    *,
    namespace: str = NAMESPACE,
    version: int = 0,
    force: bool = False,
) -> list[str]:
    """Exports the task files of ``data_dir`` (all, or ``tasks``); ``out`` becomes
    ``MINARI_DATASETS_PATH``. Returns the dataset ids."""
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        os.environ["MINARI_DATASETS_PATH"] = os.fspath(Path(out).resolve())
    ids = []
    for _, path in task_files(data_dir, tasks).items():
        ds = export_task(path, namespace=namespace, version=version, force=force)
        ids.append(ds.spec.dataset_id)
    return ids


def _tasks(text: str) -> list[int]:
    return [int(t) for t in text.replace(" ", "").split(",") if t]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m macaw_model.minari_export",
        description="Convert macaw task files (data/<env>/task-<k>.safetensors) into local "
        "Minari datasets <namespace>/<env>-task<k>-v<version>.",
    )
    ap.add_argument("--data", required=True, help="folder of task files, e.g. data/cheetah-vel")
    ap.add_argument("--out", help="Minari datasets folder (sets MINARI_DATASETS_PATH)")
    ap.add_argument("--tasks", type=_tasks, help="comma-separated task ids (default: all files)")
    ap.add_argument("--namespace", default=NAMESPACE)
    ap.add_argument("--version", type=int, default=0)
    ap.add_argument("--force", action="store_true", help="replace datasets that already exist")
    a = ap.parse_args(argv)
    try:
        ids = export(a.data, a.out, a.tasks, namespace=a.namespace, version=a.version, force=a.force)
    except (FileNotFoundError, ValueError) as e:
        print(f"minari_export: {e}", file=sys.stderr)
        return 1
    root = os.environ.get("MINARI_DATASETS_PATH", "~/.minari/datasets")
    for i in ids:
        print(f"wrote {i} under {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
