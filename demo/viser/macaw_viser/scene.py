"""The 3D scene: one viser frame node per MuJoCo body of each shown rollout, the geoms as
meshes under their body's node, the task (goal arrow or pace marker) and a label.

Body poses come from MuJoCo's forward kinematics (`mj_kinematics`) on the recorded qpos,
computed once for every frame when the rollout is loaded; showing frame t then only sets
the nodes' positions and orientations.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import viser

from . import geometry
from .rollout import Rollout, RolloutError, check_model

# Colours per role: the unadapted rollout is drawn greyed out, the adapted in the model's
# own colours; the task arrows and labels use the role's accent colour.
ACCENT = {"unadapted": (120, 140, 200), "adapted": (230, 120, 40), "rollout": (60, 160, 90)}
GREY_MIX = {"unadapted": 0.55, "adapted": 0.0, "rollout": 0.0}
GREY = np.array([170.0, 175.0, 190.0])


def load_model(models_dir: Path, model_file: str) -> tuple[mujoco.MjModel, Path]:
    path = Path(models_dir) / model_file
    if not path.is_file():
        raise RolloutError(
            f"model file {model_file} not found in {models_dir} (pass --models-dir or set "
            "MACAW_MJCF_DIR)"
        )
    try:
        return mujoco.MjModel.from_xml_path(str(path)), path
    except ValueError as e:
        raise RolloutError(f"{path}: MuJoCo cannot load the model ({e})") from None


def body_poses(model: mujoco.MjModel, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World positions (F, nbody, 3) and quaternions wxyz (F, nbody, 4) of every body for
    every row of `qpos` (F, nq), by MuJoCo's forward kinematics."""
    data = mujoco.MjData(model)
    frames = len(qpos)
    xpos = np.empty((frames, model.nbody, 3))
    xquat = np.empty((frames, model.nbody, 4))
    for t in range(frames):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        xpos[t] = data.xpos
        xquat[t] = data.xquat
    return xpos, xquat


def _yaw_wxyz(angle: float) -> tuple[float, float, float, float]:
    return (math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2))


