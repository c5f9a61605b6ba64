#!/usr/bin/env python3
"""PyTorch reference of every offdyn trainer's update, for the trainer benchmark.

`agents/examples/trainer_speed.rs` runs this script in the same run as its own updates, in
alternating rounds, and prints the ratios (docs/performance.md, "Training: ours against
PyTorch"). Each update below is the one the Rust code performs, with the same layer sizes,
activations, losses, optimizer and number of sampled actions; the Rust file each follows is
named in its docstring. Hopper sizes (obs 11, act 3) throughout.

- `denoiser-<preset>-b<B>`: the conditional U-Net's training step (Eq. 10, x0 prediction,
  action weight 10, first state inpainted), `models/src/train/denoiser.rs` through
  `models/src/parallel.rs`; Adam (lr 2e-4) with gradient clipping at norm 1.
- `classifier`, `inverse`: Algorithm 1's context models (`models/src/train/context.rs`): MLPs
  with the preset's hidden sizes (32, 32) and Mish, batch 256, Adam lr 1e-3 with clipping at
  norm 1; binary cross-entropy on logits (Eq. 6) and mean-squared error (Eq. 7).
- `sac`: `agents/src/sac.rs` (2 x 256 ReLU, batch 256, tanh-Gaussian actor, twin critics,
  automatic temperature, Polyak targets).
- `cql`: `agents/src/cql.rs` (3 x 256, batch 256, 10 actions of each of the three proposals,
  CQL(H) importance-sampled log-sum-exp, alpha 10, no entropy backup).
- `bcq`: `agents/src/bcq.rs` (batch 100, VAE 750-750 with latent 2 x act, actor and critics
  400-300, 10 target candidates per next state).
- `value-<preset>`: the value-guided Diffuser's value model (`planner/src/value.rs`,
  `models/src/diffuser.rs`): the U-Net's down half, one mid block and a 64-wide head, batch 32,
  Adam lr 2e-4 with clipping at norm 1.

Where the reference differs from ours (none of it changes the amount of arithmetic by more than
a few percent):
- burn clips gradients per parameter tensor (`GradientClippingConfig::Norm`); here each
  parameter's gradient is clipped to norm 1 on its own, by hand, to match.
- BCQ's actor step evaluates only Q1 (BCQ's own code); ours has evaluated both critics' forward
  passes there and used Q1.
- Adam's epsilon is 1e-8 for the agents (as ours) and PyTorch's default elsewhere; burn's
  default is 1e-5. Only the value differs, not the work.
- Random draws come from torch's generator, not ChaCha; inputs are random, not data.

Usage: python scripts/perf/reference_trainers.py [--threads 1] [--iters 8] [--budget 6]
       [--only cql,bcq]
Prints one JSON object on stdout: per trainer, the median, min and count of timed updates (ms).
"""

import argparse
import json
import math
import os
import statistics
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from reference import (  # noqa: E402
    ACT, N_CONTEXTS, OBS, PRESETS, ResidualBlock, TemporalUnet, cosine_alphas_cumprod,
    peak_sgemm, sinusoidal,
)

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
HALF_LN_2PI = 0.5 * math.log(2 * math.pi)


def mlp(sizes, act=nn.ReLU):
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        if i > 0:
            layers.append(act())
        layers.append(nn.Linear(a, b))
    return nn.Sequential(*layers)


def clip_per_param(params, max_norm=1.0):
    """burn's `GradientClipping::Norm`: each parameter's gradient clipped on its own."""
    for p in params:
        if p.grad is not None:
            torch.nn.utils.clip_grad_norm_([p], max_norm)


def adam_step(opt, loss, clip=False):
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if clip:
        clip_per_param([p for g in opt.param_groups for p in g["params"]])
    opt.step()


def soft_update(target, online, tau):
    with torch.no_grad():
        for t, o in zip(target.parameters(), online.parameters()):
            t.mul_(1 - tau).add_(o, alpha=tau)


# ---------------------------------------------------------------- SAC / CQL (agents/src/soft.rs)

class Actor(nn.Module):
    def __init__(self, o, a, hidden):
        super().__init__()
        self.a = a
        self.net = mlp([o] + hidden + [2 * a])

    def sample(self, obs, noise):
        out = self.net(obs)
        mean, log_std = out[:, :self.a], out[:, self.a:].clamp(LOG_STD_MIN, LOG_STD_MAX)
        u = mean + log_std.exp() * noise
        gauss = -0.5 * noise.square() - log_std - HALF_LN_2PI
        log_det = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
        return u.tanh(), (gauss - log_det).sum(1, keepdim=True)


