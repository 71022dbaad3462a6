"""MACAW (Mitchell et al., ICML 2021) in plain PyTorch: the meta-objective, its meta-gradient
(second or first order), adaptation and acting, written from the method's description
(`macaw-facts.md`, the paper's appendix) and the model file format of this project
(`docs/engine.md`). It is the PyTorch side of `cargo run --release -p macaw-core --example
bench` and the independent cross-check of `native conformance` (see tests/).

The implementation is deliberately the straightforward one a PyTorch user writes: every layer
is a weight-transform layer, theta = W^wt z + b^wt; the inner step differentiates the inner
loss with `torch.autograd.grad` with respect to the raw parameters (z, W^wt, b^wt) of every
layer (`create_graph=True` for the second-order meta-gradient) and materialises the adapted
W^wt; tasks run one after the other and the outer loss of all tasks is differentiated once.
Only the standard configuration's kinds are supported: weight-transform layers, the advantage
head, the advantage-weighted policy loss; the numbers (widths, latent size, step sizes, loss
constants, inner steps) are read from the configuration.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

BATCH_FIELDS = ("obs", "actions", "mc_return", "terminal_obs", "terminal_discount")


@dataclass
class Config:
    """The numbers of the standard configuration (`MacawConfig::default()` in core/src/config.rs)."""

    hidden: list = field(default_factory=lambda: [100, 100, 100])
    head_hidden: list = field(default_factory=lambda: [32])
    latent_dim: int = 100
    wt_init_range: float = 0.1
    z_init_scale: float = 1.0
    policy_std: float = 0.2
    awr_temperature: float = 1.0
    awr_max_weight: float = 20.0
    awr_std_eps: float = 1e-6
    adv_coef_init: float = 0.01
    target_tau: float = 0.1
    inner_steps: int = 1
    step_size_init: float = 1e-3
    value_step_size_init: float | None = None
    policy_step_size_init: float | None = None
    value_lr: float = 1e-5
    policy_lr: float = 1e-4
    adaptation_lr: float = 1e-3
    adam_betas: tuple = (0.9, 0.999)
    adam_eps: float = 1e-8
    second_order: bool = True

    @classmethod
    def from_model_json(cls, cfg: dict) -> "Config":
        """The configuration stored in a model file's `macaw` metadata (its `config` object)."""
        net, loss, inner, outer = (cfg.get(k, {}) for k in ("net", "loss", "inner", "outer"))
        if net.get("layer_kind", "weight_transform") != "weight_transform":
            raise NotImplementedError("only weight-transform layers are implemented here")
        if not net.get("advantage_head", True):
            raise NotImplementedError("only models with the advantage head are implemented here")
        if loss.get("policy_loss", "advantage_weighted") != "advantage_weighted":
            raise NotImplementedError("only the advantage-weighted policy loss is implemented here")
        c = cls()
        c.hidden = list(net.get("hidden", c.hidden))
        c.head_hidden = list(net.get("head_hidden", c.head_hidden))
        c.latent_dim = net.get("latent_dim", c.latent_dim)
        c.wt_init_range = net.get("wt_init_range", c.wt_init_range)
        c.z_init_scale = net.get("z_init_scale", c.z_init_scale)
        for k in ("policy_std", "awr_temperature", "awr_max_weight", "awr_std_eps",
                  "adv_coef_init", "target_tau"):
            setattr(c, k, loss.get(k, getattr(c, k)))
        c.inner_steps = inner.get("steps", c.inner_steps)
        c.step_size_init = inner.get("step_size_init", c.step_size_init)
        c.value_step_size_init = inner.get("value_step_size_init")
        c.policy_step_size_init = inner.get("policy_step_size_init")
        c.value_lr = outer.get("value_lr", c.value_lr)
        c.policy_lr = outer.get("policy_lr", c.policy_lr)
        c.adaptation_lr = outer.get("adaptation_lr", c.adaptation_lr)
        adam = outer.get("adam", {})
        c.adam_betas = (adam.get("beta1", 0.9), adam.get("beta2", 0.999))
        c.adam_eps = adam.get("eps", 1e-8)
        c.second_order = outer.get("meta_gradient", "second_order") == "second_order"
        return c


@dataclass
class Layer:
    name: str  # e.g. "value.0"
    d_in: int
    d_out: int

    @property
    def theta_len(self) -> int:
        return self.d_in * self.d_out + self.d_out


