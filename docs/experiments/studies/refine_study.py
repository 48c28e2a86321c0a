#!/usr/bin/env python3
"""Independent NumPy re-implementation of odisp's dx refinement (crates/odisp-core/src/refine.rs),
used to choose its settings on a validation split before writing the Rust version.

Usage:
  odisp detect DATA/JPEGImages --json dets.json --score-threshold 0.3     # refined; dx_net kept
  python3 docs/experiments/studies/refine_study.py dets.json DATA [--cells 3] [--min-cell-side 8] [--max-radius 20]

DATA is a dataset folder (JPEGImages/, Annotations/). Detections at score >= 0.5 are matched to the
annotations (same class, IoU >= 0.5, by score); each matched detection's network dx (`dx_net`, or
`dx` when the file was made with --no-refine) is refined here and the absolute error against the
annotated dx is summarised (mean, median, share within 1/2/3/5 px). Differences from the Rust code:
no sub-sampling of large boxes and PIL's luma; on the seed-1 validation split the two agree to
within 0.1 pt of "within 3 px".
"""
import argparse, json, os, warnings, xml.etree.ElementTree as ET
import numpy as np
from PIL import Image


def iou(a, b):
    ix = max(0, min(a[2], b[2]) - max(a[0], b[0])); iy = max(0, min(a[3], b[3]) - max(a[1], b[1]))
    i = ix * iy; u = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - i
    return i / u if u > 0 else 0


def ncc_curve(L, R, x0, y0, x1, y1, ds, dy, occ=()):
    """NCC of the left window against the right eye at each offset; samples covered by an occluder
    (a nearer detection: its left box in the left eye, its left box moved by its dx in the right)
    are left out."""
    H, W = L.shape; out = []
    for d in ds:
        xa, xb = max(x0, d), min(x1, W + d); ya, yb = max(y0, dy), min(y1, H + dy)
        if xb - xa < 2 or yb - ya < 2: out.append(np.nan); continue
        a = L[ya:yb, xa:xb]; b = R[ya - dy:yb - dy, xa - d:xb - d]
        m = np.ones(a.shape, bool)
        if occ:
            X, Y = np.meshgrid(np.arange(xa, xb), np.arange(ya, yb))
            for (ox0, oy0, ox1, oy1, odx) in occ:
                m &= ~((X >= ox0) & (X < ox1) & (Y >= oy0) & (Y < oy1))
                m &= ~((X - d >= ox0 - odx) & (X - d < ox1 - odx) & (Y >= oy0) & (Y < oy1))
        n = m.sum()
        if n < 4: out.append(np.nan); continue
        a = a[m]; b = b[m]
        a0 = a - a.mean(); b0 = b - b.mean(); va = (a0 * a0).sum(); vb = (b0 * b0).sum()
        if va <= 0.01 * n or vb <= 0.01 * n: out.append(np.nan); continue
        out.append((a0 * b0).sum() / np.sqrt(va * vb))
    return np.array(out)


def refine(L, R, box, dx0, dy0, a, occ=()):
    H, W = L.shape
    x0, y0, x1, y1 = [int(round(v)) for v in box]
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(W, x1), min(H, y1)
    if x1 - x0 < 2 or y1 - y0 < 2: return dx0
    r = int(round(min(a.max_radius, max(4, 0.5 * abs(dx0) + 4))))
    ds = [d for d in range(int(round(dx0)) - r, int(round(dx0)) + r + 1) if d >= 0]
    if len(ds) < 3: return dx0
    dy = int(round(dy0))
    g = a.cells if min(x1 - x0, y1 - y0) >= a.min_cell_side * a.cells else 1
    xs = np.linspace(x0, x1, g + 1).round().astype(int); ys = np.linspace(y0, y1, g + 1).round().astype(int)
    curves = [ncc_curve(L, R, xs[j], ys[i], xs[j + 1], ys[i + 1], ds, dy, occ) for i in range(g) for j in range(g)]
    C = np.array([c for c in curves if np.isfinite(c).any()])
    if len(C) == 0: return dx0
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)  # offsets where every cell is undefined
        s = np.nanmean(C, axis=0)
    s = np.where(np.isfinite(s), s, -np.inf)
    s = s - a.pull * np.abs(np.array(ds) - dx0)  # prefer offsets near the network's estimate
    i = int(np.argmax(s))
    if s[i] <= 0: return dx0
    d = float(ds[i])
    if 0 < i < len(ds) - 1 and np.isfinite(s[i - 1]) and np.isfinite(s[i + 1]):
        den = s[i - 1] - 2 * s[i] + s[i + 1]
        if den < 0: d += float(np.clip(0.5 * (s[i - 1] - s[i + 1]) / den, -0.5, 0.5))
    return d


