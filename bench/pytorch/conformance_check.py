"""Independent cross-check of `native conformance` (macaw_core::conformance: the host engine
by default, the one that trains; `--engine tensor` for burn's autodiff): the meta-gradient of
every tensor, the adapted parameters of every task and the losses of the committed
Cheetah-Vel model, computed here in PyTorch float64 and compared with the Rust engine's
float32 output.

    python conformance_check.py [--native BIN] [--model M] [--out DIR] [--engine host|tensor]

prints, per tensor group, the largest relative difference (see `rel_diff`). The pytest test in
tests/test_conformance.py runs the same comparison with asserted tolerances.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", ".."))
sys.path.insert(0, HERE)

import torch  # noqa: E402

import macaw_torch as mt  # noqa: E402

MODEL = os.path.join(ROOT, "models", "cheetah-vel", "model.safetensors")
BATCH_TASKS = (2, 7, 15, 23, 26)


def find_native() -> str | None:
    """$MACAW_NATIVE, else target/release/native, else target/debug/native."""
    env = os.environ.get("MACAW_NATIVE")
    if env:
        return env
    for p in ("release", "debug"):
        path = os.path.join(ROOT, "target", p, "native")
        if os.access(path, os.X_OK):
            return path
    return None


def conformance_batch(seed: int = 0) -> dict:
    """The conformance batch of the committed model: per test task (2, 7, 15, 23, 26) the
    committed 256-transition adaptation batch as the inner batch, and 256 transitions drawn
    uniformly with replacement from it (fixed seed) as the outer batch; `[T, N, ...]`, f32."""
    g = torch.Generator().manual_seed(seed)
    inner = {k: [] for k in mt.BATCH_FIELDS}
    outer = {k: [] for k in mt.BATCH_FIELDS}
    for t in BATCH_TASKS:
        b, _ = mt.read_safetensors(os.path.join(ROOT, "models", "cheetah-vel", "batches", f"task-{t}.safetensors"))
        n = b["obs"].shape[0]
        u = torch.randint(0, n, (n,), generator=g)
        for k in mt.BATCH_FIELDS:
            inner[k].append(b[k])
            outer[k].append(b[k][u])
    out = {}
    for prefix, d in (("inner", inner), ("outer", outer)):
        for k, v in d.items():
            out[f"{prefix}.{k}"] = torch.stack(v).to(torch.float32)
    return out


def run_native(native: str, model: str, batch_path: str, out_path: str, engine: str = "host") -> dict:
    """`native conformance` with the core's engine `engine` (`host` or `tensor`)."""
    r = subprocess.run(
        [native, "conformance", "--model", model, "--batch", batch_path, "--out", out_path, "--force",
         "--engine", engine],
        capture_output=True,
        text=True,
        timeout=1800,
    )
    if r.returncode != 0:
        raise RuntimeError(f"native conformance failed ({r.returncode}): {r.stderr[-2000:]}")
    return mt.read_safetensors(out_path)[0]


def torch_side(model: str, batch: dict, dtype=torch.float64, second_order: bool | None = None,
               softplus: str = "exact") -> dict:
    """The conformance quantities computed here: `grad.*`, `adapted.*`, `loss.*`, `objective`.
    `softplus` selects how step sizes and c are computed (see `macaw_torch.set_softplus`)."""
    mt.set_softplus(softplus)
    try:
        return _torch_side(model, batch, dtype, second_order)
    finally:
        mt.set_softplus("exact")


def _torch_side(model: str, batch: dict, dtype, second_order) -> dict:
    layout, cfg, params = mt.load_model(model, dtype)
    inner = {k: batch[f"inner.{k}"].to(dtype) for k in mt.BATCH_FIELDS}
    outer = {k: batch[f"outer.{k}"].to(dtype) for k in mt.BATCH_FIELDS}
    total, terms, grads = mt.meta_gradient(layout, cfg, params, inner, outer, second_order)
    out = {f"grad.{k}": g.detach() for k, g in grads.items()}
    out["objective"] = total.reshape(1)
    for k, v in terms.items():
        out[f"loss.{k}"] = v
    # Adapted parameters as the conformance output has them: value function, policy body and
    # advantage head, one inner step each (head included), first-order arithmetic is the same
    # as second order for the values themselves.
    leaves = {k: v.detach().clone().requires_grad_(True) for k, v in params.items()}
    per_task = {}
    for t in range(inner["obs"].shape[0]):
        a = mt.adapt_task(layout, cfg, leaves, mt.task(inner, t), create_graph=False, adapt_head=True)
        for net, layers in (("value", layout.value), ("body", layout.body), ("head", layout.head)):
            for raw, layer in zip(a[net], layers):
                for r in ("z", "w", "b"):
                    per_task.setdefault(f"adapted.{layer.name}.{r}", []).append(raw[r].detach())
    for k, v in per_task.items():
        out[k] = torch.stack(v)
    return out


