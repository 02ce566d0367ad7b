#!/usr/bin/env python3
"""PyTorch anchor for the diffusion benchmarks (issue #6): the same conditional 1-D U-Net as
`crates/diffusion/src/unet.rs`, timed the way `chunk_cost` and the criterion bench time ours.

Not part of the build or the tests (PyTorch is not a dependency of resdock). To run it:

    python3 -m venv /tmp/tv && /tmp/tv/bin/pip install torch numpy
    /tmp/tv/bin/python scripts/pytorch_anchor.py [--threads 2] [--dims 32,64,128]

Architecture (defaults of `UnetConfig`, widths [32, 64, 128]): kernel 5, GroupNorm(8), Mish,
FiLM on the first block of each residual block, a 1x1 residual conv where channels change,
stride-2 kernel-3 down-sampling, nearest 2x up-sampling + kernel-3 conv, the skip of the first
level unused, a sinusoidal step embedding (64) -> Linear(64, 256) -> Mish -> Linear(256, 64),
global conditioning 40 (T_o = 2 x 20), horizon 32, 6 action dims. Prints the parameter count
(ours: 1,175,782 at these widths, the same) so the match can be checked.

Timed: one forward (no autograd) at batch 1, 8 and 64; one DDIM-8 chunk (8 forwards plus the
update x <- sqrt(a') x0 + sqrt(1 - a') eps with x0 clipped) at the same batches; one training
step (forward, MSE, backward, AdamW) at batch 64 and 256. Each is the median of `--reps` calls
after warm-up, in milliseconds.
"""
import argparse
import math
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class Block(nn.Module):
    def __init__(self, cin, cout, k, groups, stride=1):
        super().__init__()
        self.conv = nn.Conv1d(cin, cout, k, stride=stride, padding=k // 2)
        self.norm = nn.GroupNorm(groups, cout)

    def forward(self, x):
        return F.mish(self.norm(self.conv(x)))


class Res(nn.Module):
    def __init__(self, cin, cout, cond, k, groups):
        super().__init__()
        self.block0 = Block(cin, cout, k, groups)
        self.block1 = Block(cout, cout, k, groups)
        self.cond = nn.Linear(cond, 2 * cout)
        self.res = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()
        self.cout = cout

    def forward(self, x, mg):
        s, b = self.cond(mg).unsqueeze(-1).split(self.cout, dim=1)
        h = self.block0(x) * s + b
        return self.block1(h) + self.res(x)


class Unet(nn.Module):
    def __init__(self, dims=(32, 64, 128), da=6, gc=40, k=5, groups=8, dsed=64):
        super().__init__()
        self.dsed = dsed
        self.step = nn.Sequential(nn.Linear(dsed, 4 * dsed), nn.Mish(), nn.Linear(4 * dsed, dsed))
        cd = dsed + gc
        chans = [da, *dims]
        self.down = nn.ModuleList()
        for i in range(len(dims)):
            a, b = chans[i], chans[i + 1]
            last = i + 1 == len(dims)
            self.down.append(nn.ModuleList([
                Res(a, b, cd, k, groups), Res(b, b, cd, k, groups),
                nn.Identity() if last else nn.Conv1d(b, b, 3, stride=2, padding=1)]))
        m = dims[-1]
        self.mid = nn.ModuleList([Res(m, m, cd, k, groups), Res(m, m, cd, k, groups)])
        self.up = nn.ModuleList()
        for i in reversed(range(1, len(dims))):
            din, dout = dims[i - 1], dims[i]
            self.up.append(nn.ModuleList([
                Res(2 * dout, din, cd, k, groups), Res(din, din, cd, k, groups),
                nn.Conv1d(din, din, 3, padding=1)]))
        self.final_block = Block(dims[0], dims[0], k, groups)
        self.final_conv = nn.Conv1d(dims[0], da, 1)

    def forward(self, x, t, cond):
        half = self.dsed // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half) / (half - 1))
        arg = t[:, None] * freqs[None]
        emb = torch.cat([arg.sin(), arg.cos()], dim=-1)
        mg = F.mish(torch.cat([self.step(emb), cond], dim=-1))
        h = x.transpose(1, 2)
        skips = []
        for r1, r2, down in self.down:
            h = r2(r1(h, mg), mg)
            skips.append(h)
            h = down(h)
        for r in self.mid:
            h = r(h, mg)
        for r1, r2, up in self.up:
            h = torch.cat([h, skips.pop()], dim=1)
            h = r2(r1(h, mg), mg)
            h = up(F.interpolate(h, scale_factor=2, mode="nearest"))
        h = self.final_conv(self.final_block(h))
        return h.transpose(1, 2)


def median_ms(f, reps, warm=3):
    for _ in range(warm):
        f()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append((time.perf_counter() - t) * 1e3)
    return statistics.median(ts)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--dims", default="32,64,128")
    ap.add_argument("--reps", type=int, default=30)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    dims = tuple(int(d) for d in args.dims.split(","))
    net = Unet(dims)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, widths {list(dims)}: "
          f"{sum(p.numel() for p in net.parameters())} parameters")
    abar = [math.cos((t / 100 + 0.008) / 1.008 * math.pi / 2) ** 2 for t in range(101)]
    steps = list(range(99, -1, -100 // 8))[:8]

    for b in (1, 8, 64):
        x = torch.randn(b, 32, 6)
        t = torch.full((b,), 50.0)
        cond = torch.randn(b, 40)
        with torch.inference_mode():
            fwd = median_ms(lambda: net(x, t, cond), args.reps)

            def chunk():
                xt = torch.randn(b, 32, 6)
                for i, s in enumerate(steps):
                    eps = net(xt, torch.full((b,), float(s)), cond)
                    a = abar[s + 1] / abar[0]
                    ap_ = abar[steps[i + 1] + 1] / abar[0] if i + 1 < len(steps) else 1.0
                    x0 = ((xt - math.sqrt(1 - a) * eps) / math.sqrt(a)).clamp(-1, 1)
                    xt = math.sqrt(ap_) * x0 + math.sqrt(1 - ap_) * eps
                return xt

            ch = median_ms(chunk, max(5, args.reps // 3))
        print(f"batch {b}: forward {fwd:.2f} ms, DDIM-8 chunk {ch:.2f} ms")

    opt = torch.optim.AdamW(net.parameters(), lr=1e-4, weight_decay=1e-6)
    for bs in (64, 256):
        x0 = torch.randn(bs, 32, 6)
        cond = torch.randn(bs, 40)

        def step():
            noise = torch.randn_like(x0)
            t = torch.randint(0, 100, (bs,)).float()
            loss = F.mse_loss(net(x0 + noise, t, cond), noise)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()

        print(f"train step batch {bs}: {median_ms(step, max(5, args.reps // 3)):.1f} ms")


if __name__ == "__main__":
    main()