def mlp_layers(prefix: str, widths: list) -> list:
    return [Layer(f"{prefix}.{i}", a, b) for i, (a, b) in enumerate(zip(widths[:-1], widths[1:]))]


@dataclass
class Layout:
    obs_dim: int
    act_dim: int
    value: list
    body: list
    head: list

    @classmethod
    def new(cls, cfg: Config, obs_dim: int, act_dim: int) -> "Layout":
        return cls(
            obs_dim,
            act_dim,
            mlp_layers("value", [obs_dim, *cfg.hidden, 1]),
            mlp_layers("policy.body", [obs_dim, *cfg.hidden, act_dim]),
            mlp_layers("policy.head", [cfg.hidden[-1] + act_dim, *cfg.head_hidden, 1]),
        )

    def tensor_names(self) -> list:
        names = []
        for layer in self.value + self.body + self.head:
            names += [f"{layer.name}.{r}" for r in ("z", "w", "b", "step")]
        return names + ["adv_coef"]

    def group(self, name: str) -> str:
        if name.endswith(".step") or name == "adv_coef":
            return "adaptation"
        return "value" if name.startswith("value.") else "policy"


def init_params(layout: Layout, cfg: Config, dtype=torch.float32, seed: int = 0) -> dict:
    """Fresh meta-parameters with the method's initialisation (z ~ N(0, (scale/d_out)^2),
    W^wt and b^wt ~ U(-r, r), raw step sizes ln(init), c = ln(adv_coef_init))."""
    g = torch.Generator().manual_seed(seed)
    c, r = cfg.latent_dim, cfg.wt_init_range
    v_init = cfg.value_step_size_init or cfg.step_size_init
    p_init = cfg.policy_step_size_init or cfg.step_size_init
    params = {}
    for layers, step_init in ((layout.value, v_init), (layout.body, p_init), (layout.head, p_init)):
        for layer in layers:
            p = layer.theta_len
            params[f"{layer.name}.z"] = torch.randn(c, generator=g, dtype=dtype) * (cfg.z_init_scale / layer.d_out)
            params[f"{layer.name}.w"] = (torch.rand(p, c, generator=g, dtype=dtype) * 2 - 1) * r
            params[f"{layer.name}.b"] = (torch.rand(p, generator=g, dtype=dtype) * 2 - 1) * r
            params[f"{layer.name}.step"] = torch.full((3,), math.log(step_init), dtype=dtype)
    params["adv_coef"] = torch.full((1,), math.log(cfg.adv_coef_init), dtype=dtype)
    return params


# ---------------------------------------------------------------------------------------------
# Files (safetensors, read and written with the standard library so that no extra package is
# needed to load the project's model and batch files).

_DTYPES = {"F32": (torch.float32, 4), "F64": (torch.float64, 8)}


def read_safetensors(path: str) -> tuple:
    """(tensors by name, metadata dict) of a safetensors file with F32 or F64 tensors."""
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    meta = header.pop("__metadata__", {}) or {}
    base = 8 + n
    out = {}
    for name, h in header.items():
        dtype, _ = _DTYPES[h["dtype"]]
        lo, hi = h["data_offsets"]
        buf = bytearray(data[base + lo : base + hi])
        t = torch.frombuffer(buf, dtype=dtype) if hi > lo else torch.empty(0, dtype=dtype)
        out[name] = t.reshape(h["shape"]).clone()
    return out, meta


def write_safetensors(path: str, tensors: dict, metadata: dict | None = None) -> None:
    """Writes F32 tensors (converted) as a safetensors file."""
    header, blobs, off = {}, [], 0
    for name in sorted(tensors):
        t = tensors[name].detach().to(torch.float32).contiguous()
        b = t.numpy().tobytes()
        header[name] = {"dtype": "F32", "shape": list(t.shape), "data_offsets": [off, off + len(b)]}
        blobs.append(b)
        off += len(b)
    if metadata:
        header["__metadata__"] = metadata
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)) + h + b"".join(blobs))


def load_model(path: str, dtype=torch.float64) -> tuple:
    """(layout, config, params) of a MACAW model file."""
    tensors, meta = read_safetensors(path)
    info = json.loads(meta["macaw"])
    if info.get("obs_mean") is not None:
        # Normalisation happens outside the networks (on observations fed in); a conformance
        # batch is already in network coordinates, so nothing to do here.
        pass
    cfg = Config.from_model_json(info["config"])
    layout = Layout.new(cfg, info["obs_dim"], info["act_dim"])
    missing = set(layout.tensor_names()) ^ set(tensors)
    if missing:
        raise ValueError(f"model file and layout disagree on tensors: {sorted(missing)[:5]}")
    params = {k: tensors[k].to(dtype) for k in layout.tensor_names()}
    return layout, cfg, params