class Twin(nn.Module):
    def __init__(self, o, a, hidden):
        super().__init__()
        self.q1 = mlp([o + a] + hidden + [1])
        self.q2 = mlp([o + a] + hidden + [1])

    def forward(self, obs, act):
        x = torch.cat([obs, act], 1)
        return self.q1(x), self.q2(x)


class Soft:
    """The shared actor-critic learner: actor, twin critics, their targets, the temperature."""

    def __init__(self, hidden, actor_hidden=None):
        self.actor = Actor(OBS, ACT, actor_hidden or hidden)
        self.critic = Twin(OBS, ACT, hidden)
        self.target = Twin(OBS, ACT, hidden)
        self.target.load_state_dict(self.critic.state_dict())
        for p in self.target.parameters():
            p.requires_grad_(False)
        self.log_alpha = torch.zeros(1, requires_grad=True)
        self.target_entropy = -float(ACT)

    def actor_and_temperature(self, opt_actor, opt_alpha, obs):
        alpha = self.log_alpha.exp().detach()
        act, logp = self.actor.sample(obs, torch.randn(obs.shape[0], ACT))
        q1, q2 = self.critic(obs, act)
        loss = (alpha * logp - torch.min(q1, q2)).mean()
        adam_step(opt_actor, loss)
        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        adam_step(opt_alpha, alpha_loss)


def batch(n):
    return (torch.rand(n, OBS) * 2 - 1, torch.rand(n, ACT) * 2 - 1, torch.rand(n, 1) * 2 - 1,
            torch.rand(n, OBS) * 2 - 1, torch.zeros(n, 1))


def make_sac():
    s = Soft([256, 256])
    oa = torch.optim.Adam(s.actor.parameters(), lr=3e-4, eps=1e-8)
    oc = torch.optim.Adam(s.critic.parameters(), lr=3e-4, eps=1e-8)
    ot = torch.optim.Adam([s.log_alpha], lr=3e-4, eps=1e-8)
    gamma, tau, n = 0.99, 0.005, 256

    def step():
        obs, act, rew, nxt, done = batch(n)
        alpha = s.log_alpha.exp().detach()
        with torch.no_grad():
            na, nlp = s.actor.sample(nxt, torch.randn(n, ACT))
            t1, t2 = s.target(nxt, na)
            y = rew + gamma * (1 - done) * (torch.min(t1, t2) - alpha * nlp)
        q1, q2 = s.critic(obs, act)
        adam_step(oc, 0.5 * (F.mse_loss(q1, y) + F.mse_loss(q2, y)))
        s.actor_and_temperature(oa, ot, obs)
        soft_update(s.target, s.critic, tau)
    return step


def make_cql():
    s = Soft([256, 256, 256])
    oa = torch.optim.Adam(s.actor.parameters(), lr=1e-4, eps=1e-8)
    oc = torch.optim.Adam(s.critic.parameters(), lr=3e-4, eps=1e-8)
    ot = torch.optim.Adam([s.log_alpha], lr=1e-4, eps=1e-8)
    gamma, tau, n, k, cql_alpha, temp = 0.99, 0.005, 256, 10, 10.0, 1.0
    m = 3 * k
    uniform_lp = -ACT * math.log(2.0)

    def penalty(q_ood, q_data):
        return (temp * torch.logsumexp(q_ood / temp, dim=1, keepdim=True) - q_data).mean()

    def step():
        obs, act, rew, nxt, done = batch(n)
        s.actor_and_temperature(oa, ot, obs)
        with torch.no_grad():
            na, _ = s.actor.sample(nxt, torch.randn(n, ACT))
            t1, t2 = s.target(nxt, na)
            y = rew + gamma * (1 - done) * torch.min(t1, t2)
            obs_k = obs.repeat_interleave(k, 0)
            nxt_k = nxt.repeat_interleave(k, 0)
            ca, clp = s.actor.sample(obs_k, torch.randn(n * k, ACT))
            xa, xlp = s.actor.sample(nxt_k, torch.randn(n * k, ACT))
            ua = torch.rand(n, k, ACT) * 2 - 1
            p_act = torch.cat([ua, ca.view(n, k, ACT), xa.view(n, k, ACT)], 1).view(n * m, ACT)
            lp = torch.cat([torch.full((n, k), uniform_lp), clp.view(n, k), xlp.view(n, k)], 1)
            p_obs = obs.repeat_interleave(m, 0)
        o1, o2 = s.critic(p_obs, p_act)
        q1, q2 = s.critic(obs, act)
        td = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        pen = penalty(o1.view(n, m) - lp, q1) + penalty(o2.view(n, m) - lp, q2)
        adam_step(oc, td + cql_alpha * pen)
        soft_update(s.target, s.critic, tau)
    return step


