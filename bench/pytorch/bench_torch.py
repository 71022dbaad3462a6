"""PyTorch side of the benchmark (`core/examples/bench.rs`): the standard configuration at
Cheetah sizes (obs 20, act 6, 3 x 100 weight-transform layers, latent 100, advantage head 32,
5 tasks x 256 inner and 256 outer transitions), float32, CPU, 2 threads.

Operations (the bench's labels):
  meta_step_second_order   one meta-step with the exact meta-gradient (+ Adam update)
  meta_step_first_order    one meta-step with the first-order meta-gradient (+ Adam update)
  adaptation               1 value + 1 policy step on 256 transitions, then W*, b* of the actor
  act                      mean action of the adapted actor (materialised W*, b*), 1 observation
  act_recompute_w          the same, recomputing W* = W^wt z + b^wt on every call (what a
                           straightforward weight-transform forward does)

Standalone:  python bench_torch.py [--reps N] [--json FILE]
`--threads N` (default 2, or $MACAW_TORCH_THREADS) sets torch.set_num_threads.
Server mode (`--serve`, used by bench.rs to alternate Rust and PyTorch repetitions): prints
one line `ready {json}`, then for every line `OP COUNT` on stdin runs OP COUNT times and prints
the seconds per call (measured here, so the pipe is not timed); `quit` ends it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import torch  # noqa: E402

import macaw_torch as mt  # noqa: E402

OBS, ACT, TASKS, N = 20, 6, 5, 256
OPS = ("meta_step_second_order", "meta_step_first_order", "adaptation", "act", "act_recompute_w")


def random_task_buffer(g: torch.Generator, trajectories: int = 5, length: int = 200, gamma: float = 0.99) -> dict:
    """Random trajectories like core/examples/support/random_buffer.rs: observations and
    actions in [-1, 1], rewards in [-1, 0], cut by the time limit (terminal obs zero)."""
    obs = torch.rand(trajectories, length, OBS, generator=g) * 2 - 1
    act = torch.rand(trajectories, length, ACT, generator=g) * 2 - 1
    rew = -torch.rand(trajectories, length, generator=g)
    ret = torch.zeros_like(rew)
    acc = torch.zeros(trajectories)
    for t in reversed(range(length)):
        acc = rew[:, t] + gamma * acc
        ret[:, t] = acc
    disc = gamma ** (length - torch.arange(length, dtype=torch.float32))
    return {
        "obs": obs.reshape(-1, OBS),
        "actions": act.reshape(-1, ACT),
        "mc_return": ret.reshape(-1),
        "terminal_obs": torch.zeros(trajectories * length, OBS),
        "terminal_discount": disc.repeat(trajectories),
    }


def meta_batch(g: torch.Generator, bufs: list) -> tuple:
    """Inner: 256 contiguous transitions from a random start; outer: 256 uniform."""
    inner, outer = {k: [] for k in mt.BATCH_FIELDS}, {k: [] for k in mt.BATCH_FIELDS}
    for b in bufs:
        n = b["obs"].shape[0]
        s = int(torch.randint(0, n - N + 1, (1,), generator=g))
        u = torch.randint(0, n, (N,), generator=g)
        for k in mt.BATCH_FIELDS:
            inner[k].append(b[k][s : s + N])
            outer[k].append(b[k][u])
    return ({k: torch.stack(v) for k, v in inner.items()}, {k: torch.stack(v) for k, v in outer.items()})


class Bench:
    def __init__(self, threads: int = 2, seed: int = 0):
        torch.set_num_threads(threads)
        g = torch.Generator().manual_seed(seed + 1)
        cfg = mt.Config()
        self.layout = mt.Layout.new(cfg, OBS, ACT)
        params = mt.init_params(self.layout, cfg, torch.float32, seed)
        bufs = [random_task_buffer(g) for _ in range(TASKS)]
        self.inner, self.outer = meta_batch(g, bufs)
        self.learners = {
            "meta_step_second_order": (mt.MetaLearner(self.layout, cfg, params), True),
            "meta_step_first_order": (mt.MetaLearner(self.layout, cfg, params), False),
        }
        u = torch.randint(0, bufs[0]["obs"].shape[0], (N,), generator=g)
        self.one = mt.task({k: v[u].unsqueeze(0) for k, v in bufs[0].items()}, 0)
        self.adapter = mt.Adapter(self.layout, cfg, params)
        self.actor = self.adapter.adapt(self.one)
        self.params = params
        self.obs = torch.full((OBS,), 0.1)

    def act_recompute(self) -> torch.Tensor:
        with torch.inference_mode():
            thetas = [mt.theta_of(r) for r in mt.raw_of(self.params, self.layout.body)]
            h, _ = mt.forward(self.layout.body, thetas, self.obs.reshape(1, -1))
            return torch.clamp(torch.tanh(h), -1.0, 1.0)[0]

    def run(self, op: str, count: int) -> float:
        """Seconds per call of `count` calls of `op`."""
        if op in self.learners:
            learner, so = self.learners[op]
            f = lambda: learner.step(self.inner, self.outer, so)  # noqa: E731
        elif op == "adaptation":
            f = lambda: self.adapter.adapt(self.one)  # noqa: E731
        elif op == "act":
            f = lambda: self.actor.act(self.obs)  # noqa: E731
        elif op == "act_recompute_w":
            f = self.act_recompute
        else:
            raise ValueError(f"unknown op {op}")
        s = time.perf_counter()
        for _ in range(count):
            f()
        return (time.perf_counter() - s) / count


def info() -> dict:
    return {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "dtype": "float32",
        "device": "cpu",
        "ops": list(OPS),
    }


def serve(bench: Bench) -> None:
    print("ready " + json.dumps(info()), flush=True)
    for line in sys.stdin:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "quit":
            break
        try:
            secs = bench.run(parts[0], int(parts[1]) if len(parts) > 1 else 1)
            print(f"{secs!r}", flush=True)
        except Exception as e:  # the Rust side reads the error and stops asking
            print(f"error {type(e).__name__}: {e}".replace("\n", " "), flush=True)


def standalone(bench: Bench, reps: int) -> dict:
    out = {}
    for op in OPS:
        count = 200 if op.startswith("act") else 1
        r = reps * 4 if op in ("adaptation",) or op.startswith("act") else reps
        bench.run(op, count)
        t = sorted(bench.run(op, count) for _ in range(r))
        out[op] = [statistics.median(t), t[0], t[-1]]
        print(f"{op:<26} median {fmt(out[op][0]):>10} (min {fmt(t[0])}, max {fmt(t[-1])})", flush=True)
    return out


def fmt(s: float) -> str:
    return f"{s * 1e6:.1f} us" if s < 1e-3 else f"{s * 1e3:.2f} ms"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--serve", action="store_true")
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument(
        "--threads", type=int, default=int(os.environ.get("MACAW_TORCH_THREADS", "2")),
        help="torch.set_num_threads (default 2, or $MACAW_TORCH_THREADS)",
    )
    ap.add_argument("--json")
    a = ap.parse_args()
    bench = Bench(a.threads)
    if a.serve:
        serve(bench)
        return
    res = {"info": info(), "seconds_median_min_max": standalone(bench, a.reps)}
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)
    else:
        print(json.dumps(res))


if __name__ == "__main__":
    main()
