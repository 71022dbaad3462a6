"""Model files: loading and checks, W* and b* from the weight transform, acting."""

from __future__ import annotations

import json

import numpy as np
import pytest
from safetensors.numpy import save_file

from macaw_model import Mlp, ModelFileError, Policy, load_model, materialise_layer


def test_meta_actions_equal_the_native_fixture(model, expected):
    obs = np.asarray(expected["obs"], dtype=np.float32)
    want = np.asarray(expected["meta"], dtype=np.float32)
    assert obs.shape == (16, 20) and want.shape == (16, 6)
    got = model.meta_policy().act(obs)
    assert got.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    # One observation at a time gives the same actions as the batch.
    for x, a in zip(obs, got):
        np.testing.assert_array_equal(model.meta_policy().act(x), a)


def test_committed_model_metadata(model, expected):
    assert model.env_id == "cheetah-vel"
    assert (model.obs_dim, model.act_dim) == (20, 6)
    assert model.layer_kind == "weight_transform"
    assert model.info["train_steps"] == expected["trainSteps"]
    sizes = [(l.d_in, l.d_out) for l in model.layers("policy.body")]
    assert sizes == [(20, 100), (100, 100), (100, 100), (100, 6)]
    # Parameter counts of the facts file (policy incl. head, value), without step sizes.
    def count(prefixes):
        return sum(
            t.size for n, t in model.tensors.items()
            if n.startswith(prefixes) and not n.endswith(".step")
        )
    assert count(("policy.",)) == 2_663_263
    assert count(("value.",)) == 2_262_901


def test_weight_transform_layer_by_hand():
    rng = np.random.default_rng(0)
    d_in, d_out, c = 3, 2, 4
    p = d_in * d_out + d_out
    z, w, b = rng.normal(size=c), rng.normal(size=(p, c)), rng.normal(size=p)
    w_star, b_star = materialise_layer("weight_transform", d_in, d_out, w, b, z)
    theta = [sum(w[k, j] * z[j] for j in range(c)) + b[k] for k in range(p)]
    for i in range(d_in):
        for o in range(d_out):
            assert w_star[i, o] == pytest.approx(theta[i * d_out + o], abs=1e-12)
    assert b_star == pytest.approx(theta[d_in * d_out:], abs=1e-12)
    with pytest.raises(ValueError):
        materialise_layer("weight_transform", d_in, d_out, w[:-1], b, z)
    with pytest.raises(ValueError):
        materialise_layer("nonsense", d_in, d_out, w, b, z)


def test_policy_forward_relu_tanh_and_normalisation():
    # 2 -> 2 (ReLU) -> 1 (tanh), the native actor's unit test by hand.
    body = Mlp([(np.array([[1.0, -1.0], [0.5, 2.0]]), np.array([0.0, 0.1])),
                (np.array([[0.3], [-0.2]]), np.array([0.05]))])
    a = Policy(body).act(np.array([1.0, 0.5]))
    assert a[0] == pytest.approx(np.tanh(0.405), abs=1e-7)
    mean, std = np.array([0.5, -1.0]), np.array([2.0, 0.0])
    obs = np.array([[1.5, -1.0], [0.0, 2.0]])
    normalised = Policy(body, mean, std).act(obs)
    by_hand = Policy(body).act((obs - mean) / np.maximum(std, 1e-8))
    np.testing.assert_array_equal(normalised, by_hand)
    assert not np.array_equal(normalised, Policy(body).act(obs))
    with pytest.raises(ValueError, match="takes 2"):
        Policy(body).act(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        Policy(body).act(np.array([np.nan, 0.0]))


def test_without_trailing_inputs_acts_as_zero_inputs():
    rng = np.random.default_rng(1)
    body = Mlp([(rng.normal(size=(5, 4)), rng.normal(size=4)), (rng.normal(size=(4, 2)), rng.normal(size=2))])
    full, short = Policy(body), Policy(body).without_trailing_inputs(2)
    x = rng.normal(size=3)
    np.testing.assert_array_equal(short.act(x), full.act(np.concatenate([x, [0.0, 0.0]])))
    assert short.obs_dim == 3


def tiny_model(path, kind="weight_transform", obs_mean=None, obs_std=None, seed=0, drop=None, reshape=None):
    """A small model file in the native format (obs 3, hidden [4], act 2, head [3])."""
    rng = np.random.default_rng(seed)
    obs, act, hidden, head, c = 3, 2, [4], [3], 5
    info = {
        "format": "macaw-model", "format_version": 1, "env_id": "tiny", "obs_dim": obs,
        "act_dim": act, "train_steps": 7, "task_one_hot": 0,
        "config": {"net": {"hidden": hidden, "head_hidden": head, "advantage_head": True,
                           "layer_kind": kind, "latent_dim": c}},
    }
    if obs_mean is not None:
        info["obs_mean"], info["obs_std"] = obs_mean, obs_std
    tensors = {}
    nets = {"value": [obs, *hidden, 1], "policy.body": [obs, *hidden, act],
            "policy.head": [hidden[-1] + act, *head, 1]}
    for prefix, widths in nets.items():
        for i, (d_in, d_out) in enumerate(zip(widths[:-1], widths[1:])):
            name = f"{prefix}.{i}"
            p = d_in * d_out + d_out
            if kind == "weight_transform":
                tensors[f"{name}.z"] = rng.normal(size=c)
                tensors[f"{name}.w"] = rng.uniform(-0.5, 0.5, size=(p, c))
                tensors[f"{name}.b"] = rng.uniform(-0.5, 0.5, size=p)
                tensors[f"{name}.step"] = np.full(3, np.log(1e-3))
            else:
                tensors[f"{name}.w"] = rng.uniform(-0.5, 0.5, size=(d_in, d_out))
                tensors[f"{name}.b"] = rng.uniform(-0.5, 0.5, size=d_out)
                tensors[f"{name}.step"] = np.full(2, np.log(1e-3))
    tensors["adv_coef"] = np.array([np.log(0.01)])
    tensors = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in tensors.items()}
    if drop:
        del tensors[drop]
    if reshape:
        tensors[reshape] = tensors[reshape].reshape(-1)[:-1].copy()
    save_file(tensors, str(path), metadata={"macaw": json.dumps(info)})
    return tensors


