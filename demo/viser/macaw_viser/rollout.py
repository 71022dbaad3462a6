"""Reading macaw rollout files (``"format": "macaw-rollout"``, version 1).

The format is defined in ``native/src/record.rs``; this module checks the same things as
``Rollout::validate`` there (format tag, version, T + 1 states, T actions/rewards/flags,
row lengths) and a few more (the fields' types, finite states), and turns every problem
into a :class:`RolloutError` whose message names the file and says what is wrong.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "macaw-rollout"
VERSION = 1

# The pair naming of `native eval --out DIR`: DIR/<env>-task<k>-<adapted|unadapted>.json.
PAIR_NAME = re.compile(r"^(?P<env>.+)-task(?P<task>\d+)-(?P<role>adapted|unadapted)\.json$")
ROLES = ("unadapted", "adapted")

_REQUIRED: dict[str, type | tuple[type, ...]] = {
    "format": str,
    "version": int,
    "env": str,
    "task": int,
    "task_params": dict,
    "model_file": str,
    "mujoco_version": str,
    "timestep": (int, float),
    "frame_skip": int,
    "dt": (int, float),
    "nq": int,
    "nv": int,
    "obs_dim": int,
    "act_dim": int,
    "seed": int,
    "policy": str,
    "steps": int,
    "qpos": list,
    "qvel": list,
    "actions": list,
    "rewards": list,
    "terminated": list,
    "total_reward": (int, float),
}


class RolloutError(Exception):
    """A rollout file that cannot be shown; the message says which file and why."""


@dataclass
class Rollout:
    path: Path
    env: str
    task: int
    task_params: dict[str, Any]
    model_file: str
    mujoco_version: str
    timestep: float
    frame_skip: int
    dt: float
    nq: int
    nv: int
    obs_dim: int
    act_dim: int
    seed: int
    policy: str
    steps: int
    qpos: np.ndarray  # (T + 1, nq)
    qvel: np.ndarray  # (T + 1, nv)
    actions: np.ndarray  # (T, act_dim)
    rewards: np.ndarray  # (T,)
    terminated: np.ndarray  # (T,) bool
    total_reward: float
    # From the file name (`<env>-task<k>-<role>.json`) or else the `policy` field.
    role: str = field(default="rollout")

    @property
    def frames(self) -> int:
        """Number of states (T + 1)."""
        return self.steps + 1

    def describe(self) -> str:
        return (
            f"{self.path.name}: {self.env} task {self.task}, {self.role}, policy "
            f"{self.policy}, {self.steps} steps, return {self.total_reward:.3f}"
        )


def _unclosed(text: str) -> bool:
    """True when `text` ends inside a string or with brackets left open (a cut file)."""
    depth, in_string, escaped = 0, False, False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
    return in_string or depth > 0


def _json_error(path: Path, text: str, err: json.JSONDecodeError) -> RolloutError:
    if _unclosed(text):
        return RolloutError(
            f"{path}: the file is truncated: its JSON stops after {len(text.encode())} "
            f"bytes, before the rollout is complete (line {err.lineno}, column "
            f"{err.colno}: {err.msg}); record it again"
        )
    return RolloutError(
        f"{path}: not valid JSON ({err.msg} at line {err.lineno}, column {err.colno})"
    )


def _matrix(path: Path, doc: dict, key: str, rows: int, cols: int, what: str) -> np.ndarray:
    value = doc[key]
    if len(value) != rows:
        raise RolloutError(
            f"{path}: {doc['steps']} steps need {rows} rows of {key}, the file has "
            f"{len(value)}"
        )
    for i, row in enumerate(value):
        if not isinstance(row, list) or len(row) != cols:
            got = len(row) if isinstance(row, list) else type(row).__name__
            raise RolloutError(
                f"{path}: row {i} of {key} has {got} values, {what} says {cols}"
            )
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(rows, cols)
    except (TypeError, ValueError) as e:
        raise RolloutError(f"{path}: {key} holds something that is not a number ({e})")
    if not np.all(np.isfinite(arr)):
        raise RolloutError(f"{path}: {key} holds non-finite values")
    return arr


def parse_rollout(doc: Any, path: Path) -> Rollout:
    """Checks a decoded JSON document and builds the :class:`Rollout`."""
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        tag = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise RolloutError(
            f"{path}: not a macaw rollout file (format {tag!r}, expected {FORMAT!r})"
        )
    if doc.get("version") != VERSION:
        raise RolloutError(
            f"{path}: rollout format version {doc.get('version')!r}; this demo reads "
            f"version {VERSION}"
        )
    missing = [k for k in _REQUIRED if k not in doc]
    if missing:
        raise RolloutError(f"{path}: missing field(s) {', '.join(missing)}")
    for key, kind in _REQUIRED.items():
        value = doc[key]
        if isinstance(value, bool) or not isinstance(value, kind):
            raise RolloutError(
                f"{path}: field {key} is {type(value).__name__} {str(value)[:40]!r}, "
                "not the type record.rs writes"
            )
    t = doc["steps"]
    if t < 0 or min(doc["nq"], doc["nv"], doc["act_dim"]) <= 0:
        raise RolloutError(f"{path}: steps, nq, nv and act_dim must be positive")
    qpos = _matrix(path, doc, "qpos", t + 1, doc["nq"], "nq")
    qvel = _matrix(path, doc, "qvel", t + 1, doc["nv"], "nv")
    actions = _matrix(path, doc, "actions", t, doc["act_dim"], "act_dim")
    for key in ("rewards", "terminated"):
        if len(doc[key]) != t:
            raise RolloutError(
                f"{path}: {t} steps need {t} {key}, the file has {len(doc[key])}"
            )
    rewards = np.asarray(doc["rewards"], dtype=np.float64)
    if rewards.shape != (t,) or not np.all(np.isfinite(rewards)):
        raise RolloutError(f"{path}: rewards must be {t} finite numbers")
    if not all(isinstance(x, bool) for x in doc["terminated"]):
        raise RolloutError(f"{path}: terminated must be {t} booleans")
    kind = doc["task_params"].get("kind")
    if not isinstance(kind, str):
        raise RolloutError(f"{path}: task_params has no 'kind'")

    name = PAIR_NAME.match(path.name)
    if name is not None:
        if name["env"] != doc["env"] or int(name["task"]) != doc["task"]:
            raise RolloutError(
                f"{path}: the file name says {name['env']} task {name['task']}, but the "
                f"file holds {doc['env']} task {doc['task']}"
            )
        role = name["role"]
    else:
        role = doc["policy"] if doc["policy"] in ROLES else "rollout"

    return Rollout(
        path=path,
        env=doc["env"],
        task=doc["task"],
        task_params=doc["task_params"],
        model_file=doc["model_file"],
        mujoco_version=doc["mujoco_version"],
        timestep=float(doc["timestep"]),
        frame_skip=doc["frame_skip"],
        dt=float(doc["dt"]),
        nq=doc["nq"],
        nv=doc["nv"],
        obs_dim=doc["obs_dim"],
        act_dim=doc["act_dim"],
        seed=doc["seed"],
        policy=doc["policy"],
        steps=t,
        qpos=qpos,
        qvel=qvel,
        actions=actions,
        rewards=rewards,
        terminated=np.asarray(doc["terminated"], dtype=bool),
        total_reward=float(doc["total_reward"]),
        role=role,
    )


def load_rollout(path: str | Path) -> Rollout:
    """Reads and checks one rollout file; raises :class:`RolloutError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RolloutError(f"{path}: no such rollout file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise RolloutError(f"{path}: cannot read the rollout file ({e})") from None
    if not text.strip():
        raise RolloutError(f"{path}: the file is empty (truncated?); record it again")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise _json_error(path, text, e) from None
    return parse_rollout(doc, path)


def check_model(rollout: Rollout, model: Any, model_path: Path) -> None:
    """Checks that `rollout` was recorded on the MuJoCo model `model` (from `model_path`).

    The file name must be the rollout's `model_file` and the sizes (nq, nv, actuators)
    must agree; otherwise the rollout belongs to another model.
    """
    if model_path.name != rollout.model_file:
        raise RolloutError(
            f"{rollout.path}: this rollout was recorded on {rollout.model_file}, not on "
            f"{model_path.name}: it belongs to another model"
        )
    ours = (rollout.nq, rollout.nv, rollout.act_dim)
    theirs = (model.nq, model.nv, model.nu)
    if ours != theirs:
        raise RolloutError(
            f"{rollout.path}: recorded for {rollout.model_file} with nq={ours[0]}, "
            f"nv={ours[1]}, act_dim={ours[2]}, but {model_path} has nq={theirs[0]}, "
            f"nv={theirs[1]}, nu={theirs[2]}: the rollout belongs to another model"
        )
    if not math.isclose(model.opt.timestep, rollout.timestep, rel_tol=1e-9):
        raise RolloutError(
            f"{rollout.path}: recorded with timestep {rollout.timestep}, but "
            f"{model_path} has timestep {model.opt.timestep}: another model"
        )


def task_text(params: dict[str, Any]) -> str:
    """One line describing the task parameters."""
    kind = params.get("kind")
    if kind == "velocity":
        return f"run at {params['goal_velocity']:.3f} m/s forwards"
    if kind == "direction":
        d = params["direction"]
        return "run forwards (+x)" if d > 0 else "run backwards (-x)"
    if kind == "angle":
        a = params["angle"]
        return f"walk towards {math.degrees(a):.1f} deg (x-y plane)"
    if kind == "physics":
        parts = []
        for key in ("body_mass", "body_inertia", "dof_damping", "geom_friction"):
            vals = np.asarray(params.get(key, []), dtype=float).ravel()
            if vals.size:
                parts.append(f"{key} x{vals.min():.2f}..{vals.max():.2f}")
        return "changed physics: " + ", ".join(parts)
    return f"task {kind}"
