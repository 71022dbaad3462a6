"""Reading a macaw model file and acting with its policy.

A model file (``models/<env>/model.safetensors``, written by ``native meta-train`` or
``native export``) is one safetensors file of little-endian f32 tensors, named by the
layout of ``core/src/layout.rs``, with JSON metadata under the ``__metadata__`` key
``macaw``:

* ``format`` = ``"macaw-model"``, ``format_version`` = 1, ``env_id``, ``obs_dim``,
  ``act_dim``, optional ``obs_mean`` / ``obs_std``, ``train_steps``, ``task_one_hot`` and
  the whole training ``config`` (``config.net``: ``hidden``, ``head_hidden``,
  ``advantage_head``, ``layer_kind``, ``latent_dim``, ...).
* Every layer ``i`` of a network ``<prefix>`` (``value``, ``policy.body``,
  ``policy.head``) is either a *weight-transform* layer, ``<prefix>.<i>.z`` ``[c]``,
  ``<prefix>.<i>.w`` ``[P, c]`` and ``<prefix>.<i>.b`` ``[P]`` with
  ``P = d_in * d_out + d_out``, or a *plain* layer, ``<prefix>.<i>.w`` ``[d_in, d_out]``
  and ``<prefix>.<i>.b`` ``[d_out]``; both have ``<prefix>.<i>.step`` (raw step sizes).
  For a weight-transform layer theta = W^wt z + b^wt; its first ``d_in * d_out`` entries,
  row-major, are W* (``d_in x d_out``), the rest b*; the layer computes y = x W* + b*.
* The policy body maps ``obs_dim -> hidden... -> act_dim`` with ReLU between layers; the
  action is the Gaussian mean tanh(body(x)), where x = (obs - obs_mean) / max(obs_std,
  1e-8) when the file has the normalisation and x = obs otherwise
  (``core/src/actor.rs``).

Everything here is numpy: W* and b* are materialised once, in float64 from the file's f32
values, and actions are returned as float32 like the native actor's.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np
from safetensors import safe_open

FORMAT = "macaw-model"
FORMAT_VERSION = 1
METADATA_KEY = "macaw"
WEIGHT_TRANSFORM = "weight_transform"
PLAIN = "plain"
# The native actor divides by max(std, STD_FLOOR).
STD_FLOOR = 1e-8

PathLike = str | os.PathLike


class ModelFileError(ValueError):
    """The file is not a macaw model this module can read (names the tensor or field)."""


def materialise_layer(
    kind: str,
    d_in: int,
    d_out: int,
    w: np.ndarray,
    b: np.ndarray,
    z: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """W* (``[d_in, d_out]``) and b* (``[d_out]``) of one layer, in float64.

    ``kind`` is ``"weight_transform"`` (``z`` ``[c]``, ``w`` = W^wt ``[P, c]``, ``b`` =
    b^wt ``[P]``; theta = W^wt z + b^wt, W* = theta[:d_in*d_out] row-major, b* = the rest)
    or ``"plain"`` (``w`` ``[d_in, d_out]``, ``b`` ``[d_out]``, returned as they are).
    """
    n_w = d_in * d_out
    if kind == WEIGHT_TRANSFORM:
        if z is None:
            raise ValueError("a weight-transform layer needs z")
        p = n_w + d_out
        w = np.asarray(w, dtype=np.float64)
        z = np.asarray(z, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64)
        if w.ndim != 2 or w.shape[0] != p or z.shape != (w.shape[1],) or b.shape != (p,):
            raise ValueError(
                f"weight-transform layer {d_in} -> {d_out}: W^wt {w.shape}, z {z.shape}, "
                f"b^wt {b.shape}; expected [{p}, c], [c], [{p}]"
            )
        theta = w @ z + b
        return theta[:n_w].reshape(d_in, d_out), theta[n_w:].copy()
    if kind == PLAIN:
        w = np.asarray(w, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64)
        if w.shape != (d_in, d_out) or b.shape != (d_out,):
            raise ValueError(
                f"plain layer {d_in} -> {d_out}: W {w.shape}, b {b.shape}; "
                f"expected [{d_in}, {d_out}], [{d_out}]"
            )
        return w.copy(), b.copy()
    raise ValueError(f"unknown layer kind {kind!r} (expected {WEIGHT_TRANSFORM!r} or {PLAIN!r})")


@dataclass
class Mlp:
    """Dense layers ``(W [d_in, d_out], b [d_out])``, ReLU between them, none after the last."""

    layers: list[tuple[np.ndarray, np.ndarray]]

    def __post_init__(self) -> None:
        if not self.layers:
            raise ValueError("an MLP needs at least one layer")
        for i, (w, b) in enumerate(self.layers):
            if w.ndim != 2 or b.shape != (w.shape[1],):
                raise ValueError(f"layer {i}: W {w.shape} and b {b.shape} do not fit")
            if i and w.shape[0] != self.layers[i - 1][0].shape[1]:
                raise ValueError(
                    f"layer {i} takes {w.shape[0]} inputs, the layer before gives "
                    f"{self.layers[i - 1][0].shape[1]}"
                )

    @property
    def d_in(self) -> int:
        return self.layers[0][0].shape[0]

    @property
    def d_out(self) -> int:
        return self.layers[-1][0].shape[1]

    def forward(self, x: np.ndarray) -> np.ndarray:
        """The output (before any tanh) for inputs ``[..., d_in]``, in float64."""
        h = np.asarray(x, dtype=np.float64)
        for i, (w, b) in enumerate(self.layers):
            h = h @ w + b
            if i + 1 < len(self.layers):
                h = np.maximum(h, 0.0)
        return h


@dataclass
class Policy:
    """A deterministic macaw policy: tanh(MLP(normalised obs)), the Gaussian mean."""

    body: Mlp
    obs_mean: np.ndarray | None = None
    obs_std: np.ndarray | None = None

    @property
    def obs_dim(self) -> int:
        return self.body.d_in

    @property
    def act_dim(self) -> int:
        return self.body.d_out

    def _inputs(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float64)
        if x.shape[-1:] != (self.obs_dim,):
            raise ValueError(
                f"observation of shape {x.shape}; the policy takes {self.obs_dim} values"
            )
        if not np.all(np.isfinite(x)):
            raise ValueError("observation contains NaN or infinite values")
        if self.obs_mean is not None and self.obs_std is not None:
            x = (x - self.obs_mean) / np.maximum(self.obs_std, STD_FLOOR)
        return x

    def mean(self, obs: np.ndarray) -> np.ndarray:
        """The pre-tanh output of the body for ``obs`` ``[obs_dim]`` or ``[N, obs_dim]``."""
        return self.body.forward(self._inputs(obs))

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The mean action tanh(body(x)) (float32), for one observation or a batch."""
        return np.tanh(self.mean(obs)).astype(np.float32)

    def without_trailing_inputs(self, n: int) -> "Policy":
        """The same policy for observations lacking the last ``n`` inputs, as if they were 0
        (the multi-task baseline's task one-hot at test time)."""
        if n <= 0:
            return self
        (w0, b0), rest = self.body.layers[0], self.body.layers[1:]
        if n >= w0.shape[0]:
            raise ValueError(f"cannot drop {n} of the policy's {w0.shape[0]} inputs")
        if self.obs_mean is not None:
            raise ValueError("dropping inputs of a policy with observation normalisation is not supported")
        return Policy(Mlp([(w0[:-n].copy(), b0), *rest]))


