"""Small task files in the native data format, for the data and Minari tests."""

from __future__ import annotations

import numpy as np

from macaw_model.data import Trajectory, write_task_data

OBS, ACT = 20, 6  # cheetah-vel's sizes (the native reader checks them against the family)


def trajectories(seed: int, lengths=(7, 5, 9), terminated=(False, True, False)):
    rng = np.random.default_rng(seed)
    out = []
    for k, (l, term) in enumerate(zip(lengths, terminated)):
        out.append(Trajectory(
            obs=rng.normal(size=(l, OBS)).astype(np.float32),
            actions=rng.uniform(-1, 1, size=(l, ACT)).astype(np.float32),
            rewards=rng.normal(size=l).astype(np.float32),
            last_obs=rng.normal(size=OBS).astype(np.float32),
            terminated=term,
            train_step=np.arange(l) + 100 * k,
        ))
    return out


def write_small_task(path, task: int, seed: int | None = None, **kw):
    trajs = trajectories(task if seed is None else seed, **kw)
    write_task_data(path, trajs, env="cheetah-vel", task=task, obs_dim=OBS, act_dim=ACT,
                    gamma=0.99, algo="python-test", seed=task)
    return trajs
