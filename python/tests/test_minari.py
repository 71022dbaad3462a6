"""Offline data to Minari and back: every episode's arrays equal the task file's exactly."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

minari = pytest.importorskip("minari")
from gymnasium.spaces import Box  # noqa: E402

from macaw_model.data import read_task_data  # noqa: E402
from macaw_model.minari_export import dataset_id, export, main  # noqa: E402
from helpers import ACT, OBS, write_small_task  # noqa: E402


@pytest.fixture()
def minari_root(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def assert_same_episodes(ds, path):
    data = read_task_data(path)
    eps = data.episodes()
    assert ds.total_episodes == len(eps) == data.num_episodes
    assert ds.total_steps == len(data)
    loaded = list(ds.iterate_episodes())
    assert len(loaded) == len(eps)
    for got, want in zip(loaded, eps):
        assert got.observations.dtype == np.float32 and got.actions.dtype == np.float32
        np.testing.assert_array_equal(got.observations, want.observations)
        np.testing.assert_array_equal(got.observations[:-1], want.obs)
        np.testing.assert_array_equal(got.observations[1:], want.next_obs)
        np.testing.assert_array_equal(got.actions, want.actions)
        np.testing.assert_array_equal(got.rewards, want.rewards)
        np.testing.assert_array_equal(got.terminations, data["terminals"][data["episode"] == want.index] == 1)
        trunc = np.zeros(len(want), dtype=bool)
        trunc[-1] = not want.terminated
        np.testing.assert_array_equal(got.truncations, trunc)
        assert got.terminations.dtype == bool and got.truncations.dtype == bool
    # Every transition once, in order: the concatenated episodes are the file's arrays.
    np.testing.assert_array_equal(np.concatenate([e.actions for e in loaded]), data["actions"])
    np.testing.assert_array_equal(np.concatenate([e.rewards for e in loaded]), data["rewards"])
    np.testing.assert_array_equal(np.concatenate([e.observations[:-1] for e in loaded]), data["obs"])
    np.testing.assert_array_equal(np.concatenate([e.observations[1:] for e in loaded]), data["next_obs"])


def test_round_trip_through_minari(tmp_path, minari_root):
    data_dir = tmp_path / "data" / "cheetah-vel"
    write_small_task(data_dir / "task-3.safetensors", 3)
    write_small_task(data_dir / "task-11.safetensors", 11, lengths=(4, 6), terminated=(True, False))
    ids = export(data_dir, out=minari_root)
    assert ids == [dataset_id("cheetah-vel", 3), dataset_id("cheetah-vel", 11)]
    assert ids[0] == "macaw/cheetah-vel-task3-v0"
    for task, did in ((3, ids[0]), (11, ids[1])):
        ds = minari.load_dataset(did)
        assert isinstance(ds.observation_space, Box) and isinstance(ds.action_space, Box)
        assert ds.observation_space.shape == (OBS,) and ds.action_space.shape == (ACT,)
        assert ds.observation_space.dtype == np.float32
        assert np.all(ds.action_space.low == -1) and np.all(ds.action_space.high == 1)
        assert f"task {task}" in ds.storage.metadata["description"]
        assert ds.storage.metadata["algorithm_name"] == "python-test"
        assert_same_episodes(ds, data_dir / f"task-{task}.safetensors")
    assert set(minari.list_local_datasets()) == set(ids)
    # The two datasets are not the same data (the comparison can fail).
    a = next(minari.load_dataset(ids[0]).iterate_episodes())
    b = next(minari.load_dataset(ids[1]).iterate_episodes())
    assert not np.array_equal(a.actions[:4], b.actions[:4])


def test_cli_selects_tasks_and_refuses_to_overwrite(tmp_path, minari_root, capsys):
    data_dir = tmp_path / "cheetah-vel"
    for t in (1, 2, 5):
        write_small_task(data_dir / f"task-{t}.safetensors", t)
    out = tmp_path / "datasets"
    assert main(["--data", str(data_dir), "--out", str(out), "--tasks", "2,5"]) == 0
    assert os.environ["MINARI_DATASETS_PATH"] == str(out.resolve())
    assert set(minari.list_local_datasets()) == {"macaw/cheetah-vel-task2-v0", "macaw/cheetah-vel-task5-v0"}
    assert "wrote macaw/cheetah-vel-task2-v0" in capsys.readouterr().out
    with pytest.raises(ValueError, match="already exists"):
        export(data_dir, out, [2])
    assert main(["--data", str(data_dir), "--out", str(out), "--tasks", "2"]) == 1
    # --force replaces a dataset with the file's current contents.
    write_small_task(data_dir / "task-2.safetensors", 2, seed=99, lengths=(3,), terminated=(False,))
    assert main(["--data", str(data_dir), "--out", str(out), "--tasks", "2", "--force"]) == 0
    assert_same_episodes(minari.load_dataset("macaw/cheetah-vel-task2-v0"), data_dir / "task-2.safetensors")
    assert main(["--data", str(data_dir), "--out", str(out), "--tasks", "9"]) == 1


def test_module_runs_with_python_dash_m(tmp_path):
    data_dir = tmp_path / "cheetah-vel"
    write_small_task(data_dir / "task-7.safetensors", 7)
    out = tmp_path / "datasets"
    env = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path / "elsewhere")}
    done = subprocess.run(
        [sys.executable, "-m", "macaw_model.minari_export", "--data", str(data_dir), "--out", str(out)],
        capture_output=True, text=True, env=env, timeout=600,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert (out / "macaw" / "cheetah-vel-task7-v0" / "data").is_dir()
    assert not (tmp_path / "elsewhere" / "macaw").exists()


def test_round_trip_of_natively_collected_data(tmp_path, minari_root, native):
    """A file the native collector wrote (400 random-action steps of task 3, two 200-step
    episodes ended by the time limit) goes through Minari unchanged."""
    done = subprocess.run(
        [str(native), "collect", "--env", "cheetah-vel", "--tasks", "3", "--steps", "400",
         "--out", str(tmp_path / "data")],
        capture_output=True, text=True, timeout=600,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    path = tmp_path / "data" / "cheetah-vel" / "task-3.safetensors"
    data = read_task_data(path)
    assert len(data) == 400 and data.meta["task"] == 3
    ids = export(path.parent, out=minari_root)
    assert ids == ["macaw/cheetah-vel-task3-v0"]
    ds = minari.load_dataset(ids[0])
    assert_same_episodes(ds, path)
    assert [len(e) for e in ds.iterate_episodes()] == [len(e) for e in data.episodes()]
    assert all(e.truncations[-1] and not e.terminations.any() for e in ds.iterate_episodes())
