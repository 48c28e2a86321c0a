#!/usr/bin/env bash
# One sitting of training-step timings (docs/TRAINING-SPEED.md, "Where it stands"): od320 and od640,
# batch 16, 2 threads, on burn flex, burn's libtorch backend, PyTorch with glibc's default heap and
# PyTorch with the heap setting odisp's training commands use (no mmap, no trim); three rounds
# alternated, one JSON report per row and round under OUT (default train-sitting/).
#
# Needs the default build (cargo build --release), the libtorch build and its PyTorch environment
# (bash scripts/tch.sh install && bash scripts/tch.sh build; ODISP_TORCH_VENV names the
# environment, default ~/.cache/odisp/torch-venv). Run from the repository root.
set -euo pipefail
OUT=${1:-train-sitting}
venv=${ODISP_TORCH_VENV:-$HOME/.cache/odisp/torch-venv}
mkdir -p "$OUT"
eval "$(bash scripts/tch.sh env)"
P=docs/experiments/studies/torch_train_bench.py
for round in 1 2 3; do
  for preset in od320 od640; do
    if [ "$preset" = od320 ]; then it=6; else it=3; fi
    echo "round $round $preset" >&2
    target/release/odisp bench --train --preset $preset --threads 2 --iters $it --warmup 1 --json > "$OUT/$preset-flex-$round.json"
    target-tch/release/odisp bench --train --preset $preset --device tch --threads 2 --iters $it --warmup 1 --json > "$OUT/$preset-tch-$round.json"
    "$venv/bin/python" $P --preset $preset --threads 2 --iters $it --warmup 1 --json > "$OUT/$preset-torch-$round.json"
    MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=4294967296 "$venv/bin/python" $P --preset $preset --threads 2 \
      --iters $it --warmup 1 --json > "$OUT/$preset-torchheap-$round.json"
  done
done
python3 - "$OUT" <<'PY'
import glob, json, os, sys
for f in sorted(glob.glob(os.path.join(sys.argv[1], "*.json"))):
    v = json.load(open(f))
    st = " ".join(f"{k} {v[k]['median_ms']:.0f}" for k in ("forward", "loss", "backward", "optimizer", "step") if k in v)
    print(f"{os.path.basename(f)[:-5]:22s} {st} ms, {v['images_per_s']:.2f} images/s")
PY
