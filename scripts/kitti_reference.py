#!/usr/bin/env python3
"""Independent reference for odisp's KITTI object import: projects each label's 3-D box with P3
(devkit convention: corners around the bottom centre, rotation about the camera's y axis) and clips
to the 1242x375 image. Writes tests/fixtures/kitti/expected_right_boxes.json. Needs numpy."""
import json
import pathlib

import numpy as np

root = pathlib.Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "kitti"
calib = {}
for line in (root / "object/training/calib/000000.txt").read_text().splitlines():
    if ":" in line:
        k, v = line.split(":", 1)
        calib[k] = np.array([float(x) for x in v.split()])
P2 = calib["P2"].reshape(3, 4)
P3 = calib["P3"].reshape(3, 4)
W, H = 1242, 375
out = []
for line in (root / "object/training/label_2/000000.txt").read_text().splitlines():
    f = line.split()
    if f[0] == "DontCare":
        continue
    h, w, l = map(float, f[8:11])
    loc = np.array(list(map(float, f[11:14])))
    ry = float(f[14])
    x = np.array([l, l, -l, -l, l, l, -l, -l]) / 2
    y = np.array([0, 0, 0, 0, -h, -h, -h, -h])
    z = np.array([w, -w, -w, w, w, -w, -w, w]) / 2
    R = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    c = R @ np.vstack([x, y, z]) + loc[:, None]
    p = P3 @ np.vstack([c, np.ones(8)])
    u, v = p[0] / p[2], p[1] / p[2]
    box = [float(np.clip(u.min(), 0, W)), float(np.clip(v.min(), 0, H)), float(np.clip(u.max(), 0, W)), float(np.clip(v.max(), 0, H))]
    out.append({"class": f[0], "right": box})
focal = P2[0, 0]
baseline = (P2[0, 3] - P3[0, 3]) / focal
doc = {"focal_px": focal, "baseline_m": baseline, "objects": out}
(root / "expected_right_boxes.json").write_text(json.dumps(doc, indent=1) + "\n")
print(json.dumps(doc, indent=1))
