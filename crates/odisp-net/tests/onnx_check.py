#!/usr/bin/env python3
"""Independent check of an exported odisp ONNX model with ONNX Runtime (PyPI `onnxruntime`).

    python3 crates/odisp-net/tests/onnx_check.py MODEL.onnx DIR [--tol 1e-4]

DIR holds `input.f32` (the prepared input, [1, 3, 2H, W] little-endian float32; where the model's
input size is free, `input.shape` gives it as four numbers) and, for every
graph output NAME, `NAME.f32` with burn's raw output for that input. The script runs the model on
CPU, compares every output element-wise and prints one JSON line: the largest absolute difference
per output and overall, and the ONNX metadata keys. Exit status 1 when any difference exceeds
--tol (absolute, on values scaled by max(1, |reference|)), 2 on a missing file or shape mismatch.
"""
import json
import os
import sys

import numpy as np


def main():
    args = sys.argv[1:]
    tol = 1e-4
    if "--tol" in args:
        i = args.index("--tol")
        tol = float(args[i + 1])
        del args[i:i + 2]
    if len(args) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    model, d = args
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    sess = ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])
    inp = sess.get_inputs()[0]
    x = np.fromfile(os.path.join(d, "input.f32"), dtype="<f4")
    shape = inp.shape
    shape_file = os.path.join(d, "input.shape")
    if not all(isinstance(v, int) for v in shape):
        if not os.path.exists(shape_file):
            print(f"the model's input {inp.name} is {shape} (free size): write the input's shape to input.shape", file=sys.stderr)
            return 2
        with open(shape_file) as f:
            shape = [int(v) for v in f.read().split()]
    if x.size != int(np.prod(shape)):
        print(f"input.f32 has {x.size} values, the model's input {inp.name} is {shape}", file=sys.stderr)
        return 2
    outs = sess.run(None, {inp.name: x.reshape(shape)})
    report = {"input": inp.name, "outputs": {}, "max_abs": 0.0, "max_scaled": 0.0}
    for meta, got in zip(sess.get_outputs(), outs):
        ref = np.fromfile(os.path.join(d, meta.name + ".f32"), dtype="<f4")
        if ref.size != got.size:
            print(f"{meta.name}: reference has {ref.size} values, ONNX Runtime gave {got.shape}", file=sys.stderr)
            return 2
        diff = np.abs(got.reshape(-1) - ref)
        scaled = diff / np.maximum(1.0, np.abs(ref))
        report["outputs"][meta.name] = {"shape": list(got.shape), "max_abs": float(diff.max())}
        report["max_abs"] = max(report["max_abs"], float(diff.max()))
        report["max_scaled"] = max(report["max_scaled"], float(scaled.max()))
    report["metadata"] = sorted(sess.get_modelmeta().custom_metadata_map.keys())
    print(json.dumps(report))
    return 0 if report["max_scaled"] <= tol else 1


if __name__ == "__main__":
    sys.exit(main())