# ---------------------------------------------------------------- BCQ (agents/src/bcq.rs)

def make_bcq():
    n, k, lat = 100, 10, 2 * ACT
    phi, max_a, lam, gamma, tau, clip = 0.05, 1.0, 0.75, 0.99, 0.005, 0.5
    actor = mlp([OBS + ACT, 400, 300, ACT])
    actor_t = mlp([OBS + ACT, 400, 300, ACT])
    actor_t.load_state_dict(actor.state_dict())
    critic = Twin(OBS, ACT, [400, 300])
    critic_t = Twin(OBS, ACT, [400, 300])
    critic_t.load_state_dict(critic.state_dict())
    enc = mlp([OBS + ACT, 750, 750, 2 * lat])
    dec = mlp([OBS + lat, 750, 750, ACT])
    vae_params = list(enc.parameters()) + list(dec.parameters())
    o_vae = torch.optim.Adam(vae_params, lr=1e-3, eps=1e-8)
    o_c = torch.optim.Adam(critic.parameters(), lr=1e-3, eps=1e-8)
    o_a = torch.optim.Adam(actor.parameters(), lr=1e-3, eps=1e-8)

    def decode(obs, z):
        return max_a * dec(torch.cat([obs, z], 1)).tanh()

    def perturb(net, obs, a):
        d = phi * max_a * net(torch.cat([obs, a], 1)).tanh()
        return (a + d).clamp(-max_a, max_a)

    def step():
        obs, act, rew, nxt, done = batch(n)
        h = enc(torch.cat([obs, act], 1))
        mean, std = h[:, :lat], h[:, lat:].clamp(-4.0, 15.0).exp()
        recon = decode(obs, mean + std * torch.randn(n, lat))
        kl = -0.5 * (std.square().log() + 1 - mean.square() - std.square()).mean()
        adam_step(o_vae, F.mse_loss(recon, act) + 0.5 * kl)
        with torch.no_grad():
            nk = nxt.repeat_interleave(k, 0)
            sa = decode(nk, torch.randn(n * k, lat).clamp(-clip, clip))
            t1, t2 = critic_t(nk, perturb(actor_t, nk, sa))
            soft = lam * torch.min(t1, t2) + (1 - lam) * torch.max(t1, t2)
            y = rew + gamma * (1 - done) * soft.view(n, k).max(1, keepdim=True).values
        q1, q2 = critic(obs, act)
        adam_step(o_c, F.mse_loss(q1, y) + F.mse_loss(q2, y))
        with torch.no_grad():
            sa = decode(obs, torch.randn(n, lat).clamp(-clip, clip))
        q = critic.q1(torch.cat([obs, perturb(actor, obs, sa)], 1))
        adam_step(o_a, -q.mean())
        soft_update(critic_t, critic, tau)
        soft_update(actor_t, actor, tau)
    return step


# ------------------------------------------------ Algorithm 1's context models (context.rs)

