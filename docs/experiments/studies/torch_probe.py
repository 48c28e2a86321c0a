#!/usr/bin/env python3
"""Independent re-implementation of odisp's od320 training step (the network also at od640) in PyTorch (a diagnosis tool, not
part of CI: PyTorch is a multi-GB install).

It trains on batches written by `cargo run --release -p odisp-net --example dump_batches`, i.e.
on exactly the inputs and matched targets `odisp train` uses at the same steps, with the same
network (SqueezeNet 1.1 + BatchNorm, fold at stride 8, SSD-lite extras, separable heads), the same
initialisation rules, loss (softmax CE with 3:1 hard-negative mining and the ignore mask, smooth-L1
normalised by positives), AdamW (eps 1e-5, weight decay 1e-4), per-tensor gradient-norm clipping
and warmup + cosine schedule. Comparing its loss curve with the `steps.jsonl` of a run on the same
config separates a data/target problem (both slow) from a framework/model problem (only one slow).

usage: python3 docs/experiments/studies/torch_probe.py DUMP_DIR STEPS [--lr 1e-3] [--variant base|...]
"""
import argparse
import glob
import json
import math
import os
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

A = 6  # anchors per cell
NC = 5  # classes + background


class ConvBn(nn.Module):
    def __init__(self, cin, cout, k, s=1, p=0, g=1, relu=True):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, k, s, p, groups=g, bias=False)
        self.bn = nn.BatchNorm2d(cout)
        self.relu = relu

    def forward(self, x):
        y = self.bn(self.conv(x))
        return F.relu(y) if self.relu else y


class Fire(nn.Module):
    def __init__(self, cin, s, e1, e3):
        super().__init__()
        self.sq = ConvBn(cin, s, 1)
        self.e1 = ConvBn(s, e1, 1)
        self.e3 = ConvBn(s, e3, 3, p=1)

    def forward(self, x):
        s = self.sq(x)
        return torch.cat([self.e1(s), self.e3(s)], 1)