def rel_diff(ours: torch.Tensor, theirs: torch.Tensor) -> float:
    """max |ours - theirs| / max |ours|: the largest error relative to the tensor's scale (an
    elementwise relative error is meaningless for entries that are zero or nearly so)."""
    ours = ours.to(torch.float64).flatten()
    theirs = theirs.to(torch.float64).flatten()
    scale = ours.abs().max().item()
    err = (ours - theirs).abs().max().item()
    if scale == 0.0:
        return 0.0 if err == 0.0 else float("inf")
    return err / scale


def group_of(name: str) -> str:
    """A tensor's group for the report: kind (grad/adapted/loss), network, role."""
    parts = name.split(".")
    kind = parts[0]
    if kind in ("loss", "objective"):
        return kind
    rest = parts[1:]
    if rest[0] == "adv_coef":
        return f"{kind}.adv_coef"
    net = ".".join(rest[:2]) if rest[0] == "policy" else rest[0]
    return f"{kind}.{net}.{rest[-1]}"


def compare(ours: dict, theirs: dict) -> dict:
    """Per tensor: relative difference; raises if the names disagree."""
    a, b = set(ours), set(theirs)
    if a != b:
        raise AssertionError(f"names differ: only here {sorted(a - b)[:5]}, only in Rust {sorted(b - a)[:5]}")
    out = {}
    for k in sorted(a):
        if tuple(ours[k].shape) != tuple(theirs[k].shape):
            raise AssertionError(f"{k}: shape {tuple(ours[k].shape)} here, {tuple(theirs[k].shape)} in Rust")
        out[k] = rel_diff(ours[k], theirs[k])
    return out


def by_group(diffs: dict) -> dict:
    g = {}
    for k, v in diffs.items():
        gk = group_of(k)
        if v > g.get(gk, (-1.0, ""))[0]:
            g[gk] = (v, k)
    return dict(sorted(g.items()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--native", default=find_native())
    ap.add_argument("--model", default=MODEL)
    ap.add_argument("--out")
    ap.add_argument("--f32", action="store_true", help="also compute in float32 (rounding scale)")
    ap.add_argument("--engine", choices=("host", "tensor"), default="host",
                    help="the core's engine that computes native's side (default: host)")
    a = ap.parse_args()
    if not a.native:
        sys.exit("no native binary: cargo build --release -p native, or set MACAW_NATIVE")
    torch.set_num_threads(2)
    out_dir = a.out or tempfile.mkdtemp(prefix="macaw-conf-")
    batch = conformance_batch()
    bp, op = os.path.join(out_dir, "batch.safetensors"), os.path.join(out_dir, "rust.safetensors")
    mt.write_safetensors(bp, batch)
    rust = run_native(a.native, a.model, bp, op, a.engine)
    ours = torch_side(a.model, batch)
    diffs = by_group(compare(ours, rust))
    emul = by_group(compare(torch_side(a.model, batch, softplus="f32_log_exp"), rust))
    f32 = by_group(compare(ours, torch_side(a.model, batch, torch.float32))) if a.f32 else {}
    print("max relative difference per group: Rust (f32) against PyTorch f64 with the exact")
    print("softplus, against PyTorch f64 with ln(1 + e^x) in f32 for the step sizes and c, and")
    print("(--f32) PyTorch f32 against PyTorch f64")
    print(f"{'group':<28}{'exact softplus':>16}{'f32 ln(1+e^x)':>16}{'torch f32':>12}  worst tensor (exact)")
    for gk, (v, k) in diffs.items():
        t32 = f"{f32[gk][0]:.2e}" if gk in f32 else ""
        print(f"{gk:<28}{v:>16.2e}{emul[gk][0]:>16.2e}{t32:>12}  {k}")


if __name__ == "__main__":
    main()
