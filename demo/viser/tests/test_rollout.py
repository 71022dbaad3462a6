"""Loading rollout files: the fixtures, and clear messages for bad input."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from macaw_viser.rollout import RolloutError, check_model, load_rollout, task_text
from macaw_viser.scene import load_model
from macaw_viser.sources import collect


def test_fixture_loads(fixtures: Path) -> None:
    r = load_rollout(fixtures / "cheetah-vel-task3-adapted.json")
    assert (r.env, r.task, r.role, r.model_file) == ("cheetah-vel", 3, "adapted", "half_cheetah.xml")
    assert r.qpos.shape == (r.steps + 1, 9) and r.qvel.shape == (r.steps + 1, 9)
    assert r.actions.shape == (r.steps, 6) and r.rewards.shape == (r.steps,)
    assert r.task_params == {"kind": "velocity", "goal_velocity": pytest.approx(0.3)}
    assert r.total_reward == pytest.approx(r.rewards.sum())
    assert "0.300 m/s" in task_text(r.task_params)


def test_fixtures_pair_by_name(fixtures: Path) -> None:
    pairs = collect([fixtures])
    keys = [p.key for p in pairs]
    assert keys == ["ant-dir task 6", "cheetah-dir task 1", "cheetah-vel task 3", "walker-params task 2"]
    for p in pairs:
        assert p.unadapted is not None and p.adapted is not None
        assert p.unadapted.role == "unadapted" and p.adapted.role == "adapted"
    assert [p.key for p in collect([fixtures], task=6)] == ["ant-dir task 6"]


def test_truncated_file(copy_fixture, tmp_path: Path) -> None:
    src = copy_fixture("cheetah-vel-task3-adapted.json")
    text = src.read_text()
    for cut in (len(text) // 2, len(text) - 3, 10):
        bad = tmp_path / "cut.json"
        bad.write_text(text[:cut])
        with pytest.raises(RolloutError, match="truncated") as e:
            load_rollout(bad)
        assert str(bad) in str(e.value)
    empty = tmp_path / "empty.json"
    empty.write_text("")
    with pytest.raises(RolloutError, match="empty"):
        load_rollout(empty)


def test_not_json_or_not_a_rollout(tmp_path: Path) -> None:
    p = tmp_path / "x.json"
    p.write_text('{"format": "macaw-rollout",, }')
    with pytest.raises(RolloutError, match="not valid JSON"):
        load_rollout(p)
    p.write_text('{"format": "something-else"}')
    with pytest.raises(RolloutError, match="not a macaw rollout file"):
        load_rollout(p)
    with pytest.raises(RolloutError, match="no such rollout file"):
        load_rollout(tmp_path / "missing.json")


def _edit(src: Path, dst: Path, **changes) -> Path:
    doc = json.loads(src.read_text())
    for k, v in changes.items():
        doc[k] = v(doc[k]) if callable(v) else v
    dst.write_text(json.dumps(doc))
    return dst


def test_inconsistent_arrays(fixtures: Path, tmp_path: Path) -> None:
    src = fixtures / "cheetah-vel-task3-adapted.json"
    p = _edit(src, tmp_path / "a.json", qpos=lambda q: q[:-1])
    with pytest.raises(RolloutError, match="20 steps need 21 rows of qpos"):
        load_rollout(p)
    p = _edit(src, tmp_path / "b.json", actions=lambda a: [a[0][:3]] + a[1:])
    with pytest.raises(RolloutError, match="row 0 of actions has 3 values, act_dim says 6"):
        load_rollout(p)
    p = _edit(src, tmp_path / "c.json", version=2)
    with pytest.raises(RolloutError, match="version 2"):
        load_rollout(p)
    p = _edit(src, tmp_path / "d.json", rewards=lambda r: r[:5])
    with pytest.raises(RolloutError, match="20 steps need 20 rewards"):
        load_rollout(p)


def test_rollout_for_another_model(fixtures: Path, models_dir: Path, tmp_path: Path) -> None:
    cheetah = load_rollout(fixtures / "cheetah-vel-task3-adapted.json")
    ant, ant_path = load_model(models_dir, "ant.xml")
    with pytest.raises(RolloutError, match="recorded on half_cheetah.xml, not on ant.xml"):
        check_model(cheetah, ant, ant_path)
    # A file that names ant.xml but holds HalfCheetah states.
    p = _edit(fixtures / "cheetah-vel-task3-adapted.json", tmp_path / "x.json", model_file="ant.xml")
    wrong = load_rollout(p)
    with pytest.raises(RolloutError, match=r"nq=9.*nq=15.*belongs to another model"):
        check_model(wrong, ant, ant_path)


def test_file_name_and_content_disagree(fixtures: Path, copy_fixture) -> None:
    p = copy_fixture("ant-dir-task6-adapted.json", "cheetah-vel-task3-adapted.json")
    with pytest.raises(RolloutError, match="file name says cheetah-vel task 3.*ant-dir task 6"):
        load_rollout(p)


def test_pair_of_two_models(fixtures: Path, tmp_path: Path) -> None:
    # Same env/task and names, but the adapted one claims another model file.
    _edit(fixtures / "cheetah-vel-task3-unadapted.json", tmp_path / "cheetah-vel-task3-unadapted.json")
    _edit(fixtures / "cheetah-vel-task3-adapted.json", tmp_path / "cheetah-vel-task3-adapted.json",
          model_file="walker2d.xml")
    with pytest.raises(RolloutError, match="recorded on different models"):
        collect([tmp_path])


def test_mujoco_version_matches_native() -> None:
    assert mujoco.__version__ == "3.17.0"


def test_fixtures_are_small(fixtures: Path) -> None:
    total = sum(f.stat().st_size for f in fixtures.iterdir())
    assert total < 200_000
    assert all(np.isfinite(load_rollout(f).qpos).all() for f in fixtures.glob("*.json"))


def test_files_with_other_names_are_shown_on_their_own(fixtures: Path, copy_fixture) -> None:
    a = copy_fixture("cheetah-vel-task3-adapted.json", "first.json")
    b = copy_fixture("cheetah-vel-task3-unadapted.json", "second.json")
    pairs = collect([a, b])
    assert [p.key for p in pairs] == ["cheetah-vel task 3 (first.json)", "cheetah-vel task 3 (second.json)"]
    assert all(len(p.rollouts()) == 1 and p.rollouts()[0].role == "rollout" for p in pairs)
