"""Where rollouts come from: files and folders named like `native eval --out DIR`
writes them (`<env>-task<k>-adapted.json`, `<env>-task<k>-unadapted.json`), or a fresh run
of that command."""

from __future__ import annotations

import os
import shlex
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from .rollout import PAIR_NAME, Rollout, RolloutError, load_rollout

# How the demo runs the native binary, unless --native or $MACAW_NATIVE says otherwise
# (a command line, split like a shell does: e.g. "target/release/native").
DEFAULT_NATIVE = "cargo run -p native --release --"
NATIVE_ENV = "MACAW_NATIVE"


@dataclass
class Pair:
    """The unadapted and adapted rollouts of one task (either may be missing)."""

    env: str
    task: int
    unadapted: Rollout | None = None
    adapted: Rollout | None = None
    # For a rollout shown on its own (a file not named <env>-task<k>-<role>.json).
    name: str | None = None

    @property
    def key(self) -> str:
        base = f"{self.env} task {self.task}"
        return f"{base} ({self.name})" if self.name else base

    def rollouts(self) -> list[Rollout]:
        return [r for r in (self.unadapted, self.adapted) if r is not None]


def _add(pairs: dict[tuple[str, int], Pair], loose: list[Pair], r: Rollout) -> None:
    if r.role not in ("adapted", "unadapted"):
        loose.append(Pair(r.env, r.task, adapted=r, name=r.path.name))
        return
    pair = pairs.setdefault((r.env, r.task), Pair(r.env, r.task))
    other = pair.adapted if r.role == "unadapted" else pair.unadapted
    if getattr(pair, r.role) is not None:
        raise RolloutError(
            f"two {r.role} rollouts for {pair.key}: {getattr(pair, r.role).path} and {r.path}"
        )
    if other is not None and other.model_file != r.model_file:
        raise RolloutError(
            f"{r.path} ({r.model_file}) and {other.path} ({other.model_file}) are paired "
            f"as {pair.key} but were recorded on different models"
        )
    setattr(pair, r.role, r)


def collect(paths: list[str | Path], task: int | None = None) -> list[Pair]:
    """Loads the rollouts named by `paths` (files, or folders holding
    `<env>-task<k>-<role>.json` files) and pairs them by env and task. Files with other
    names are shown on their own. `task` keeps only that task."""
    pairs: dict[tuple[str, int], Pair] = {}
    loose: list[Pair] = []
    for p in map(Path, paths):
        if p.is_dir():
            files = sorted(f for f in p.glob("*.json") if PAIR_NAME.match(f.name))
            if not files:
                raise RolloutError(
                    f"{p}: no rollout files named <env>-task<k>-adapted.json or "
                    "-unadapted.json in this folder"
                )
        else:
            files = [p]
        for f in files:
            if task is not None:
                m = PAIR_NAME.match(f.name)
                if m is not None and int(m["task"]) != task:
                    continue
            r = load_rollout(f)
            if task is None or r.task == task:
                _add(pairs, loose, r)
    out = sorted(pairs.values(), key=lambda q: (q.env, q.task)) + loose
    if not out:
        raise RolloutError(f"no rollouts for task {task} in {', '.join(map(str, paths))}")
    return out


def native_command(native: str | None = None) -> list[str]:
    """The command that runs the native binary: `native`, else $MACAW_NATIVE, else
    `cargo run -p native --release --`."""
    text = native or os.environ.get(NATIVE_ENV) or DEFAULT_NATIVE
    cmd = shlex.split(text)
    if not cmd:
        raise RolloutError(f"empty native command (--native / ${NATIVE_ENV})")
    return cmd


def eval_command(
    native: list[str],
    model: Path,
    tasks: list[int] | None,
    record: Path,
    env: str | None = None,
    rollouts: int | None = None,
) -> list[str]:
    cmd = [*native, "eval", "--model", str(model)]
    if env:
        cmd += ["--env", env]
    if tasks:
        cmd += ["--tasks", ",".join(str(t) for t in tasks)]
    if rollouts is not None:
        cmd += ["--rollouts", str(rollouts)]
    return cmd + ["--out", str(record)]


def run_eval(
    model: Path,
    tasks: list[int] | None,
    record: Path,
    *,
    env: str | None = None,
    rollouts: int | None = None,
    native: str | None = None,
    cwd: Path | None = None,
) -> list[Pair]:
    """Runs `native eval --model M [--env E] [--tasks ...] [--rollouts N] --out DIR`
    (from `cwd`, the repository root) and returns the pairs it wrote (for `tasks`, or all
    it wrote when no tasks are given). Raises RolloutError when the command fails or does
    not write the files."""
    model = Path(model)
    if not model.exists():
        raise RolloutError(f"{model}: no such model file (train one with meta-train first)")
    record = Path(record)
    record.mkdir(parents=True, exist_ok=True)
    cmd = eval_command(native_command(native), model, tasks, record, env, rollouts)
    print(f"macaw-viser: running {shlex.join(cmd)}", flush=True)
    started = time.time()
    try:
        done = subprocess.run(cmd, cwd=cwd)
    except (FileNotFoundError, PermissionError) as e:
        raise RolloutError(
            f"cannot run {cmd[0]!r} ({e.strerror}): set --native or ${NATIVE_ENV} to the "
            "native binary or a command that runs it"
        ) from None
    if done.returncode != 0:
        raise RolloutError(
            f"native eval failed with exit status {done.returncode}: {shlex.join(cmd)}"
        )

    def fresh(pattern: str) -> list[Path]:
        return [
            f
            for f in sorted(record.glob(pattern))
            if PAIR_NAME.match(f.name) and f.stat().st_mtime >= started - 1.0
        ]

    prefix = f"{env}-" if env else "*-"
    if not tasks:
        files = fresh(prefix + "task*.json")
        if not files:
            raise RolloutError(
                f"native eval finished but wrote no <env>-task<k>-adapted.json / "
                f"-unadapted.json in {record}"
            )
        return collect(files)
    pairs = []
    for k in tasks:
        files = fresh(f"{prefix}task{k}-*.json")
        if not files:
            raise RolloutError(
                f"native eval finished but wrote no {prefix}task{k}-*.json in {record} "
                f"(expected <env>-task{k}-adapted.json and -unadapted.json)"
            )
        pairs += collect(files)
    return pairs
