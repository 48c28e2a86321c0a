#!/usr/bin/env python3
"""Independent reference for odisp's dense-disparity percentiles (paper section 4).

Reads the Middlebury Cones ground truth (KITTI encoding: value / 256, 0 = unknown) and writes,
for a few boxes, numpy.percentile (linear interpolation) of the valid values whose pixel centres
lie inside the box [x0, y0, x1, y1] (0-based continuous coordinates: pixel x is inside when
x0 <= x + 0.5 < x1). The Rust test `dense_percentiles_match_numpy_on_middlebury` compares with it.

Usage: python3 scripts/reference_percentiles.py  (needs numpy and pillow)
"""
import json
import pathlib

import numpy as np
from PIL import Image

root = pathlib.Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "middlebury-cones"
disp = np.asarray(Image.open(root / "disp_left_gt_x256.png")).astype(np.float64) / 256.0
h, w = disp.shape
boxes = [
    [0, 0, 450, 375],
    [100, 50, 200, 150],
    [300.0, 200.0, 420.0, 370.0],
    [10.3, 20.7, 60.2, 90.5],
    [225, 0, 226, 375],
]
out = []
for b in boxes:
    xs = np.arange(w) + 0.5
    ys = np.arange(h) + 0.5
    mx = (xs >= b[0]) & (xs < b[2])
    my = (ys >= b[1]) & (ys < b[3])
    v = disp[np.ix_(my, mx)].ravel()
    v = v[v > 0]
    out.append({
        "box": b,
        "valid": int(v.size),
        "p95": float(np.percentile(v, 95)),
        "p97": float(np.percentile(v, 97)),
    })
(root / "reference_percentiles.json").write_text(json.dumps({"width": w, "height": h, "boxes": out}, indent=1) + "\n")
print(json.dumps(out, indent=1))