# ---------------------------------------------------------------------------------------------
# softplus of the learned step sizes and of c. `exact` is torch's (accurate in any precision).
# `f32_log_exp` reproduces, for a cross-check, the values of ln(1 + e^x) evaluated in float32
# (what the Rust engine's step sizes are): at x = ln(1e-3), 1 + e^x rounds to float32 so that
# the result is 9.99547e-4 instead of 9.99500e-4, 4.7e-5 too large. Its derivative is exact.

_SOFTPLUS_MODE = "exact"


def set_softplus(mode: str) -> None:
    """Selects how the step sizes and c are computed: "exact" or "f32_log_exp"."""
    global _SOFTPLUS_MODE
    if mode not in ("exact", "f32_log_exp"):
        raise ValueError(mode)
    _SOFTPLUS_MODE = mode


def softplus(x: torch.Tensor) -> torch.Tensor:
    exact = F.softplus(x)
    if _SOFTPLUS_MODE == "exact":
        return exact
    x32 = x.detach().to(torch.float32)
    naive = torch.log(1.0 + torch.exp(x32)).to(x.dtype)
    return exact + (naive - exact).detach()


# ---------------------------------------------------------------------------------------------
# Networks. A layer's raw parameters are a dict {z, w, b}; its effective parameters
# theta = w z + b hold W* (d_in x d_out, row-major) then b*.


def theta_of(raw: dict) -> torch.Tensor:
    return torch.mv(raw["w"], raw["z"]) + raw["b"]


def split(theta: torch.Tensor, layer: Layer) -> tuple:
    nw = layer.d_in * layer.d_out
    return theta[:nw].view(layer.d_in, layer.d_out), theta[nw:]


def forward(layers: list, thetas: list, x: torch.Tensor) -> tuple:
    """Output (no activation) and every layer's pre-activation; ReLU between layers."""
    pres = []
    h = x
    for i, (layer, theta) in enumerate(zip(layers, thetas)):
        w, b = split(theta, layer)
        pre = torch.addmm(b, h, w)
        pres.append(pre)
        h = torch.relu(pre) if i + 1 < len(layers) else pre
    return h, pres


def raw_of(params: dict, layers: list) -> list:
    return [{r: params[f"{l.name}.{r}"] for r in ("z", "w", "b")} for l in layers]


def sgd_step(params: dict, layers: list, raws: list, loss: torch.Tensor, create_graph: bool) -> list:
    """One SGD step of the raw parameters with the learned step sizes softplus(step) (z, W, b).
    Without `create_graph` the inner gradients are constants (first order)."""
    flat = [r[k] for r in raws for k in ("z", "w", "b")]
    # retain_graph: the meta-parameters' thetas are computed once and shared by all tasks.
    grads = torch.autograd.grad(loss, flat, create_graph=create_graph, retain_graph=True)
    out = []
    for i, (layer, raw) in enumerate(zip(layers, raws)):
        a = softplus(params[f"{layer.name}.step"])
        gz, gw, gb = grads[3 * i : 3 * i + 3]
        out.append({"z": raw["z"] - a[0] * gz, "w": raw["w"] - a[1] * gw, "b": raw["b"] - a[2] * gb})
    return out


def mse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return ((pred - target) ** 2).mean()


def awr_weights(adv: torch.Tensor, cfg: Config) -> torch.Tensor:
    """exp(min((A - mean A) / (std A + eps) / T, ln max_weight)), unbiased std; no gradient."""
    adv = adv.detach()
    n = adv.shape[0]
    centred = adv - adv.mean()
    std = ((centred**2).sum() / (max(n, 2) - 1)).sqrt() + cfg.awr_std_eps
    return torch.exp(torch.clamp(centred / std / cfg.awr_temperature, max=math.log(cfg.awr_max_weight)))


def awr_loss(mean: torch.Tensor, act: torch.Tensor, weights: torch.Tensor, cfg: Config) -> torch.Tensor:
    """Mean over the batch of -w * sum_dims log N(a | mean, std^2)."""
    k = act.shape[-1]
    var = cfg.policy_std**2
    log_prob = -((act - mean) ** 2).sum(-1, keepdim=True) / (2 * var) - k * (
        math.log(cfg.policy_std) + 0.5 * math.log(2 * math.pi)
    )
    return (-(weights * log_prob)).mean()


