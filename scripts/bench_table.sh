#!/usr/bin/env bash
# The README's cost table in one run: od320 x engine (burn flex, ONNX Runtime FP32 and INT8) x (one
# pass, --zoom 2), and ONNX Runtime FP32 with the zoomed pass on rows 0.3-0.7; every row twice,
# alternated, as JSON under OUT (default bench-table/), then one line per row with the median of
# each stage per round. Run from the repository root after `cargo build --release`; needs
# `pip install onnxruntime` for the ONNX Runtime rows.
set -euo pipefail
B=${ODISP:-target/release/odisp}
OUT=${1:-bench-table}
mkdir -p "$OUT"
rows=(
  "burn|--engine burn --model models/od320.odisp|40"
  "ort-fp32|--model models/od320.onnx|40"
  "ort-int8|--model models/od320-int8.onnx|40"
  "burn-zoom2|--engine burn --model models/od320.odisp --zoom 2|12"
  "ort-fp32-zoom2|--model models/od320.onnx --zoom 2|20"
  "ort-int8-zoom2|--model models/od320-int8.onnx --zoom 2|20"
  "ort-fp32-zoom2-rows|--model models/od320.onnx --zoom 2 --zoom-rows 0.3,0.7|20"
)
for round in 1 2; do
  for r in "${rows[@]}"; do
    IFS='|' read -r name args iters <<< "$r"
    # shellcheck disable=SC2086
    "$B" bench --threads 2 --iters "$iters" $args --json > "$OUT/$name-$round.json"
  done
done
python3 - "$OUT" <<'PY'
import json, sys, glob, os
out = sys.argv[1]
for f in sorted(glob.glob(os.path.join(out, "*.json"))):
    v = json.load(open(f))
    st = " ".join(f"{k} {v[k]['median_ms']:.2f}" for k in ["preprocess", "inference", "decode_NMS", "dx_refinement", "total"])
    print(f"{os.path.basename(f)[:-5]:18s} {st}  ({v['backend']}, {v['detections']} detections)")
PY
