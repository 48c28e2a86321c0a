#!/usr/bin/env bash
# Release a trained od320 model as the bundled one: copy it, export it, and measure every file.
#
#   scripts/release_model.sh MODEL CALIB_DATA TEST_DATA
#
# MODEL       the .odisp file to release (e.g. runs/NAME/calibrated.odisp)
# CALIB_DATA  dataset whose train split calibrates the INT8 ranges (the training data)
# TEST_DATA   the in-world test split (`odisp synth --out data/synth-test --count 200 --seed 9001
#             --val-fraction 0 --test-fraction 1`)
#
# Writes models/od320.odisp, od320.onnx (FP32, any input size), od320-int8.onnx, the eval reports
# models/od320-eval{,-zoom2}.{txt,json} (burn engine, shift probe k = 20, 40, 60), and prints one
# line per engine (burn, ONNX Runtime FP32, INT8) on TEST_DATA and the sha256 and size of each
# file, for the model card (models/README.md). The old files are replaced: they are in git.
# ODISP (default target/release/odisp) is the binary; ODISP_THREADS (default 2) its threads.
set -euo pipefail
if [ $# -ne 3 ]; then
    sed -n 2,15p "$0" | sed 's/^# \{0,1\}//'
    exit 2
fi
model=$1
calib=$2
test=$3
odisp=${ODISP:-target/release/odisp}
threads=${ODISP_THREADS:-2}
[ -f "$model" ] || { echo "error: model $model not found" >&2; exit 1; }
[ -x "$odisp" ] || { echo "error: $odisp not found; build it with cargo build --release" >&2; exit 1; }
for d in "$calib" "$test"; do
    [ -d "$d/Annotations" ] || { echo "error: $d is not a dataset (no Annotations/)" >&2; exit 1; }
done
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

echo "== copy $model -> models/od320.odisp"
cp "$model" models/od320.odisp
"$odisp" info models/od320.odisp > "$work/info.txt"
head -8 "$work/info.txt"

echo "== export FP32 and INT8 (any input size)"
"$odisp" export --model models/od320.odisp --out models/od320.onnx --any-size --force -q
"$odisp" export --model models/od320.odisp --out models/od320-int8.onnx --int8 --any-size \
    --calib-data "$calib" --calib-count 200 --force -q

echo "== eval reports (burn engine)"
common=(--data "$test" --split test --threads "$threads" -q)
"$odisp" eval "${common[@]}" --model models/od320.odisp --shift-probe 20,40,60 \
    --json models/od320-eval.json --force > models/od320-eval.txt
"$odisp" eval "${common[@]}" --model models/od320.odisp --shift-probe 20,40,60 --zoom 2 \
    --json models/od320-eval-zoom2.json --force > models/od320-eval-zoom2.txt

echo "== engines on $test (at the model's own score threshold)"
"$odisp" eval "${common[@]}" --model models/od320.onnx --engine ort --json "$work/fp32.json" > /dev/null
"$odisp" eval "${common[@]}" --model models/od320-int8.onnx --engine ort --json "$work/int8.json" > /dev/null
python3 - models/od320-eval.json "$work/fp32.json" "$work/int8.json" <<'PY'
import json, sys
for name, path in zip(("burn od320.odisp", "ort FP32 od320.onnx", "ort INT8 od320-int8.onnx"), sys.argv[1:]):
    d = json.load(open(path))
    print(f"{name:26} score >= {d['score_threshold']:g}: precision {100 * d['precision']:.2f} %, "
          f"recall {100 * d['recall']:.2f} %, mAP {d['map']:.4f}, "
          f"dx {d['disparity']['mean_abs_error']:.3f} px, within 3 px {100 * d['disparity']['within_3px']:.2f} %")
PY

echo "== files"
for f in models/od320.odisp models/od320.onnx models/od320-int8.onnx; do
    printf '%-24s %10s bytes  %s\n' "$f" "$(stat -c %s "$f")" "$(sha256sum "$f" | cut -d' ' -f1)"
done