def value_of(layout: Layout, thetas: list, obs: torch.Tensor) -> torch.Tensor:
    return forward(layout.value, thetas, obs)[0]


def mix(a: list, b: list, tau: float) -> list:
    """Soft update (1 - tau) a + tau b of raw parameters, without gradient."""
    return [{k: ((1 - tau) * x[k] + tau * y[k]).detach() for k in x} for x, y in zip(a, b)]


def task(batch: dict, t: int) -> dict:
    """Task t of a batch dict with `[T, N, ...]` tensors, with `[N, 1]` returns/discounts."""
    out = {}
    for k in BATCH_FIELDS:
        x = batch[k][t]
        out[k] = x.reshape(-1, 1) if k in ("mc_return", "terminal_discount") else x
    return out


def advantages(layout: Layout, v_thetas: list, b: dict) -> torch.Tensor:
    with torch.no_grad():
        th = [t.detach() for t in v_thetas]
        return b["mc_return"] + b["terminal_discount"] * value_of(layout, th, b["terminal_obs"]) - value_of(
            layout, th, b["obs"]
        )


def policy_inner_loss(layout, cfg, params, body_th, head_th, adv, b) -> torch.Tensor:
    """AWR + softplus(c) * mean (head(s, a) - A)^2 of a policy given effective parameters."""
    out, pres = forward(layout.body, body_th, b["obs"])
    mean = torch.tanh(out)
    loss = awr_loss(mean, b["actions"], awr_weights(adv, cfg), cfg)
    head_in = torch.relu(torch.cat([pres[len(layout.body) - 2], b["actions"]], dim=-1))
    h, _ = forward(layout.head, head_th, head_in)
    return loss + softplus(params["adv_coef"])[0] * mse(h, adv)


def adapt_task(layout, cfg, params, inner: dict, create_graph: bool, adapt_head: bool,
               theta0: dict | None = None) -> dict:
    """Inner loop of one task: value steps on the MC loss, then policy steps with advantages
    from the adapted value function. Returns the adapted raw parameters and the losses."""
    v_raw0, b_raw0, h_raw0 = (raw_of(params, l) for l in (layout.value, layout.body, layout.head))
    th0 = theta0 or {}
    v_raw = v_raw0
    value_losses = []
    for k in range(cfg.inner_steps):
        v_th = th0["value"] if (k == 0 and "value" in th0) else [theta_of(r) for r in v_raw]
        loss = mse(value_of(layout, v_th, inner["obs"]), inner["mc_return"])
        value_losses.append(loss.detach())
        v_raw = sgd_step(params, layout.value, v_raw, loss, create_graph)
    v_th1 = [theta_of(r) for r in v_raw]
    adv = advantages(layout, v_th1, inner)
    p_raw, h_raw = b_raw0, h_raw0
    policy_losses = []
    for k in range(cfg.inner_steps):
        last = k + 1 == cfg.inner_steps
        if k == 0 and "body" in th0:
            body_th, head_th = th0["body"], th0["head"]
        else:
            body_th, head_th = [theta_of(r) for r in p_raw], [theta_of(r) for r in h_raw]
        loss = policy_inner_loss(layout, cfg, params, body_th, head_th, adv, inner)
        policy_losses.append(loss.detach())
        if last and not adapt_head:
            p_raw = sgd_step(params, layout.body, p_raw, loss, create_graph)
        else:
            both = sgd_step(params, layout.body + layout.head, p_raw + h_raw, loss, create_graph)
            p_raw, h_raw = both[: len(layout.body)], both[len(layout.body) :]
    return {
        "value": v_raw,
        "value_thetas": v_th1,
        "body": p_raw,
        "head": h_raw if adapt_head else None,
        "value_losses": value_losses,
        "policy_losses": policy_losses,
    }