def forward_by_hand(layers, x):
    """A loop-by-loop forward pass: layers of (W [d_in][d_out], b [d_out])."""
    h = list(map(float, x))
    for li, (w, b) in enumerate(layers):
        y = [float(b[o]) + sum(h[i] * float(w[i][o]) for i in range(len(h))) for o in range(len(b))]
        h = [max(v, 0.0) for v in y] if li + 1 < len(layers) else y
    return np.tanh(h)


@pytest.mark.parametrize("kind", ["weight_transform", "plain"])
def test_tiny_model_acts_like_a_hand_forward_pass(tmp_path, kind):
    t = tiny_model(tmp_path / "m.safetensors", kind)
    m = load_model(tmp_path / "m.safetensors")
    assert m.layer_kind == kind
    layers = []
    for i, (d_in, d_out) in enumerate([(3, 4), (4, 2)]):
        if kind == "plain":
            w, b = t[f"policy.body.{i}.w"].astype(float), t[f"policy.body.{i}.b"].astype(float)
        else:
            theta = t[f"policy.body.{i}.w"].astype(float) @ t[f"policy.body.{i}.z"].astype(float)
            theta += t[f"policy.body.{i}.b"].astype(float)
            w, b = theta[: d_in * d_out].reshape(d_in, d_out), theta[d_in * d_out:]
        layers.append((w, b))
    x = np.array([0.3, -1.2, 2.0])
    np.testing.assert_allclose(m.meta_policy().act(x), forward_by_hand(layers, x), atol=1e-6)
    v = m.value(np.zeros((5, 3)))
    assert v.shape == (5,)


def test_tiny_model_applies_its_normalisation(tmp_path):
    mean, std = [1.0, -2.0, 0.5], [2.0, 0.5, 4.0]
    tiny_model(tmp_path / "n.safetensors", obs_mean=mean, obs_std=std)
    tiny_model(tmp_path / "p.safetensors")
    normalised, plain = load_model(tmp_path / "n.safetensors"), load_model(tmp_path / "p.safetensors")
    x = np.array([3.0, -1.0, 2.5])
    np.testing.assert_allclose(
        normalised.meta_policy().act(x),
        plain.meta_policy().act((x - np.array(mean)) / np.array(std)),
        atol=1e-7,
    )


def test_bad_model_files_are_rejected_by_name(tmp_path):
    tiny_model(tmp_path / "a.safetensors", drop="policy.body.1.z")
    with pytest.raises(ModelFileError, match=r"policy\.body\.1\.z is missing"):
        load_model(tmp_path / "a.safetensors")
    tiny_model(tmp_path / "b.safetensors", reshape="policy.body.0.b")
    with pytest.raises(ModelFileError, match=r"policy\.body\.0\.b has shape"):
        load_model(tmp_path / "b.safetensors")
    save_file({"x": np.zeros(2, dtype=np.float32)}, str(tmp_path / "c.safetensors"))
    with pytest.raises(ModelFileError, match="not a macaw model"):
        load_model(tmp_path / "c.safetensors")
    save_file({"x": np.zeros(2, dtype=np.float32)}, str(tmp_path / "d.safetensors"),
              metadata={"macaw": json.dumps({"format": "macaw-model", "format_version": 2})})
    with pytest.raises(ModelFileError, match="version 2"):
        load_model(tmp_path / "d.safetensors")
    tiny_model(tmp_path / "e.safetensors", obs_mean=[0.0, 0.0, 0.0], obs_std=[1.0, 0.0, 1.0])
    with pytest.raises(ModelFileError, match="obs_std must be positive"):
        load_model(tmp_path / "e.safetensors")
    tiny_model(tmp_path / "f.safetensors", obs_mean=[0.0, 0.0], obs_std=[1.0, 1.0])
    with pytest.raises(ModelFileError, match="obs_mean must hold 3"):
        load_model(tmp_path / "f.safetensors")