@dataclass(frozen=True)
class LayerSpec:
    """One layer of a network in the model file: its name prefix and sizes."""

    prefix: str
    d_in: int
    d_out: int

    @property
    def theta_len(self) -> int:
        return self.d_in * self.d_out + self.d_out


@dataclass
class MacawModel:
    """A loaded model file: metadata and every tensor (float32 numpy arrays, file shapes)."""

    info: dict
    tensors: dict[str, np.ndarray] = field(repr=False)
    path: str | None = None

    @property
    def obs_dim(self) -> int:
        return int(self.info["obs_dim"])

    @property
    def act_dim(self) -> int:
        return int(self.info["act_dim"])

    @property
    def env_id(self) -> str:
        return str(self.info["env_id"])

    @property
    def task_one_hot(self) -> int:
        return int(self.info.get("task_one_hot", 0))

    @property
    def layer_kind(self) -> str:
        return str(self.info["config"]["net"]["layer_kind"])

    @property
    def obs_mean(self) -> np.ndarray | None:
        m = self.info.get("obs_mean")
        return None if m is None else np.asarray(m, dtype=np.float64)

    @property
    def obs_std(self) -> np.ndarray | None:
        s = self.info.get("obs_std")
        return None if s is None else np.asarray(s, dtype=np.float64)

    def layers(self, network: str = "policy.body") -> list[LayerSpec]:
        """The layers of ``value``, ``policy.body`` or ``policy.head`` (as in core/src/layout.rs)."""
        net = self.info["config"]["net"]
        hidden = [int(h) for h in net["hidden"]]
        if network == "policy.body":
            widths = [self.obs_dim, *hidden, self.act_dim]
        elif network == "value":
            widths = [self.obs_dim, *hidden, 1]
        elif network == "policy.head":
            if not net.get("advantage_head", False):
                raise ValueError("this model has no advantage head")
            widths = [hidden[-1] + self.act_dim, *[int(h) for h in net["head_hidden"]], 1]
        else:
            raise ValueError(f"unknown network {network!r}")
        return [
            LayerSpec(f"{network}.{i}", d_in, d_out)
            for i, (d_in, d_out) in enumerate(zip(widths[:-1], widths[1:]))
        ]

    def expected_shapes(self, network: str) -> dict[str, tuple[int, ...]]:
        """File shape of every tensor of a network (step sizes included)."""
        c = int(self.info["config"]["net"]["latent_dim"])
        out: dict[str, tuple[int, ...]] = {}
        for l in self.layers(network):
            if self.layer_kind == WEIGHT_TRANSFORM:
                out[f"{l.prefix}.z"] = (c,)
                out[f"{l.prefix}.w"] = (l.theta_len, c)
                out[f"{l.prefix}.b"] = (l.theta_len,)
                out[f"{l.prefix}.step"] = (3,)
            else:
                out[f"{l.prefix}.w"] = (l.d_in, l.d_out)
                out[f"{l.prefix}.b"] = (l.d_out,)
                out[f"{l.prefix}.step"] = (2,)
        return out

    def mlp(
        self,
        network: str = "policy.body",
        get: Callable[[str], np.ndarray] | None = None,
    ) -> Mlp:
        """W* and b* of every layer of a network. ``get(name)`` supplies the raw tensors
        (default: the model's own meta-parameters; an adapted policy passes its own)."""
        get = get or self.tensors.__getitem__
        layers = []
        for l in self.layers(network):
            z = get(f"{l.prefix}.z") if self.layer_kind == WEIGHT_TRANSFORM else None
            layers.append(
                materialise_layer(
                    self.layer_kind, l.d_in, l.d_out, get(f"{l.prefix}.w"), get(f"{l.prefix}.b"), z
                )
            )
        return Mlp(layers)

    def policy_from(self, get: Callable[[str], np.ndarray]) -> Policy:
        """A policy from raw policy-body tensors (with the model's normalisation)."""
        return Policy(self.mlp("policy.body", get), self.obs_mean, self.obs_std)

    def meta_policy(self) -> Policy:
        """The unadapted (meta-learned) policy."""
        return self.policy_from(self.tensors.__getitem__)

    def value(self, obs: np.ndarray) -> np.ndarray:
        """The meta-learned value function V(obs) (``[...]``; no normalisation, as in training)."""
        return self.mlp("value").forward(obs)[..., 0]

    def adapted_policies(self, conformance_output: PathLike) -> list[Policy]:
        """The adapted policy of every task of a conformance output file
        (``native conformance --out``; see :mod:`macaw_model.conformance`)."""
        from .conformance import read_adapted

        adapted = read_adapted(conformance_output)
        tasks = {v.shape[0] for v in adapted.values()}
        if len(tasks) != 1:
            raise ModelFileError(f"adapted tensors disagree on the task count: {sorted(tasks)}")
        shapes = self.expected_shapes("policy.body")
        for name, shape in shapes.items():
            if name.endswith(".step"):
                continue
            t = adapted.get(name)
            if t is None:
                raise ModelFileError(f"conformance output has no tensor adapted.{name}")
            if t.shape[1:] != shape:
                raise ModelFileError(
                    f"adapted.{name} has shape {list(t.shape)}, expected [T, {', '.join(map(str, shape))}]"
                )
        return [
            self.policy_from(lambda name, k=k: adapted[name][k]) for k in range(tasks.pop())
        ]

    def adapted_policy(self, conformance_output: PathLike, task: int = 0) -> Policy:
        """The adapted policy of task row ``task`` of a conformance output file."""
        policies = self.adapted_policies(conformance_output)
        if not 0 <= task < len(policies):
            raise IndexError(f"the conformance output has {len(policies)} task(s), not row {task}")
        return policies[task]


