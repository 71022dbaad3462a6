"""Task data files: what the Python side writes, reads back and the native reader accepts."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from macaw_model.data import read_task_data
from helpers import ACT, OBS, write_small_task


def test_written_task_file_reads_back_with_derived_fields(tmp_path):
    path = tmp_path / "task-3.safetensors"
    trajs = write_small_task(path, 3)
    data = read_task_data(path)
    assert data.meta["format"] == "macaw-task-data" and data.meta["env"] == "cheetah-vel"
    assert data.meta["task"] == 3 and data.meta["obs_dim"] == OBS and data.meta["act_dim"] == ACT
    assert len(data) == 21 and data.num_episodes == 3
    eps = data.episodes()
    assert [len(e) for e in eps] == [7, 5, 9]
    assert [e.terminated for e in eps] == [False, True, False]
    for tr, ep in zip(trajs, eps):
        np.testing.assert_array_equal(ep.obs, tr.obs)
        np.testing.assert_array_equal(ep.actions, tr.actions)
        np.testing.assert_array_equal(ep.rewards, tr.rewards)
        np.testing.assert_array_equal(ep.next_obs[:-1], tr.obs[1:])
        np.testing.assert_array_equal(ep.next_obs[-1], tr.last_obs)
        np.testing.assert_array_equal(ep.observations, np.vstack([tr.obs, tr.last_obs]))
    # Derived fields of the second (terminated) trajectory, by hand.
    lo, hi = 7, 12
    r = trajs[1].rewards.astype(np.float64)
    ret = [sum(0.99 ** (i - t) * r[i] for i in range(t, 5)) for t in range(5)]
    np.testing.assert_allclose(data["mc_return"][lo:hi], ret, rtol=1e-6)
    np.testing.assert_array_equal(data["terminal_discount"][lo:hi], 0.0)
    np.testing.assert_array_equal(data["terminals"][lo:hi], [0, 0, 0, 0, 1])
    np.testing.assert_array_equal(data["terminal_obs"][lo:hi], np.repeat(trajs[1].last_obs[None], 5, 0))
    # ... and of the first (time limit): gamma^(L - t).
    np.testing.assert_allclose(data["terminal_discount"][:7], 0.99 ** np.arange(7, 0, -1), rtol=1e-6)
    np.testing.assert_array_equal(data["terminals"][:7], 0.0)
    np.testing.assert_array_equal(data["episode"], np.repeat([0, 1, 2], [7, 5, 9]))


def test_bad_task_files_are_rejected(tmp_path):
    from safetensors.numpy import load_file, save_file
    import json

    path = tmp_path / "task-1.safetensors"
    write_small_task(path, 1)
    tensors = load_file(str(path))
    meta = read_task_data(path).meta
    tensors["episode"][3] = 2.0  # a gap: 0, 0, 0, 2
    save_file(tensors, str(tmp_path / "gap.safetensors"), metadata={"macaw_data": json.dumps(meta)})
    with pytest.raises(ValueError, match="without gaps"):
        read_task_data(tmp_path / "gap.safetensors")
    save_file(load_file(str(path)), str(tmp_path / "nometa.safetensors"))
    with pytest.raises(ValueError, match="not a macaw data file"):
        read_task_data(tmp_path / "nometa.safetensors")


def test_native_reader_accepts_the_python_written_file(tmp_path, native):
    path = tmp_path / "task-4.safetensors"
    write_small_task(path, 4)
    done = subprocess.run([str(native), "data", "info", str(path)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    text = done.stdout + done.stderr
    assert "21 transitions" in text and "cheetah-vel" in text, text
    # A file the native reader must refuse: sizes that are not cheetah-vel's.
    from macaw_model.data import Trajectory, write_task_data
    bad = tmp_path / "task-5.safetensors"
    write_task_data(bad, [Trajectory(np.zeros((2, 3)), np.zeros((2, 1)), np.zeros(2), np.zeros(3))],
                    env="cheetah-vel", task=5, obs_dim=3, act_dim=1)
    done = subprocess.run([str(native), "data", "info", str(bad)], capture_output=True, text=True, timeout=600)
    assert done.returncode != 0
