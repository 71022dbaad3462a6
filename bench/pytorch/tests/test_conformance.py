"""Cross-check of `native conformance` (macaw_core::conformance, float32: by default the host
engine, the one that trains; $MACAW_CONFORMANCE_ENGINE=tensor checks burn's autodiff instead)
against the independent PyTorch float64 implementation in bench/pytorch/macaw_torch.py.

Runs only where torch is installed (scripts/setup-torch.sh makes .venv-torch/, about 5 GB; not
part of CI) and a native binary exists ($MACAW_NATIVE, target/release/native or
target/debug/native):

    .venv-torch/bin/python -m pytest bench/pytorch/tests -q

Compared tensor by tensor, with rel_diff = max |torch - rust| / max |torch|: `grad.*` (the
meta-gradient of every tensor), `adapted.*` (every adapted tensor of every task, W^wt
materialised), `loss.*` (per task) and `objective`; on the committed Cheetah-Vel model and on a
freshly initialised model of the same configuration (written here), each with the conformance
batch of `conformance_check.conformance_batch` (the five committed adaptation batches as the
inner batches, 256 draws with replacement from each as the outer batches).

The step sizes and c are softplus(raw). burn 0.21's `activation::softplus` computes ln(1 + e^x),
which in float32 at x = ln(1e-3) gives 9.99547e-4 instead of 9.99500e-4 (4.7e-5 too large);
the value function's meta-gradient is sensitive to its step sizes, so against the exact
softplus Rust's value gradients differ by up to 8e-2 (trained model) or 7e-3 (fresh model)
while everything else agrees to 2.4e-3. With the float32 ln(1 + e^x) reproduced on the PyTorch
side every tensor agrees to 6e-6 (measured 2026-12-19 with a native binary built then). The
tests accept either softplus, whichever Rust turns out to use, and report which.

Tolerance: 5e-5 for every tensor. PyTorch's own float32 run of the same code differs from its
float64 run by up to 2e-5 on the gradients (3e-6 elsewhere): that is float32 rounding at these
sizes; Rust's summation orders differ, so 2.5x that. The largest measured difference is 6e-6.
The comparison can fail: the first-order meta-gradient, a small change of the method, is told
apart by orders of magnitude (asserted below).
"""

from __future__ import annotations

import json
import os
import sys

import pytest

torch = pytest.importorskip(
    "torch", reason="torch is not installed (run scripts/setup-torch.sh and use .venv-torch/bin/python)"
)

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import conformance_check as cc  # noqa: E402
import macaw_torch as mt  # noqa: E402

NATIVE = cc.find_native()
# The core's engine that computes native's side (`native conformance --engine`).
ENGINE = os.environ.get("MACAW_CONFORMANCE_ENGINE", "host")
needs_native = pytest.mark.skipif(
    NATIVE is None,
    reason="no native binary: run `cargo build --release -p native` or set MACAW_NATIVE",
)

TOL = 5e-5
SOFTPLUS_MODES = ("exact", "f32_log_exp")


@pytest.fixture(scope="module", autouse=True)
def _threads():
    torch.set_num_threads(2)


def _fresh_model(path: str, seed: int = 3) -> None:
    """A model file of the committed model's configuration and sizes with freshly initialised
    parameters (the method's initialisation)."""
    _, meta = mt.read_safetensors(cc.MODEL)
    info = json.loads(meta["macaw"])
    cfg = mt.Config.from_model_json(info["config"])
    layout = mt.Layout.new(cfg, info["obs_dim"], info["act_dim"])
    info["train_steps"] = 0
    mt.write_safetensors(path, mt.init_params(layout, cfg, torch.float32, seed), {"macaw": json.dumps(info)})


class Run:
    """Rust's conformance output and ours (both softplus variants) for one model."""

    def __init__(self, tmp: str, model: str):
        self.model = model
        self.batch = cc.conformance_batch()
        bp = os.path.join(tmp, "batch.safetensors")
        mt.write_safetensors(bp, self.batch)
        self.rust = cc.run_native(NATIVE, model, bp, os.path.join(tmp, "rust.safetensors"), ENGINE)
        self.ours = {m: cc.torch_side(model, self.batch, softplus=m) for m in SOFTPLUS_MODES}
        self.diffs = {m: cc.compare(self.ours[m], self.rust) for m in SOFTPLUS_MODES}
        # The softplus Rust uses: the variant that agrees best overall.
        self.mode = min(SOFTPLUS_MODES, key=lambda m: max(self.diffs[m].values()))

    def report(self, mode: str) -> str:
        return "; ".join(f"{g} {v:.1e} ({k})" for g, (v, k) in cc.by_group(self.diffs[mode]).items())


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    return Run(str(tmp_path_factory.mktemp("trained")), cc.MODEL)


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    tmp = str(tmp_path_factory.mktemp("fresh"))
    model = os.path.join(tmp, "model.safetensors")
    _fresh_model(model)
    return Run(tmp, model)