def _check(info: Mapping, tensors: Mapping[str, np.ndarray], model: MacawModel) -> None:
    for key in ("env_id", "obs_dim", "act_dim", "config"):
        if key not in info:
            raise ModelFileError(f"metadata field {key} is missing")
    if model.obs_dim <= 0 or model.act_dim <= 0:
        raise ModelFileError("observation and action sizes must be positive")
    if model.layer_kind not in (WEIGHT_TRANSFORM, PLAIN):
        raise ModelFileError(f"unknown layer_kind {model.layer_kind!r}")
    mean, std = info.get("obs_mean"), info.get("obs_std")
    if (mean is None) != (std is None):
        raise ModelFileError("obs_mean and obs_std must be given together")
    for key, v in (("obs_mean", mean), ("obs_std", std)):
        if v is not None and (len(v) != model.obs_dim or not np.all(np.isfinite(v))):
            raise ModelFileError(f"{key} must hold {model.obs_dim} finite values")
    if std is not None and not np.all(np.asarray(std) > 0):
        raise ModelFileError("obs_std must be positive")
    networks = ["value", "policy.body"]
    if info["config"]["net"].get("advantage_head", False):
        networks.append("policy.head")
    expected: dict[str, tuple[int, ...]] = {}
    for n in networks:
        expected.update(model.expected_shapes(n))
    if info["config"]["net"].get("advantage_head", False):
        expected["adv_coef"] = (1,)
    for name in tensors:
        if name not in expected:
            raise ModelFileError(f"unexpected tensor {name} (does the configuration match the file?)")
    for name, shape in expected.items():
        t = tensors.get(name)
        if t is None:
            raise ModelFileError(f"tensor {name} is missing")
        if t.shape != shape:
            raise ModelFileError(f"tensor {name} has shape {list(t.shape)}, expected {list(shape)}")
        if t.dtype != np.float32:
            raise ModelFileError(f"tensor {name} is {t.dtype}, expected float32")
        if not np.all(np.isfinite(t)):
            raise ModelFileError(f"tensor {name} contains NaN or infinite values")


def load_model(path: PathLike) -> MacawModel:
    """Loads and checks a model file (format, version, every name and shape, finiteness)."""
    with safe_open(os.fspath(path), framework="numpy") as f:
        meta = f.metadata() or {}
        if METADATA_KEY not in meta:
            raise ModelFileError(
                f"no `{METADATA_KEY}` metadata: {os.fspath(path)} is not a macaw model"
            )
        tensors = {name: f.get_tensor(name) for name in f.keys()}
    try:
        info = json.loads(meta[METADATA_KEY])
    except json.JSONDecodeError as e:
        raise ModelFileError(f"metadata is not valid JSON: {e}") from e
    if info.get("format") != FORMAT or info.get("format_version") != FORMAT_VERSION:
        raise ModelFileError(
            f"unsupported format {info.get('format')!r} version {info.get('format_version')!r} "
            f"(this module reads {FORMAT} version {FORMAT_VERSION})"
        )
    model = MacawModel(info=info, tensors=tensors, path=os.fspath(path))
    _check(info, tensors, model)
    return model

