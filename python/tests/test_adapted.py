"""Adapted policies from `native conformance` output.

The fixture's `adapted` actions come from web/examples/cheetah_reference.rs:
`macaw_core::Adapter::adapt` (the fast host path) on models/cheetah-vel/batches/task-15.
`native conformance` adapts with the same host engine by default (`HostModel`, second order,
one value step then one policy step with the learned step sizes) on the same batch, and with
`--engine tensor` with `macaw_core::adapt::adapt` (burn's tensors; core/tests/adaptation.rs
checks the two actors agree to 1e-5), so the actions of the adapted parameters it writes
must match the fixture.
"""

from __future__ import annotations

import numpy as np
import pytest

from macaw_model import ModelFileError
from macaw_model.conformance import (
    BATCH_FIELDS,
    conformance_batch,
    read_adapted,
    read_batch,
    read_conformance,
)


def test_adapted_actions_equal_the_native_fixture(model, expected, conformance_task15):
    obs = np.asarray(expected["obs"], dtype=np.float32)
    want = np.asarray(expected["adapted"], dtype=np.float32)
    policies = model.adapted_policies(conformance_task15)
    assert len(policies) == 1
    got = policies[0].act(obs)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    # The test means something: adaptation moved the actions well beyond the tolerance.
    meta = model.meta_policy().act(obs)
    assert np.abs(got - meta).max() > 1e-3
    assert np.abs(np.asarray(expected["meta"]) - want).max() > 1e-3


def test_conformance_output_holds_every_adapted_network_tensor(model, conformance_task15):
    out = read_conformance(conformance_task15)
    adapted = read_adapted(conformance_task15)
    for network in ("value", "policy.body", "policy.head"):
        for name, shape in model.expected_shapes(network).items():
            if name.endswith(".step"):
                assert name not in adapted
                continue
            assert adapted[name].shape == (1, *shape), name
    for loss in ("value_inner", "policy_inner", "value_outer", "policy_outer"):
        assert out[f"loss.{loss}"].shape == (1,)
        assert np.isfinite(out[f"loss.{loss}"]).all()
    # Adaptation changed z, W^wt and b^wt of the first policy layer.
    for role in ("z", "w", "b"):
        name = f"policy.body.0.{role}"
        assert not np.array_equal(adapted[name][0], model.tensors[name]), name


def test_adapted_value_function_lowers_the_inner_value_loss(model, conformance_task15, expected, root):
    """A second, independent use of the adapted tensors: the adapted value function fits the
    batch's Monte-Carlo returns better than the meta-learned one."""
    batch = read_batch(root / expected["batch"])
    adapted = read_adapted(conformance_task15)
    v_meta = model.mlp("value").forward(batch["obs"])[:, 0]
    v_adapted = model.mlp("value", lambda n: adapted[n][0]).forward(batch["obs"])[:, 0]
    before = np.mean((v_meta - batch["mc_return"]) ** 2)
    after = np.mean((v_adapted - batch["mc_return"]) ** 2)
    assert after < before
    out = read_conformance(conformance_task15)
    # loss.value_inner is the MSE before the step, on the meta-parameters.
    assert out["loss.value_inner"][0] == pytest.approx(before, rel=1e-4)


def test_conformance_batch_stacks_inner_and_outer(tmp_path, root, expected):
    a = read_batch(root / expected["batch"])
    b = read_batch(root / "models/cheetah-vel/batches/task-2.safetensors")
    path = conformance_batch([a, b], tmp_path / "batch.safetensors")
    t = read_conformance(path)
    for field in BATCH_FIELDS:
        for prefix in ("inner", "outer"):
            got = t[f"{prefix}.{field}"]
            assert got.dtype == np.float32
            np.testing.assert_array_equal(got[0], a[field])
            np.testing.assert_array_equal(got[1], b[field])
    assert t["inner.mc_return"].shape == (2, 256)
    assert t["inner.obs"].shape == (2, 256, 20)


def test_bad_conformance_outputs_are_rejected(tmp_path, model):
    from safetensors.numpy import save_file

    save_file({"grad.x": np.zeros(1, dtype=np.float32)}, str(tmp_path / "none.safetensors"))
    with pytest.raises(ValueError, match="no adapted"):
        model.adapted_policies(tmp_path / "none.safetensors")
    c = model.info["config"]["net"]["latent_dim"]
    save_file({"adapted.policy.body.0.z": np.zeros((1, c), dtype=np.float32)},
              str(tmp_path / "part.safetensors"))
    with pytest.raises(ModelFileError, match=r"adapted\.policy\.body\.0\.w"):
        model.adapted_policies(tmp_path / "part.safetensors")
