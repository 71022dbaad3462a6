"""PyTorch TD3 and SAC updates at the collectors' sizes, timed for `native bench-agents --torch`.

Written from the algorithms as native/src/rl/td3.rs and sac.rs describe them (2 x 256 ReLU
MLPs, Adam 3e-4, twin critics, batch 256; TD3's actor every 2nd update; SAC with automatic
entropy tuning), in the usual PyTorch style: autograd, torch.optim.Adam, no torch.compile.
Prints one JSON object: {"threads": T, "rows": [{"algo", "ms_per_update", "updates_per_s"}]}
with the best of `--rounds` rounds of `--updates` updates on random minibatches.
"""

import argparse
import json
import math
import time

import torch
from torch import nn


def mlp(d_in, d_out, hidden=(256, 256)):
    layers, w = [], d_in
    for h in hidden:
        layers += [nn.Linear(w, h), nn.ReLU()]
        w = h
    layers.append(nn.Linear(w, d_out))
    return nn.Sequential(*layers)


class Twin(nn.Module):
    def __init__(self, obs, act):
        super().__init__()
        self.q1, self.q2 = mlp(obs + act, 1), mlp(obs + act, 1)

    def forward(self, o, a):
        x = torch.cat([o, a], 1)
        return self.q1(x), self.q2(x)


def polyak(target, source, tau):
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters()):
            t.mul_(1 - tau).add_(s, alpha=tau)


class Td3:
    def __init__(self, obs, act):
        self.actor, self.critics = mlp(obs, act), Twin(obs, act)
        self.t_actor, self.t_critics = mlp(obs, act), Twin(obs, act)
        self.t_actor.load_state_dict(self.actor.state_dict())
        self.t_critics.load_state_dict(self.critics.state_dict())
        self.a_opt = torch.optim.Adam(self.actor.parameters(), lr=3e-4)
        self.c_opt = torch.optim.Adam(self.critics.parameters(), lr=3e-4)
        self.n = 0

    def update(self, o, a, r, o2, d):
        with torch.no_grad():
            noise = (torch.randn_like(a) * 0.2).clamp(-0.5, 0.5)
            a2 = (torch.tanh(self.t_actor(o2)) + noise).clamp(-1, 1)
            y = r + 0.99 * (1 - d) * torch.min(*self.t_critics(o2, a2))
        q1, q2 = self.critics(o, a)
        loss = ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()
        self.c_opt.zero_grad()
        loss.backward()
        self.c_opt.step()
        self.n += 1
        if self.n % 2 == 0:
            x = torch.cat([o, torch.tanh(self.actor(o))], 1)
            a_loss = -self.critics.q1(x).mean()
            self.a_opt.zero_grad()
            a_loss.backward()
            self.a_opt.step()
            polyak(self.t_actor, self.actor, 0.005)
            polyak(self.t_critics, self.critics, 0.005)


class Sac:
    def __init__(self, obs, act):
        self.act = act
        self.actor, self.critics, self.target = mlp(obs, 2 * act), Twin(obs, act), Twin(obs, act)
        self.target.load_state_dict(self.critics.state_dict())
        self.log_alpha = torch.zeros(1, requires_grad=True)
        self.a_opt = torch.optim.Adam(self.actor.parameters(), lr=3e-4)
        self.c_opt = torch.optim.Adam(self.critics.parameters(), lr=3e-4)
        self.al_opt = torch.optim.Adam([self.log_alpha], lr=3e-4)

    def sample(self, o):
        mean, log_std = self.actor(o).chunk(2, 1)
        log_std = log_std.clamp(-20, 2)
        eps = torch.randn_like(mean)
        u = mean + log_std.exp() * eps
        logp = (-0.5 * eps**2 - log_std - 0.5 * math.log(2 * math.pi)).sum(1, keepdim=True)
        logp = logp - (2 * (math.log(2) - u - nn.functional.softplus(-2 * u))).sum(1, keepdim=True)
        return torch.tanh(u), logp

    def update(self, o, a, r, o2, d):
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            a2, logp2 = self.sample(o2)
            y = r + 0.99 * (1 - d) * (torch.min(*self.target(o2, a2)) - alpha * logp2)
        q1, q2 = self.critics(o, a)
        loss = ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()
        self.c_opt.zero_grad()
        loss.backward()
        self.c_opt.step()
        a_new, logp = self.sample(o)
        a_loss = (alpha * logp - torch.min(*self.critics(o, a_new))).mean()
        self.a_opt.zero_grad()
        a_loss.backward()
        self.a_opt.step()
        al_loss = -(self.log_alpha * (logp.detach() + (-self.act))).mean()
        self.al_opt.zero_grad()
        al_loss.backward()
        self.al_opt.step()
        polyak(self.target, self.critics, 0.005)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--obs", type=int, default=21)
    p.add_argument("--act", type=int, default=6)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--updates", type=int, default=200)
    p.add_argument("--rounds", type=int, default=1)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(a.threads)
    n = a.batch
    batches = [
        (torch.rand(n, a.obs) * 2 - 1, torch.rand(n, a.act) * 2 - 1, torch.rand(n, 1) * 2 - 1,
         torch.rand(n, a.obs) * 2 - 1, torch.zeros(n, 1))
        for _ in range(8)
    ]
    rows = []
    for name, cls in [("td3", Td3), ("sac", Sac)]:
        agent = cls(a.obs, a.act)
        for b in batches[:4]:
            agent.update(*b)
        best = math.inf
        for _ in range(a.rounds):
            t = time.perf_counter()
            for i in range(a.updates):
                agent.update(*batches[i % len(batches)])
            best = min(best, (time.perf_counter() - t) / a.updates)
        rows.append({"algo": name, "ms_per_update": best * 1e3, "updates_per_s": 1 / best})
    print(json.dumps({"threads": a.threads, "torch": torch.__version__, "rows": rows}))


if __name__ == "__main__":
    main()