def main():
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('detections'); p.add_argument('data')
    p.add_argument('--cells', type=int, default=3); p.add_argument('--min-cell-side', type=int, default=8)
    p.add_argument('--max-radius', type=float, default=48.0)
    p.add_argument('--pull', type=float, default=0.0, help='score penalty per px away from the network dx')
    p.add_argument('--occluders', action='store_true', help='leave out pixels covered by nearer detections')
    p.add_argument('--occluder-margin', type=float, default=1.0, help='px of dx by which an occluder is nearer')
    p.add_argument('--occluder-fraction', type=float, default=0.0, help='... or this fraction of dx, if more')
    p.add_argument('--occluder-min-score', type=float, default=0.5)
    p.add_argument('--two-pass', action='store_true', help='order and place occluders by a first refinement')
    p.add_argument('--occluder-max-iou', type=float, default=1.01, help='boxes overlapping more are the same object')
    a = p.parse_args()
    det = json.load(open(a.detections)); errs = {'network': [], 'refined': []}
    for im in det['images']:
        img = np.asarray(Image.open(os.path.join(a.data, 'JPEGImages', im['id'] + '.png')).convert('L'), dtype=np.float32)
        h = img.shape[0] // 2; L, R = img[:h], img[h:]
        gts = []
        for o in ET.parse(os.path.join(a.data, 'Annotations', im['id'] + '.xml')).findall('object'):
            bb = o.find('bndbox'); dx = o.find('delta/dx')
            gts.append(dict(cls=o.find('name').text, box=[float(bb.find(k).text) for k in ('xmin', 'ymin', 'xmax', 'ymax')],
                            dx=float(dx.text) if dx is not None else None, used=False))
        kept = [d for d in im['detections'] if d['score'] >= 0.5]
        first = {}
        if a.occluders and a.two_pass:
            for o in kept:
                first[id(o)] = refine(L, R, o['left'], o.get('dx_net', o['dx']), o.get('dy_net', o['dy']), a)
        for d in sorted(kept, key=lambda d: -d['score']):
            cand = [(iou(d['left'], g['box']), i) for i, g in enumerate(gts) if g['cls'] == d['class']]
            best, bi = max(cand, default=(0, -1))
            if best >= 0.5 and not gts[bi]['used'] and gts[bi]['dx'] is not None:
                gts[bi]['used'] = True
                net = d.get('dx_net', d['dx'])
                errs['network'].append(abs(net - gts[bi]['dx']))
                occ = []
                if a.occluders:
                    b = d['left']
                    for o in kept:
                        onet = first.get(id(o), o.get('dx_net', o['dx']))
                        ob = o['left']
                        own = first.get(id(d), net)
                        if o['score'] < a.occluder_min_score: continue
                        if o is d or onet <= own + max(a.occluder_margin, a.occluder_fraction * own): continue
                        if iou(b, ob) >= a.occluder_max_iou: continue
                        if min(b[2], ob[2]) <= max(b[0], ob[0]) or min(b[3], ob[3]) <= max(b[1], ob[1]): continue
                        occ.append((ob[0], ob[1], ob[2], ob[3], onet))
                errs['refined'].append(abs(refine(L, R, d['left'], net, d.get('dy_net', d['dy']), a, occ) - gts[bi]['dx']))
    for k, e in errs.items():
        e = np.array(e)
        print(f'{k}: {len(e)} matched, mean {e.mean():.2f} px, median {np.median(e):.2f} px, within 1/2/3/5 px '
              + ' / '.join(f'{(e < t).mean() * 100:.1f}' for t in (1, 2, 3, 5)) + ' %')


if __name__ == '__main__':
    main()