@needs_native
def test_names_and_shapes_match(trained):
    # compare() raised already if a name or shape differed; check the expected counts too.
    layout, _, _ = mt.load_model(cc.MODEL)
    assert sum(k.startswith("grad.") for k in trained.rust) == len(layout.tensor_names())
    adapted = [k for k in trained.rust if k.startswith("adapted.")]
    assert len(adapted) == 3 * (len(layout.value) + len(layout.body) + len(layout.head))
    assert tuple(trained.rust["adapted.value.1.w"].shape) == (5, 10100, 100)
    assert tuple(trained.rust["loss.value_outer"].shape) == (5,)


@pytest.mark.parametrize("which", ["trained", "fresh"])
@needs_native
def test_every_tensor_agrees(which, request):
    run = request.getfixturevalue(which)
    print(f"{which}: Rust's softplus looks like {run.mode!r}; {run.report(run.mode)}")
    bad = {k: v for k, v in run.diffs[run.mode].items() if v > TOL}
    assert not bad, f"{which} ({run.mode} softplus): {bad}; all groups: {run.report(run.mode)}"
    # Both engines' step sizes and c use the stable softplus (core/src/layers.rs and
    # core/src/host/kernels.rs).
    assert run.mode == "exact", run.report(run.mode)


@needs_native
def test_gradients_are_not_trivial(trained):
    # The advantage head's step sizes get no gradient (nothing after the inner loop reads the
    # adapted head), on both sides; every other tensor does.
    ours = trained.ours[trained.mode]
    for k in (k for k in trained.rust if k.startswith("grad.")):
        zero = k.startswith("grad.policy.head.") and k.endswith(".step")
        assert bool(trained.rust[k].abs().max() == 0) == zero, k
        assert bool(ours[k].abs().max() == 0) == zero, k


@needs_native
def test_softplus_variants_are_told_apart(trained):
    """The two softplus variants differ measurably on the value gradients, so the reported
    variant is a finding, not a coin toss."""
    other = "exact" if trained.mode == "f32_log_exp" else "f32_log_exp"
    worst = max(v for k, v in trained.diffs[other].items() if k.startswith("grad.value."))
    assert worst > 100 * TOL, (other, worst)


@needs_native
def test_first_order_is_told_apart(trained):
    """The comparison is discriminative: PyTorch's first-order meta-gradient is far from Rust's
    second-order one (c gets no first-order gradient at all)."""
    layout, cfg, params = mt.load_model(cc.MODEL, torch.float64)
    inner = {k: trained.batch[f"inner.{k}"].double() for k in mt.BATCH_FIELDS}
    outer = {k: trained.batch[f"outer.{k}"].double() for k in mt.BATCH_FIELDS}
    mt.set_softplus(trained.mode)
    try:
        _, _, fo = mt.meta_gradient(layout, cfg, params, inner, outer, second_order=False)
    finally:
        mt.set_softplus("exact")
    assert float(fo["adv_coef"].abs().max()) == 0.0
    assert cc.rel_diff(trained.rust["grad.adv_coef"], fo["adv_coef"]) == pytest.approx(1.0)
    far = {k: cc.rel_diff(trained.rust[f"grad.{k}"], fo[k]) for k in fo}
    far = {k: v for k, v in far.items() if v > 100 * TOL}
    assert len(far) >= 20, far
    assert any(k.startswith("value.") for k in far), far


def test_softplus_f32_reproduction():
    """The float32 ln(1 + e^x) of the step sizes: 4.7e-5 too large at ln(1e-3), exact in value
    where e^x is not small, and with the exact derivative."""
    x = torch.tensor([torch.log(torch.tensor(1e-3, dtype=torch.float64)).item(), 2.0], dtype=torch.float64,
                     requires_grad=True)
    mt.set_softplus("f32_log_exp")
    try:
        y = mt.softplus(x)
    finally:
        mt.set_softplus("exact")
    exact = torch.nn.functional.softplus(x)
    rel = ((y - exact) / exact).detach()
    assert 4.0e-5 < rel[0] < 5.5e-5, rel
    assert abs(rel[1]) < 1e-7, rel
    (g,) = torch.autograd.grad(y.sum(), x)
    assert torch.allclose(g, torch.sigmoid(x.detach()))