def make_context(kind, hidden=(32, 32), n=256):
    inp, out = (2 * OBS + ACT, 1) if kind == "classifier" else (2 * OBS, ACT)
    net = mlp([inp] + list(hidden) + [out], act=nn.Mish)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)

    def step():
        x = torch.rand(n, inp) * 2 - 1
        if kind == "classifier":
            y = (torch.arange(n) >= n // 2).float()[:, None]
            loss = F.binary_cross_entropy_with_logits(net(x), y)
        else:
            loss = (net(x) - (torch.rand(n, out) * 2 - 1)).square().mean()
        adam_step(opt, loss, clip=True)
    return step


# ------------------------------------------------------------------- the denoiser (Eq. 10)

def make_denoiser(preset, b):
    dim, mults, h, k = PRESETS[preset]
    c = OBS + ACT
    model = TemporalUnet(c, dim, mults)
    opt = torch.optim.Adam(model.parameters(), lr=2e-4)
    wts = torch.ones(h, c)
    wts[0, :ACT] = 10.0
    ac = torch.tensor(cosine_alphas_cumprod(k))

    def step():
        x0 = torch.randn(b, h, c)
        noise = torch.randn(b, h, c)
        ctx = torch.rand(b, N_CONTEXTS)
        keep = torch.ones(b, N_CONTEXTS)
        steps = torch.randint(0, k, (b,))
        a = ac[steps][:, None, None]
        xk = a.sqrt() * x0 + (1 - a).sqrt() * noise
        xk[:, 0, ACT:] = x0[:, 0, ACT:]
        pred = model(xk, steps, ctx, keep)
        pred[:, 0, ACT:] = x0[:, 0, ACT:]
        adam_step(opt, ((pred - x0) ** 2 * wts).mean(), clip=True)
    return step


# ------------------------------------------- the value-guided Diffuser's value model (value.rs)

class ValueNet(nn.Module):
    def __init__(self, transition, dim, mults, horizon, head=64, k=5, groups=8):
        super().__init__()
        dims = [transition] + [dim * m for m in mults]
        n = len(dims) - 1
        self.dim = dim
        self.time_in = nn.Linear(dim, dim * 4)
        self.time_out = nn.Linear(dim * 4, dim)
        self.downs = nn.ModuleList()
        for i in range(n):
            self.downs.append(nn.ModuleList([
                ResidualBlock(dims[i], dims[i + 1], dim, k, groups),
                ResidualBlock(dims[i + 1], dims[i + 1], dim, k, groups),
                nn.Conv1d(dims[i + 1], dims[i + 1], 3, stride=2, padding=1)
                if i + 1 < n else nn.Identity(),
            ]))
        self.mid = ResidualBlock(dims[-1], dims[-1], dim, k, groups)
        flat = dims[-1] * (horizon >> (n - 1))
        self.head0 = nn.Linear(flat + dim, head)
        self.head1 = nn.Linear(head, 1)

    def forward(self, x, steps):
        t = self.time_out(F.mish(self.time_in(sinusoidal(steps, self.dim))))
        h = x.transpose(1, 2)
        for r0, r1, down in self.downs:
            h = down(r1(r0(h, t), t))
        h = self.mid(h, t)
        z = torch.cat([h.flatten(1), t], 1)
        return self.head1(F.mish(self.head0(z)))


def make_value(preset, b=32):
    dim, mults, h, k = PRESETS[preset]
    c = OBS + ACT
    net = ValueNet(c, dim, mults, h)
    opt = torch.optim.Adam(net.parameters(), lr=2e-4)
    ac = torch.tensor(cosine_alphas_cumprod(k))

    def step():
        x0 = torch.randn(b, h, c)
        noise = torch.randn(b, h, c)
        steps = torch.randint(0, k, (b,))
        a = ac[steps][:, None, None]
        xk = a.sqrt() * x0 + (1 - a).sqrt() * noise
        xk[:, 0, ACT:] = x0[:, 0, ACT:]
        adam_step(opt, (net(xk, steps) - torch.rand(b, 1)).square().mean(), clip=True)
    return step


def trainers():
    t = {}
    for preset in ("cpu", "paper"):
        for b in (32, 128, 256):
            t[f"denoiser-{preset}-b{b}"] = lambda p=preset, b=b: make_denoiser(p, b)
    t["classifier"] = lambda: make_context("classifier")
    t["inverse"] = lambda: make_context("inverse")
    t["sac"] = make_sac
    t["cql"] = make_cql
    t["bcq"] = make_bcq
    for preset in ("cpu", "paper"):
        t[f"value-{preset}"] = lambda p=preset: make_value(p)
    return t


def timed(step, iters, budget_s, warmup=2):
    for _ in range(warmup):
        step()
    ts = []
    start = time.perf_counter()
    while len(ts) < iters and (len(ts) < 3 or time.perf_counter() - start < budget_s):
        t0 = time.perf_counter()
        step()
        ts.append((time.perf_counter() - t0) * 1e3)
    return {"p50_ms": statistics.median(ts), "min_ms": min(ts), "n": len(ts)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--iters", type=int, default=8, help="most timed updates per trainer")
    ap.add_argument("--budget", type=float, default=6.0,
                    help="seconds per trainer after which timing stops (at least 3 updates)")
    ap.add_argument("--only", default="", help="comma-separated trainer names (default: all)")
    ap.add_argument("--sgemm", action="store_true", help="also time a 2048 x 2048 sgemm")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    only = [s for s in args.only.split(",") if s]
    out = {"torch": torch.__version__, "threads": torch.get_num_threads(), "trainers": {}}
    for name, make in trainers().items():
        if only and name not in only:
            continue
        out["trainers"][name] = timed(make(), args.iters, args.budget)
    if args.sgemm:
        out["sgemm"] = peak_sgemm()
    json.dump(out, sys.stdout)
    print()


if __name__ == "__main__":
    main()
