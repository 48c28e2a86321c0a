#!/usr/bin/env python3
"""INT8 quantisation of an exported odisp ONNX model with ONNX Runtime's static quantiser.

    python3 crates/odisp/src/quantize_int8.py FP32.onnx OUT.onnx CALIB_DIR

CALIB_DIR holds prepared network inputs, one `*.f32` file per frame (little-endian float32,
[1, 3, 2H, W], exactly what odisp feeds the network; `odisp export --int8 --calib DATASET` writes
them from real frames of a dataset), and optionally `shape.txt` with that shape as four numbers (needed
where the graph's input size is free, `odisp export --any-size`). The output is QDQ format with u8 activations and per-channel s8
weights (ONNX Runtime's s8 activations left most convolutions in FP32 and were slower), MinMax
calibration. Needs `pip install onnxruntime onnx numpy`. `odisp export` runs this script itself.
"""
import glob
import os
import sys

import numpy as np


def main():
    if len(sys.argv) != 4:
        print(__doc__, file=sys.stderr)
        return 2
    src, dst, calib = sys.argv[1:]
    try:
        import onnx  # noqa: F401  (the quantiser needs it)
        from onnxruntime.quantization import (CalibrationDataReader, CalibrationMethod, QuantFormat,
                                              QuantType, quantize_static)
        import onnxruntime as ort
    except ImportError as e:
        print(f"missing Python package: {e.name}; install with `pip install onnxruntime onnx numpy`", file=sys.stderr)
        return 3
    sess = ort.InferenceSession(src, providers=["CPUExecutionProvider"])
    inp = sess.get_inputs()[0]
    files = sorted(glob.glob(os.path.join(calib, "*.f32")))
    shape_file = os.path.join(calib, "shape.txt")
    if os.path.exists(shape_file):
        with open(shape_file) as f:
            shape = [int(v) for v in f.read().split()]
    elif all(isinstance(d, int) for d in inp.shape):
        shape = inp.shape
    else:
        print(f"{calib}: the model's input size is free ({inp.shape}); write the frames' shape to shape.txt", file=sys.stderr)
        return 2
    if not files:
        print(f"{calib}: no *.f32 calibration inputs", file=sys.stderr)
        return 2

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter(files)

        def get_next(self):
            f = next(self.it, None)
            if f is None:
                return None
            return {inp.name: np.fromfile(f, dtype="<f4").reshape(shape)}

    quantize_static(src, dst, Reader(), quant_format=QuantFormat.QDQ,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                    per_channel=True, calibrate_method=CalibrationMethod.MinMax)
    # keep odisp's metadata (the quantiser copies the graph, not always the model's metadata)
    m = onnx.load(dst)
    have = {p.key for p in m.metadata_props}
    for p in onnx.load(src).metadata_props:
        if p.key not in have:
            m.metadata_props.add(key=p.key, value=p.value)
    onnx.save(m, dst)
    print(f"{len(files)} calibration frames; {os.path.getsize(src)} -> {os.path.getsize(dst)} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