class Extra(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        m = cout // 2
        self.r = ConvBn(cin, m, 1)
        self.d = ConvBn(m, m, 3, 2, 1, g=m)
        self.p = ConvBn(m, cout, 1)

    def forward(self, x):
        return self.p(self.d(self.r(x)))


class Head(nn.Module):
    def __init__(self, cin, plain=False):
        super().__init__()
        if plain:
            self.conf = nn.Conv2d(cin, A * NC, 3, padding=1)
            self.loc = nn.Conv2d(cin, A * 6, 3, padding=1)
            self.cdw = self.ldw = None
        else:
            self.cdw = ConvBn(cin, cin, 3, p=1, g=cin)
            self.conf = nn.Conv2d(cin, A * NC, 1)
            self.ldw = ConvBn(cin, cin, 3, p=1, g=cin)
            self.loc = nn.Conv2d(cin, A * 6, 1)

    def forward(self, x):
        if self.cdw is None:
            return self.conf(x), self.loc(x)
        return self.conf(self.cdw(x)), self.loc(self.ldw(x))


def fold(x):
    h = x.shape[2] // 2
    return torch.cat([x[:, :, :h], x[:, :, h:]], 1)


class OdSsd(nn.Module):
    def __init__(self, plain_heads=False, bg_prior=0.99, preset="od320"):
        super().__init__()
        # od320 folds fire5's map (stride 8) and feeds a head before fire6-9; od640 folds fire9's
        # (stride 16), then five extras: six maps either way (crates/odisp-net/src/model.rs)
        self.fold8 = {"od320": True, "od640": False}[preset]
        self.conv1 = ConvBn(3, 64, 3, 2, 1)
        self.pool = nn.MaxPool2d(3, 2, ceil_mode=True)
        self.f4 = nn.Sequential(Fire(64, 16, 64, 64), Fire(128, 16, 64, 64))
        self.f8 = nn.Sequential(Fire(128, 32, 128, 128), Fire(256, 32, 128, 128))
        self.f16 = nn.Sequential(Fire(512 if self.fold8 else 256, 48, 192, 192), Fire(384, 48, 192, 192),
                                 Fire(384, 64, 128, 128), Fire(256, 64, 128, 128))
        outs = [256, 256, 128, 128] if self.fold8 else [256, 256, 128, 128, 128]
        chans = [512, 256] if self.fold8 else [512]
        ex = []
        for c in outs:
            ex.append(Extra(chans[-1], c))
            chans.append(c)
        self.extras = nn.ModuleList(ex)
        self.heads = nn.ModuleList([Head(c, plain_heads) for c in chans])
        b0 = math.log(bg_prior * (NC - 1) / (1 - bg_prior))
        with torch.no_grad():
            for h in self.heads:
                h.conf.bias.zero_()
                h.conf.bias[0::NC] = b0

    def forward(self, x):
        x = self.pool(self.conv1(x))
        x = self.pool(self.f4(x))
        x = self.f8(x)
        maps = []
        if self.fold8:
            x = fold(x)
            maps.append(x)
        x = self.f16(self.pool(x))
        if not self.fold8:
            x = fold(x)
        maps.append(x)
        for e in self.extras:
            x = e(x)
            maps.append(x)
        confs, locs = [], []
        for m, h in zip(maps, self.heads):
            c, l = h(m)
            n = c.shape[0]
            confs.append(c.permute(0, 2, 3, 1).reshape(n, -1, NC))
            locs.append(l.permute(0, 2, 3, 1).reshape(n, -1, 6))
        return torch.cat(confs, 1), torch.cat(locs, 1)


def load_batch(path, p, h2, w):
    b = np.fromfile(path, dtype=np.uint8)
    n = len(b) // (3 * h2 * w + p * 27)
    o = 0
    img = b[o:o + n * 3 * h2 * w].reshape(n, 3, h2, w); o += n * 3 * h2 * w
    lab = b[o:o + n * p].reshape(n, p); o += n * p
    reg = b[o:o + n * p * 24].view(np.float32).reshape(n, p, 6); o += n * p * 24
    hd = b[o:o + n * p].reshape(n, p); o += n * p
    ig = b[o:o + n * p].reshape(n, p); o += n * p
    assert o == len(b), (o, len(b))
    x = (torch.from_numpy(img.astype(np.float32)) - 127.0) / 128.0
    return x, torch.from_numpy(lab.astype(np.int64)), torch.from_numpy(reg.copy()), \
        torch.from_numpy(hd.astype(bool)), torch.from_numpy(ig.astype(bool))


def multibox(conf, loc, lab, reg, hd, ig, ratio=3.0, min_neg=8):
    logp = F.log_softmax(conf, 2)
    bg = -logp[:, :, 0].detach()
    pos = lab > 0
    mask = pos.clone()
    for b in range(conf.shape[0]):
        npos = int(pos[b].sum())
        cand = (~pos[b]) & (~ig[b])
        k = min(min_neg if npos == 0 else math.ceil(ratio * npos), int(cand.sum()))
        if k > 0:
            s = torch.where(cand, bg[b], torch.full_like(bg[b], -1e30))
            mask[b, s.topk(k).indices] = True
    npos = max(int(pos.sum()), 1)
    ce = -logp.gather(2, lab.unsqueeze(2)).squeeze(2)
    conf_loss = (ce * mask).sum() / npos
    wts = torch.zeros_like(reg)
    wts[pos] = 1.0
    wts[..., 4:] *= hd.unsqueeze(2).float()
    d = (loc - reg).abs()
    sl1 = torch.where(d < 1, 0.5 * d * d, d - 0.5)
    loc_loss = (sl1 * wts).sum() / npos
    return conf_loss + loc_loss, conf_loss, loc_loss, int(pos.sum())


def dx_error(loc, reg, lab, hd, priors):
    """Mean |dx error| in input pixels over positive priors with a disparity."""
    m = (lab > 0) & hd
    pw = priors[:, 2].unsqueeze(0).expand_as(lab)
    err = (loc[..., 4] - reg[..., 4]).abs() * 0.2 * pw
    return float(err[m].mean()), float((reg[..., 4].abs() * 0.2 * pw)[m].mean())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dump")
    ap.add_argument("steps", type=int)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--total", type=int, default=952)
    ap.add_argument("--min-lr", type=float, default=1e-5)
    ap.add_argument("--clip", type=float, default=5.0)
    ap.add_argument("--eps", type=float, default=1e-5)
    ap.add_argument("--plain-heads", action="store_true")
    ap.add_argument("--holdout", type=int, default=4, help="last N dumped batches are held out")
    ap.add_argument("--out", default=None, help="write the step log (JSONL) here")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    torch.manual_seed(a.seed)
    torch.set_num_threads(os.cpu_count())
    priors = torch.from_numpy(np.fromfile(os.path.join(a.dump, "priors.f32"), dtype=np.float32).reshape(-1, 4))
    p = priors.shape[0]
    files = sorted(glob.glob(os.path.join(a.dump, "b*.bin")))
    train_files, hold = files[:-a.holdout], files[-a.holdout:]
    h2, w = 320, 320
    net = OdSsd(plain_heads=a.plain_heads)
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, eps=a.eps, weight_decay=1e-4)
    log = open(a.out, "w") if a.out else None
    recent = []
    t0 = time.time()

    def lr_at(s):
        if s < a.warmup:
            return a.lr * (s + 1) / a.warmup
        t = min((s - a.warmup) / max(a.total - a.warmup, 1), 1.0)
        return a.min_lr + 0.5 * (a.lr - a.min_lr) * (1 + math.cos(math.pi * t))

    def held_out():
        net.eval()
        tot, errs, hits, fps = [], [], [], []
        with torch.no_grad():
            for f in hold:
                x, lab, reg, hd, ig = load_batch(f, p, h2, w)
                conf, loc = net(x)
                tot.append(multibox(conf, loc, lab, reg, hd, ig)[0].item())
                errs.append(dx_error(loc, reg, lab, hd, priors))
                pr = F.softmax(conf, 2)
                pos = lab > 0
                pc = pr.gather(2, lab.unsqueeze(2)).squeeze(2)
                hits.append(float((pc[pos] > 0.5).float().mean()))
                fg = 1 - pr[..., 0]
                fps.append(float(((fg > 0.5) & ~pos & ~ig).sum()) / x.shape[0])
        net.train()
        return (float(np.mean(tot)), float(np.mean([e[0] for e in errs])),
                float(np.mean([e[1] for e in errs])), float(np.mean(hits)), float(np.mean(fps)))

    for step in range(a.steps):
        x, lab, reg, hd, ig = load_batch(train_files[step % len(train_files)], p, h2, w)
        for g in opt.param_groups:
            g["lr"] = lr_at(step)
        conf, loc = net(x)
        loss, cl, ll, npos = multibox(conf, loc, lab, reg, hd, ig)
        opt.zero_grad()
        loss.backward()
        if a.clip > 0:
            for q in net.parameters():
                torch.nn.utils.clip_grad_norm_([q], a.clip)
        opt.step()
        recent = (recent + [loss.item()])[-20:]
        if (step + 1) % 10 == 0:
            rec = {"step": step + 1, "loss": sum(recent) / len(recent), "conf": cl.item(), "loc": ll.item(),
                   "pos": npos, "lr": lr_at(step), "s": round(time.time() - t0, 1)}
            if (step + 1) % 50 == 0:
                hl, dxe, dxm, hit, fp = held_out()
                rec.update({"holdout_loss": hl, "holdout_dx_err_px": dxe, "holdout_mean_abs_dx_px": dxm,
                            "holdout_pos_over_half": hit, "holdout_neg_over_half_per_img": fp})
            print(json.dumps(rec), flush=True)
            if log:
                log.write(json.dumps(rec) + "\n")
                log.flush()


if __name__ == "__main__":
    main()
