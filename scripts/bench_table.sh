#!/usr/bin/env bash
# The cost table of docs/DEPLOY.md in one run: preset (od320, od640) x engine (burn flex, burn's
# libtorch backend, ONNX Runtime FP32 and INT8) x (one pass, --zoom 2), and od320 with the zoomed
# pass on rows 0.3-0.7; every row twice, alternated, as JSON under OUT (default bench-table/),
# then one line per row with the median of each stage per round.
#
# Run from the repository root after `cargo build --release`; needs `pip install onnxruntime
# onnx numpy` for the ONNX Runtime rows. The libtorch rows run only where its build exists
# (`bash scripts/tch.sh install && bash scripts/tch.sh build`). No od640 model is bundled, so the
# od640 rows time a network trained for one step (made here: 8 synthetic pairs, `odisp train
# --from-scratch --preset od640 --max-steps 1`, exported FP32 and INT8): the network's cost is that
# of any od640 model, but it finds nothing on the bench pair, so its decode and refinement times
# are those of an empty frame.
set -euo pipefail
B=${ODISP:-target/release/odisp}
T=target-tch/release/odisp
OUT=${1:-bench-table}
mkdir -p "$OUT"

od640="$OUT/od640"
if [ ! -f "$od640/od640-int8.onnx" ]; then
  echo "making an od640 model for the od640 rows (one training step) in $od640"
  "$B" synth --out "$od640/data" --count 8 --seed 1 --val-fraction 0 --test-fraction 0 --force -q
  "$B" train --data "$od640/data" --from-scratch --preset od640 --max-steps 1 --out "$od640/run" -q
  "$B" export --model "$od640/run/last.odisp" --out "$od640/od640.onnx" --any-size --force -q
  "$B" export --model "$od640/run/last.odisp" --out "$od640/od640-int8.onnx" --any-size --int8 \
    --calib-data "$od640/data" --calib-split all --calib-count 8 --force -q
fi

# name|binary|arguments|iterations
rows=(
  "od320-burn|$B|--engine burn --model models/od320.odisp|40"
  "od320-ort-fp32|$B|--model models/od320.onnx|40"
  "od320-ort-int8|$B|--model models/od320-int8.onnx|40"
  "od320-burn-zoom2|$B|--engine burn --model models/od320.odisp --zoom 2|12"
  "od320-ort-fp32-zoom2|$B|--model models/od320.onnx --zoom 2|20"
  "od320-ort-int8-zoom2|$B|--model models/od320-int8.onnx --zoom 2|20"
  "od320-ort-fp32-zoom2-rows|$B|--model models/od320.onnx --zoom 2 --zoom-rows 0.3,0.7|20"
  "od320-ort-int8-zoom2-rows|$B|--model models/od320-int8.onnx --zoom 2 --zoom-rows 0.3,0.7|20"
  "od640-burn|$B|--engine burn --model $od640/run/last.odisp|12"
  "od640-ort-fp32|$B|--model $od640/od640.onnx|20"
  "od640-ort-int8|$B|--model $od640/od640-int8.onnx|20"
  "od640-burn-zoom2|$B|--engine burn --model $od640/run/last.odisp --zoom 2|4"
  "od640-ort-fp32-zoom2|$B|--model $od640/od640.onnx --zoom 2|8"
  "od640-ort-int8-zoom2|$B|--model $od640/od640-int8.onnx --zoom 2|8"
)
if [ -x "$T" ]; then
  rows+=(
    "od320-tch|$T|--engine burn --device tch --model models/od320.odisp|40"
    "od320-tch-zoom2|$T|--engine burn --device tch --model models/od320.odisp --zoom 2|12"
    "od640-tch|$T|--engine burn --device tch --model $od640/run/last.odisp|12"
    "od640-tch-zoom2|$T|--engine burn --device tch --model $od640/run/last.odisp --zoom 2|4"
  )
  # the libtorch build loads libtorch from the PyTorch environment scripts/tch.sh installed
  eval "$(bash scripts/tch.sh env)"
else
  echo "no $T: the libtorch rows are left out (bash scripts/tch.sh build makes it)"
fi
for round in 1 2; do
  for r in "${rows[@]}"; do
    IFS='|' read -r name bin args iters <<< "$r"
    echo "round $round: $name" >&2
    # shellcheck disable=SC2086
    "$bin" bench --threads 2 --iters "$iters" $args --json > "$OUT/$name-$round.json"
  done
done
python3 - "$OUT" <<'PY'
import json, sys, glob, os
out = sys.argv[1]
for f in sorted(glob.glob(os.path.join(out, "*.json"))):
    v = json.load(open(f))
    st = " ".join(f"{k} {v[k]['median_ms']:.2f}" for k in ["preprocess", "inference", "decode_NMS", "dx_refinement", "total"])
    print(f"{os.path.basename(f)[:-5]:28s} {st}  ({v['backend']}, {v['detections']} detections)")
PY