def meta_objective(layout: Layout, cfg: Config, params: dict, inner: dict, outer: dict,
                   second_order: bool | None = None) -> tuple:
    """(objective, per-task terms) of a task minibatch: per task, adaptation, then the outer
    value loss against the bootstrapped target of the soft-updated target network and the outer
    AWR loss of the adapted policy; the sum of the outer losses divided by the task count."""
    so = cfg.second_order if second_order is None else second_order
    tasks = inner["obs"].shape[0]
    v_raw0 = raw_of(params, layout.value)
    theta0 = {
        "value": [theta_of(r) for r in v_raw0],
        "body": [theta_of(r) for r in raw_of(params, layout.body)],
        "head": [theta_of(r) for r in raw_of(params, layout.head)],
    }
    total = 0.0
    terms = {k: [] for k in ("value_inner", "policy_inner", "value_outer", "policy_outer")}
    for t in range(tasks):
        bi, bo = task(inner, t), task(outer, t)
        a = adapt_task(layout, cfg, params, bi, so, adapt_head=False, theta0=theta0)
        v_th1 = a["value_thetas"]
        with torch.no_grad():
            target = [theta_of(r) for r in mix(v_raw0, a["value"], cfg.target_tau)]
            y = bo["mc_return"] + bo["terminal_discount"] * value_of(layout, target, bo["terminal_obs"])
        value_outer = mse(value_of(layout, v_th1, bo["obs"]), y)
        adv_o = advantages(layout, v_th1, bo)
        out, _ = forward(layout.body, [theta_of(r) for r in a["body"]], bo["obs"])
        policy_outer = awr_loss(torch.tanh(out), bo["actions"], awr_weights(adv_o, cfg), cfg)
        total = total + value_outer + policy_outer
        terms["value_inner"].append(a["value_losses"][0])
        terms["policy_inner"].append(a["policy_losses"][0])
        terms["value_outer"].append(value_outer.detach())
        terms["policy_outer"].append(policy_outer.detach())
    return total / tasks, {k: torch.stack(v) for k, v in terms.items()}


def meta_gradient(layout, cfg, params, inner, outer, second_order=None) -> tuple:
    """(objective, terms, gradient of every tensor by name)."""
    leaves = {k: v.detach().clone().requires_grad_(True) for k, v in params.items()}
    total, terms = meta_objective(layout, cfg, leaves, inner, outer, second_order)
    names = list(leaves)
    grads = torch.autograd.grad(total, [leaves[k] for k in names], allow_unused=True)
    return total.detach(), terms, {
        k: (g if g is not None else torch.zeros_like(leaves[k])) for k, g in zip(names, grads)
    }


class MetaLearner:
    """Meta-parameters and Adam (learning rates per group), one meta-step per `step` call."""

    def __init__(self, layout: Layout, cfg: Config, params: dict):
        self.layout, self.cfg = layout, cfg
        self.params = {k: v.detach().clone().requires_grad_(True) for k, v in params.items()}
        groups = {"value": [], "policy": [], "adaptation": []}
        for k, v in self.params.items():
            groups[layout.group(k)].append(v)
        lrs = {"value": cfg.value_lr, "policy": cfg.policy_lr, "adaptation": cfg.adaptation_lr}
        self.opt = torch.optim.Adam(
            [{"params": groups[g], "lr": lrs[g]} for g in groups], betas=cfg.adam_betas, eps=cfg.adam_eps
        )

    def step(self, inner: dict, outer: dict, second_order: bool) -> float:
        self.opt.zero_grad(set_to_none=True)
        total, _ = meta_objective(self.layout, self.cfg, self.params, inner, outer, second_order)
        total.backward()
        self.opt.step()
        return float(total.detach())


class Adapter:
    """Adaptation for acting: one value and one policy step (per configuration) on a batch,
    then the adapted actor's W*, b* materialised. The inner gradient is taken with respect to
    the raw parameters, so theta = W^wt z + b^wt is computed inside the graph each time."""

    def __init__(self, layout: Layout, cfg: Config, params: dict):
        self.layout, self.cfg = layout, cfg
        self.params = {k: v.detach().clone().requires_grad_(True) for k, v in params.items()}

    def adapt(self, batch: dict) -> "Actor":
        a = adapt_task(self.layout, self.cfg, self.params, batch, create_graph=False, adapt_head=False)
        with torch.no_grad():
            return Actor([split(theta_of(r), l) for r, l in zip(a["body"], self.layout.body)])


class Actor:
    """The adapted policy with materialised W*, b*: mean action tanh(body(obs)), clipped."""

    def __init__(self, wb: list):
        self.wb = [(w.detach().contiguous(), b.detach().contiguous()) for w, b in wb]

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode():
            h = obs.reshape(1, -1)
            n = len(self.wb)
            for i, (w, b) in enumerate(self.wb):
                h = torch.addmm(b, h, w)
                if i + 1 < n:
                    h = torch.relu(h)
            return torch.clamp(torch.tanh(h), -1.0, 1.0)[0]
