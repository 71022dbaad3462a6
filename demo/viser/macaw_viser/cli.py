"""Command line: `macaw-viser show|eval|check ...` (also `python -m macaw_viser`)."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import mujoco

from .rollout import RolloutError
from .sources import DEFAULT_NATIVE, NATIVE_ENV, Pair, collect, run_eval


def repo_root() -> Path | None:
    """The macaw checkout: the first of the working directory, its parents, or this
    package's parents that holds Cargo.toml and native/."""
    here = Path(__file__).resolve()
    for start in (Path.cwd().resolve(), here.parent):
        for d in (start, *start.parents):
            if (d / "Cargo.toml").is_file() and (d / "native").is_dir():
                return d
    return None


def default_models_dir() -> Path:
    env = os.environ.get("MACAW_MJCF_DIR")
    if env:
        return Path(env)
    root = repo_root()
    return (root / "models" / "mjcf") if root else Path("models/mjcf")


def _tasks(text: str) -> list[int]:
    try:
        return [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--tasks wants ids like 2,7, not {text!r}") from None


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="macaw-viser",
        description="Replay macaw rollouts (native rollout / native eval --out) in 3D "
        "with viser.",
    )
    sub = p.add_subparsers(dest="command", required=True)

    def view_options(q: argparse.ArgumentParser) -> None:
        q.add_argument("--models-dir", type=Path, default=None,
                       help="folder with the MJCF models (default: $MACAW_MJCF_DIR or the "
                       "repository's models/mjcf)")
        q.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
        q.add_argument("--port", type=int, default=8080, help="port (default 8080; taken: the next free one)")
        q.add_argument("--speed", type=float, default=1.0, help="playback speed (1 = real time)")
        q.add_argument("--paused", action="store_true", help="start paused")
        q.add_argument("--no-follow", action="store_true", help="camera does not follow the bodies")

    show = sub.add_parser("show", help="show recorded rollout files or folders of them")
    show.add_argument("paths", nargs="+", type=Path,
                      help="rollout JSON files, or folders with <env>-task<k>-<adapted|unadapted>.json")
    show.add_argument("--task", type=int, default=None, help="only this task id")
    view_options(show)

    ev = sub.add_parser("eval", help="run `native eval ... --out DIR` for a trained model, then show it")
    ev.add_argument("--model", type=Path, required=True, help="e.g. models/cheetah-vel/model.safetensors")
    ev.add_argument("--env", default=None, help="family (default: the one the model names)")
    ev.add_argument("--tasks", type=_tasks, default=None, help="task ids, e.g. 2,7 (default: native's)")
    ev.add_argument("--rollouts", type=int, default=1,
                    help="rollouts per task, passed on to native eval (default 1: only the "
                    "first of each task is recorded)")
    ev.add_argument("--out", "--record", dest="record", type=Path, default=None,
                    help="folder for the rollout files (default: runs/viser/<time> in the repository)")
    ev.add_argument("--native", default=None,
                    help=f"command that runs the native binary (default: ${NATIVE_ENV} or "
                    f"'{DEFAULT_NATIVE}'), e.g. target/release/native")
    view_options(ev)

    check = sub.add_parser("check", help="check rollout files against their models, show nothing")
    check.add_argument("paths", nargs="+", type=Path)
    check.add_argument("--task", type=int, default=None)
    check.add_argument("--models-dir", type=Path, default=None)
    return p


def _check(pairs: list[Pair], models_dir: Path) -> None:
    from .rollout import check_model
    from .scene import load_model

    models: dict[str, tuple[mujoco.MjModel, Path]] = {}
    for pair in pairs:
        for r in pair.rollouts():
            if r.model_file not in models:
                models[r.model_file] = load_model(models_dir, r.model_file)
            check_model(r, *models[r.model_file])
            warn_version(r.mujoco_version, r.path)
            print(r.describe())


def warn_version(version: str, path: Path) -> None:
    if version != mujoco.__version__:
        print(
            f"macaw-viser: warning: {path} was recorded with MuJoCo {version}, this is "
            f"{mujoco.__version__}; poses may differ slightly",
            file=sys.stderr,
        )


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    models_dir = args.models_dir or default_models_dir()
    try:
        if args.command == "eval":
            root = repo_root()
            record = args.record
            if record is None:
                base = (root or Path.cwd()) / "runs" / "viser"
                record = base / time.strftime("%Y%m%d-%H%M%S")
            pairs = run_eval(
                args.model.resolve(),
                args.tasks,
                record.resolve(),
                env=args.env,
                rollouts=args.rollouts,
                native=args.native,
                cwd=root,
            )
        else:
            pairs = collect(args.paths, args.task)
        if args.command == "check":
            _check(pairs, models_dir)
            return 0
        for pair in pairs:
            for r in pair.rollouts():
                warn_version(r.mujoco_version, r.path)
        from .app import Viewer

        viewer = Viewer(pairs, models_dir, host=args.host, port=args.port,
                        speed=args.speed, play=not args.paused, follow=not args.no_follow)
    except RolloutError as e:
        print(f"macaw-viser: error: {e}", file=sys.stderr)
        return 1
    print(f"macaw-viser: {len(pairs)} task(s); open http://{args.host}:{viewer.port} "
          "(Ctrl-C stops)", flush=True)
    viewer.serve_forever()
    return 0