class RolloutView:
    """One rollout in the scene, under the node `/<name>` placed at `offset`."""

    def __init__(
        self,
        scene: viser.SceneApi,
        model: mujoco.MjModel,
        model_path: Path,
        rollout: Rollout,
        name: str,
        offset: np.ndarray,
    ) -> None:
        check_model(rollout, model, model_path)
        self.model = model
        self.rollout = rollout
        self.name = name
        self.offset = np.asarray(offset, dtype=float)
        self.xpos, self.xquat = body_poses(model, rollout.qpos)
        self.frame = -1
        role = rollout.role
        mix = GREY_MIX.get(role, 0.0)
        accent = ACCENT.get(role, ACCENT["rollout"])

        self.root = scene.add_frame(f"/{name}", show_axes=False, position=self.offset)
        self.body_nodes: list[viser.FrameHandle] = []
        for b in range(model.nbody):
            body_name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}"
            node = scene.add_frame(
                f"/{name}/bodies/{b:02d}_{body_name}",
                show_axes=False,
                position=self.xpos[0, b],
                wxyz=self.xquat[0, b],
            )
            self.body_nodes.append(node)
            for g in np.flatnonzero(model.geom_bodyid == b):
                if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
                    continue  # the ground is drawn once for the whole scene
                rgb, alpha = geometry.geom_rgb(model, g)
                if alpha <= 0.0:
                    continue
                mesh = geometry.geom_mesh(model, g)
                if mesh is None:
                    continue
                color = tuple(int(c) for c in (1 - mix) * np.array(rgb) + mix * GREY)
                scene.add_mesh_simple(
                    f"/{name}/bodies/{b:02d}_{body_name}/geom{g}",
                    mesh[0],
                    mesh[1],
                    color=color,
                    opacity=None if alpha >= 1.0 else alpha,
                    position=model.geom_pos[g],
                    wxyz=model.geom_quat[g],
                )

        # The body whose motion the task rewards: the first body below the world.
        self.torso = 1 if model.nbody > 1 else 0
        self.label = scene.add_label(
            f"/{name}/label",
            f"{role}: return {rollout.total_reward:.1f}",
            position=self.xpos[0, self.torso] + (0.0, 0.0, 0.6),
            anchor="bottom-center",
        )
        self._add_task(scene, accent)
        self.show(0)

    # The task: a pace marker moving at the goal velocity, or an arrow along the direction.
    def _add_task(self, scene: viser.SceneApi, accent: tuple[int, int, int]) -> None:
        params = self.rollout.task_params
        kind = params.get("kind")
        start = self.xpos[0, self.torso]
        self.pace: viser.SceneNodeHandle | None = None
        self.arrow: viser.SceneNodeHandle | None = None
        self.arrow_yaw = 0.0
        if kind == "velocity":
            v = float(params["goal_velocity"])
            self.pace_velocity = v
            # A thin post on the ground that moves at the goal velocity from the start x.
            verts, faces = geometry.cylinder(0.02, 0.4)
            self.pace = scene.add_mesh_simple(
                f"/{self.name}/task/pace",
                verts,
                faces,
                color=accent,
                opacity=0.6,
                position=(start[0], start[1], 0.4),
            )
            scene.add_arrows(
                f"/{self.name}/task/goal",
                np.array([[[0.0, 0.0, 0.0], [max(0.15, 0.5 * v), 0.0, 0.0]]]),
                accent,
                shaft_radius=0.012,
                head_radius=0.035,
                head_length=0.07,
                position=(start[0], start[1], 0.02),
            )
            return
        if kind == "direction":
            self.arrow_yaw = 0.0 if float(params["direction"]) > 0 else math.pi
        elif kind == "angle":
            self.arrow_yaw = float(params["angle"])
            # The ideal path on the ground from the start position.
            d = np.array([math.cos(self.arrow_yaw), math.sin(self.arrow_yaw), 0.0])
            scene.add_line_segments(
                f"/{self.name}/task/path",
                np.array([[start * (1, 1, 0), start * (1, 1, 0) + 20.0 * d]]),
                accent,
                thickness=0.02,
            )
        else:
            return
        self.arrow = scene.add_arrows(
            f"/{self.name}/task/arrow",
            np.array([[[0.0, 0.0, 0.0], [0.8, 0.0, 0.0]]]),
            accent,
            shaft_radius=0.015,
            head_radius=0.045,
            head_length=0.1,
            wxyz=_yaw_wxyz(self.arrow_yaw),
            position=start + (0.0, 0.0, 0.35),
        )

    @property
    def frames(self) -> int:
        return self.rollout.frames

    def show(self, t: int) -> None:
        """Shows state `t` (clamped to the rollout's last state: shorter episodes stop)."""
        t = int(min(max(t, 0), self.frames - 1))
        if t == self.frame:
            return
        self.frame = t
        for b, node in enumerate(self.body_nodes):
            node.position = self.xpos[t, b]
            node.wxyz = self.xquat[t, b]
        torso = self.xpos[t, self.torso]
        self.label.position = torso + (0.0, 0.0, 0.6)
        if self.arrow is not None:
            self.arrow.position = torso + (0.0, 0.0, 0.35)
        if self.pace is not None:
            x0 = self.xpos[0, self.torso]
            x = x0[0] + self.pace_velocity * self.rollout.dt * t
            self.pace.position = (x, x0[1], 0.4)

    def world_position(self, t: int) -> np.ndarray:
        """Position of the torso at state `t` in the parent of the rollout's root (the
        lane offset added)."""
        t = int(min(max(t, 0), self.frames - 1))
        return self.offset + self.xpos[t, self.torso]

    def remove(self) -> None:
        self.root.remove()


def lane_spacing(model: mujoco.MjModel, rollouts: list[Rollout]) -> float:
    """Distance between the side-by-side rollouts: the bodies' lateral extent plus a gap,
    or more for tasks that walk sideways (Ant-Dir)."""
    xpos = np.concatenate([body_poses(model, r.qpos)[0][:, 1:] for r in rollouts])
    width = float(np.ptp(xpos[..., 1])) + 2 * float(np.max(model.geom_rbound[1:], initial=0.1))
    return max(1.5, width + 1.0)
