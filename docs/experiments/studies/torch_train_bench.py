#!/usr/bin/env python3
"""PyTorch reference for `odisp bench --train`: one od320/od640 training step of odisp's exact
network (docs/experiments/studies/torch_probe.py's re-implementation: SqueezeNet 1.1 + BatchNorm, fold, SSD-lite
extras, separable heads), timed stage by stage like odisp's bench: forward, MultiBox loss with
3:1 hard-negative mining, backward, AdamW. Not part of CI (PyTorch is a multi-GB install).

usage: python3 docs/experiments/studies/torch_train_bench.py [--preset od320] [--batch 16] [--threads 2] [--iters 3]
"""
import argparse
import json
import os
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import torch_probe as tp  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="od320", choices=["od320", "od640"])
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(a.threads)
    dev = torch.device(a.device)
    net = tp.OdSsd(preset=a.preset).to(dev)
    params = sum(p.numel() for p in net.parameters())
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3, eps=1e-5, weight_decay=1e-4)
    side = {"od320": 320, "od640": 640}[a.preset]  # the stacked input is square
    n, h2, w = a.batch, side, side
    x = torch.randn(n, 3, h2, w, device=dev)
    with torch.no_grad():
        conf, _ = net(x)
    p = conf.shape[1]
    g = torch.Generator().manual_seed(1)
    lab = torch.zeros(n, p, dtype=torch.int64)
    pos = torch.rand(n, p, generator=g) < 0.01
    lab[pos] = torch.randint(1, tp.NC, (int(pos.sum()),), generator=g)
    reg = torch.randn(n, p, 6, generator=g)
    hd = torch.ones(n, p, dtype=torch.bool)
    ig = torch.zeros(n, p, dtype=torch.bool)
    lab, reg, hd, ig = (t.to(dev) for t in (lab, reg, hd, ig))

    def sync():
        if dev.type == "cuda":
            torch.cuda.synchronize()

    rows = {k: [] for k in ("forward", "loss", "backward", "optimizer", "step")}
    for i in range(a.warmup + a.iters):
        sync(); t0 = time.perf_counter()
        conf, loc = net(x)
        sync(); t1 = time.perf_counter()
        loss = tp.multibox(conf, loc, lab, reg, hd, ig)[0]
        float(loss.detach())
        t2 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        sync(); t3 = time.perf_counter()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
        opt.step()
        sync(); t4 = time.perf_counter()
        if i >= a.warmup:
            for k, v in zip(rows, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0)):
                rows[k].append(v * 1e3)
    med = {k: statistics.median(v) for k, v in rows.items()}
    ips = n / (med["step"] / 1e3)
    if a.json:
        print(json.dumps({"engine": f"pytorch {torch.__version__}", "device": a.device, "threads": a.threads,
                          "preset": a.preset, "batch": n, "parameters": params, "images_per_s": ips,
                          **{k: {"median_ms": v} for k, v in med.items()}}))
        return
    print(f"PyTorch {torch.__version__} {a.device}, {a.threads} threads, {a.preset} batch {n}, {params} parameters")
    for k, v in med.items():
        print(f"{k:<10} {v:10.1f} ms")
    print(f"{ips:.2f} images/s")


if __name__ == "__main__":
    main()
