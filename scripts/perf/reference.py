#!/usr/bin/env python3
"""PyTorch reference for offdyn's planner speed (docs/performance.md).

The same temporal U-Net as planner/src/unet.rs (Diffuser's: Janner et al. 2022, repository
jannerm/diffuser; plus the context embedding), the same shapes, the same guided DDPM plan
(conditional and unconditional halves in one batch, first state inpainted, the preset's step
count), and the same training step (x0 prediction, action weight 10, Adam). Prints one JSON
object on stdout; the Rust `perf` example (models/examples/perf.rs) runs this script in the
same run and prints the ratios.

Usage: .venv/bin/python scripts/perf/reference.py [--threads 2] [--iters N] [--quick]
"""

import argparse
import json
import math
import statistics
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

N_CONTEXTS = 3

# (dim, dim_mults, horizon, diffusion steps) per preset, hopper sizes (planner/src/preset.rs).
PRESETS = {
    "cpu": (16, [1, 2, 4], 16, 10),
    "paper": (32, [1, 2, 4, 8], 32, 20),
}
OBS, ACT = 11, 3


class ConvBlock(nn.Module):
    def __init__(self, cin, cout, k, groups):
        super().__init__()
        self.conv = nn.Conv1d(cin, cout, k, padding=k // 2)
        self.norm = nn.GroupNorm(groups, cout)

    def forward(self, x):
        return F.mish(self.norm(self.conv(x)))


class ResidualBlock(nn.Module):
    def __init__(self, cin, cout, emb, k, groups):
        super().__init__()
        self.block0 = ConvBlock(cin, cout, k, groups)
        self.block1 = ConvBlock(cout, cout, k, groups)
        self.emb = nn.Linear(emb, cout)
        self.skip = nn.Conv1d(cin, cout, 1) if cin != cout else None

    def forward(self, x, emb):
        e = self.emb(F.mish(emb)).unsqueeze(2)
        h = self.block1(self.block0(x) + e)
        return h + (self.skip(x) if self.skip is not None else x)


def sinusoidal(steps, dim):
    half = dim // 2
    scale = math.log(10000.0) / (half - 1)
    f = torch.exp(-scale * torch.arange(half, dtype=torch.float32))
    a = steps.float()[:, None] * f[None, :]
    return torch.cat([a.sin(), a.cos()], dim=1)


class TemporalUnet(nn.Module):
    def __init__(self, transition, dim, mults, k=5, groups=8):
        super().__init__()
        dims = [transition] + [dim * m for m in mults]
        in_out = list(zip(dims[:-1], dims[1:]))
        n = len(in_out)
        self.dim = dim
        self.time_in = nn.Linear(dim, dim * 4)
        self.time_out = nn.Linear(dim * 4, dim)
        self.ctx_in = nn.ModuleList([nn.Linear(1, dim) for _ in range(N_CONTEXTS)])
        self.ctx_out = nn.ModuleList([nn.Linear(dim, dim) for _ in range(N_CONTEXTS)])
        self.ctx_null = nn.Parameter(torch.zeros(N_CONTEXTS, dim))
        self.downs = nn.ModuleList()
        for i, (din, dout) in enumerate(in_out):
            self.downs.append(nn.ModuleList([
                ResidualBlock(din, dout, dim, k, groups),
                ResidualBlock(dout, dout, dim, k, groups),
                nn.Conv1d(dout, dout, 3, stride=2, padding=1) if i + 1 < n else nn.Identity(),
            ]))
        mid = dims[-1]
        self.mid0 = ResidualBlock(mid, mid, dim, k, groups)
        self.mid1 = ResidualBlock(mid, mid, dim, k, groups)
        self.ups = nn.ModuleList()
        for din, dout in reversed(in_out[1:]):
            self.ups.append(nn.ModuleList([
                ResidualBlock(dout * 2, din, dim, k, groups),
                ResidualBlock(din, din, dim, k, groups),
                nn.ConvTranspose1d(din, din, 4, stride=2, padding=1),
            ]))
        self.final_block = ConvBlock(dim, dim, k, groups)
        self.final_conv = nn.Conv1d(dim, transition, 1)

    def forward(self, x, steps, context, keep):
        t = self.time_out(F.mish(self.time_in(sinusoidal(steps, self.dim))))
        emb = t
        for i in range(N_CONTEXTS):
            m = keep[:, i:i + 1]
            e = self.ctx_out[i](F.mish(self.ctx_in[i](context[:, i:i + 1])))
            emb = emb + e * m + self.ctx_null[i][None, :] * (1 - m)
        h = x.transpose(1, 2)
        skips = []
        for res0, res1, down in self.downs:
            h = res1(res0(h, emb), emb)
            skips.append(h)
            h = down(h)
        h = self.mid1(self.mid0(h, emb), emb)
        for res0, res1, up in self.ups:
            h = torch.cat([h, skips.pop()], dim=1)
            h = up(res1(res0(h, emb), emb))
        return self.final_conv(self.final_block(h)).transpose(1, 2)


def cosine_alphas_cumprod(k):
    s = 0.008
    f = lambda t: math.cos(((t / k) + s) / (1 + s) * math.pi / 2) ** 2
    betas = [min(max(1 - (f(i) / f(0)) / (f(i - 1) / f(0)), 0.0), 0.999) for i in range(1, k + 1)]
    out, acc = [], 1.0
    for b in betas:
        acc *= 1 - b
        out.append(acc)
    return out


def plan(model, state0, k, w=0.9):
    """One guided DDPM plan, x0 prediction, for rows = state0.shape[0]."""
    rows, obs = state0.shape
    h = model.horizon
    c = obs + ACT
    ac = cosine_alphas_cumprod(k)
    ctx = torch.ones(2 * rows, N_CONTEXTS)
    keep = torch.cat([torch.ones(rows, N_CONTEXTS), torch.zeros(rows, N_CONTEXTS)])
    x = torch.randn(rows, h, c)
    x[:, 0, ACT:] = state0
    for i in reversed(range(k)):
        out = model(torch.cat([x, x]), torch.full((2 * rows,), i), ctx, keep)
        x0 = out[rows:] + w * (out[:rows] - out[rows:])
        a, ap = ac[i], (ac[i - 1] if i > 0 else 1.0)
        beta = 1 - a / ap
        c0 = beta * math.sqrt(ap) / (1 - a)
        ct = (1 - ap) * math.sqrt(1 - beta) / (1 - a)
        x = c0 * x0 + ct * x
        if i > 0:
            x = x + math.sqrt(beta * (1 - ap) / (1 - a)) * torch.randn_like(x)
        x[:, 0, ACT:] = state0
    return x


def timed(fn, iters, warmup=3):
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(iters):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    ts.sort()
    p = lambda q: ts[min(len(ts) - 1, int(round(q * (len(ts) - 1))))]
    return {"p50_ms": statistics.median(ts), "p99_ms": p(0.99), "min_ms": ts[0], "n": len(ts)}


def flops_per_sample(model, h, c):
    from torch.utils.flop_counter import FlopCounterMode
    b = 4
    with torch.no_grad(), FlopCounterMode(display=False) as fc:
        model(torch.randn(b, h, c), torch.zeros(b, dtype=torch.long),
              torch.ones(b, N_CONTEXTS), torch.ones(b, N_CONTEXTS))
    return fc.get_total_flops() / b


def peak_sgemm(n=2048, reps=10):
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    rates = []
    for _ in range(reps):
        t0 = time.perf_counter()
        torch.mm(a, b)
        dt = time.perf_counter() - t0
        rates.append(2 * n ** 3 / dt / 1e9)
    return {"n": n, "best_gflops": max(rates), "median_gflops": statistics.median(rates)}


def inference(r, model, h, c, k, iters):
    """Time the guided passes and the batch-1 plan of `model` into `r`."""
    model.eval()
    for b in (1, 2, 64):
        rows = 2 * b
        x = torch.full((rows, h, c), 0.1)
        ctx = torch.ones(rows, N_CONTEXTS)
        keep = torch.cat([torch.ones(b, N_CONTEXTS), torch.zeros(b, N_CONTEXTS)])
        st = torch.full((rows,), 5)
        n = max(3, iters // (4 if b == 64 else 1))
        r[f"pass_b{b}"] = timed(lambda: model(x, st, ctx, keep), n)
    s0 = torch.zeros(1, OBS)
    r["plan_b1"] = timed(lambda: plan(model, s0, k), iters)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=30, help="timed plans per preset")
    ap.add_argument("--quick", action="store_true", help="few iterations (smoke run)")
    ap.add_argument("--train-only", action="store_true",
                    help="time only the training steps (iters of them per preset); no plans, "
                         "passes or sgemm")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    iters = 5 if args.quick else args.iters
    out = {"torch": torch.__version__, "threads": torch.get_num_threads(), "presets": {}}
    for name, (dim, mults, h, k) in PRESETS.items():
        c = OBS + ACT
        model = TemporalUnet(c, dim, mults)
        model.horizon = h
        r = {"params": sum(p.numel() for p in model.parameters()),
             "flops_per_sample": flops_per_sample(model, h, c), "steps": k}
        if not args.train_only:
            with torch.inference_mode():
                inference(r, model, h, c, k, iters)
        model.train()
        opt = torch.optim.Adam(model.parameters(), lr=2e-4)
        b = 32
        wts = torch.ones(h, c)
        wts[0, :ACT] = 10.0
        x0 = torch.full((b, h, c), 0.2)
        noise = torch.full((b, h, c), 0.3)
        ctx = torch.full((b, N_CONTEXTS), 0.5)
        keep = torch.ones(b, N_CONTEXTS)
        ac = torch.tensor(cosine_alphas_cumprod(k))
        steps = torch.arange(b) % k

        def train_step():
            a = ac[steps][:, None, None]
            xk = a.sqrt() * x0 + (1 - a).sqrt() * noise
            xk[:, 0, ACT:] = x0[:, 0, ACT:]
            pred = model(xk, steps, ctx, keep)
            pred[:, 0, ACT:] = x0[:, 0, ACT:]
            loss = ((pred - x0) ** 2 * wts).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        r["train_b32"] = timed(train_step, iters if args.train_only else max(3, iters // 3))
        out["presets"][name] = r
    if not args.train_only:
        out["sgemm"] = peak_sgemm()
    json.dump(out, sys.stdout)
    print()


if __name__ == "__main__":
    main()
