"""The 3D scene: one node per MuJoCo body, posed by MuJoCo's forward kinematics."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
import viser

from macaw_viser.rollout import RolloutError, load_rollout
from macaw_viser.scene import RolloutView, load_model


@pytest.fixture(scope="module")
def server():
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def _forward(model: mujoco.MjModel, qpos: np.ndarray) -> mujoco.MjData:
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    return data


def _same_rotation(a: np.ndarray, b: np.ndarray) -> bool:
    # q and -q are the same rotation.
    return bool(np.allclose(a, b, atol=1e-9) or np.allclose(a, -b, atol=1e-9))


@pytest.mark.parametrize(
    "name",
    ["cheetah-vel-task3-adapted.json", "ant-dir-task6-unadapted.json", "walker-params-task2-adapted.json"],
)
def test_one_node_per_body_posed_by_forward_kinematics(server, fixtures: Path, models_dir: Path, name: str) -> None:
    r = load_rollout(fixtures / name)
    model, path = load_model(models_dir, r.model_file)
    view = RolloutView(server.scene, model, path, r, f"test-{r.env}", np.array([0.0, 2.0, 0.0]))
    try:
        assert len(view.body_nodes) == model.nbody
        names = [n.name for n in view.body_nodes]
        assert len(set(names)) == model.nbody
        for b, n in enumerate(names):
            assert n.startswith(f"/test-{r.env}/bodies/{b:02d}_")
            assert n.endswith(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}")
        # Each body node holds that body's (non-plane) geoms.
        geoms = [g for g in range(model.ngeom) if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE]
        registry = server.scene._handle_from_node_name  # viser's own node table
        for g in geoms:
            b = model.geom_bodyid[g]
            assert f"{names[b]}/geom{g}" in registry
        for t in sorted({0, 1, r.steps // 2, r.steps}):
            view.show(t)
            data = _forward(model, r.qpos[t])
            for b, node in enumerate(view.body_nodes):
                np.testing.assert_allclose(node.position, data.xpos[b], atol=1e-9)
                assert _same_rotation(np.asarray(node.wxyz), data.xquat[b]), (t, b)
        # The root carries the lane offset; the world pose adds it.
        np.testing.assert_allclose(view.root.position, [0.0, 2.0, 0.0])
        np.testing.assert_allclose(view.world_position(r.steps), data.xpos[1] + [0.0, 2.0, 0.0])
        # Past the end of a shorter episode the last state stays.
        view.show(r.steps + 50)
        assert view.frame == r.steps
    finally:
        view.remove()
    assert not any(k.startswith(f"/test-{r.env}/") for k in server.scene._handle_from_node_name)


def test_view_refuses_another_models_rollout(server, fixtures: Path, models_dir: Path) -> None:
    r = load_rollout(fixtures / "cheetah-vel-task3-adapted.json")
    model, path = load_model(models_dir, "walker2d.xml")
    with pytest.raises(RolloutError, match="another model"):
        RolloutView(server.scene, model, path, r, "wrong", np.zeros(3))


def test_missing_model_file(tmp_path: Path) -> None:
    with pytest.raises(RolloutError, match="half_cheetah.xml not found in .*MACAW_MJCF_DIR"):
        load_model(tmp_path, "half_cheetah.xml")


def test_task_markers(server, fixtures: Path, models_dir: Path) -> None:
    # Cheetah-Vel: a post moving at the goal velocity from the torso's start.
    r = load_rollout(fixtures / "cheetah-vel-task3-adapted.json")
    model, path = load_model(models_dir, r.model_file)
    view = RolloutView(server.scene, model, path, r, "task-vel", np.zeros(3))
    view.show(10)
    x0 = view.xpos[0, 1, 0]
    assert view.pace is not None and view.arrow is None
    assert view.pace.position[0] == pytest.approx(x0 + 0.3 * r.dt * 10)
    view.remove()
    # Ant-Dir: an arrow above the torso, turned to the goal angle.
    r = load_rollout(fixtures / "ant-dir-task6-adapted.json")
    model, path = load_model(models_dir, r.model_file)
    view = RolloutView(server.scene, model, path, r, "task-dir", np.zeros(3))
    view.show(5)
    angle = r.task_params["angle"]
    assert view.arrow is not None
    np.testing.assert_allclose(view.arrow.wxyz, [np.cos(angle / 2), 0, 0, np.sin(angle / 2)])
    np.testing.assert_allclose(view.arrow.position, view.xpos[5, 1] + [0, 0, 0.35])
    view.remove()
    # Cheetah-Dir task 1 runs backwards: the arrow points along -x.
    r = load_rollout(fixtures / "cheetah-dir-task1-adapted.json")
    model, path = load_model(models_dir, r.model_file)
    view = RolloutView(server.scene, model, path, r, "task-back", np.zeros(3))
    assert view.arrow_yaw == pytest.approx(np.pi)
    view.remove()
