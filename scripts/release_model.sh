#!/usr/bin/env bash
# Release a trained model as a bundled one: copy it, export it, and measure every file. The files
# are named after the model's preset (od320, od640f8, ...), so an od320 model replaces the default.
#
#   scripts/release_model.sh MODEL CALIB_DATA TEST_DATA
#
# MODEL       the .odisp file to release (e.g. runs/NAME/calibrated.odisp)
# CALIB_DATA  dataset whose train split calibrates the INT8 ranges (the training data)
# TEST_DATA   the in-world test split (`odisp synth --out data/synth-test --count 200 --seed 9001
#             --val-fraction 0 --test-fraction 1`)
#
# Writes models/P.odisp, P.onnx (FP32, any input size), P-int8.onnx, the eval reports
# models/P-eval{,-zoom2}.{txt,json} (burn engine, shift probe k = 20, 40, 60; P the preset; the
# --zoom 2 report for od320 only), and prints one
# line per engine (burn, ONNX Runtime FP32, INT8) on TEST_DATA and the sha256 and size of each
# file, for the model card (models/README.md). The old files are replaced: they are in git.
# ODISP (default target/release/odisp) is the binary; ODISP_THREADS (default 2) its threads.
set -euo pipefail
if [ $# -ne 3 ]; then
    sed -n 2,17p "$0" | sed 's/^# \{0,1\}//'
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
"$odisp" info "$model" > "$work/info.txt"
p=$(awk '$1 == "preset" {print $2; exit}' "$work/info.txt")
[ -n "$p" ] || { echo "error: no preset in \`odisp info $model\`" >&2; exit 1; }

echo "== copy $model -> models/$p.odisp"
cp "$model" "models/$p.odisp"
head -8 "$work/info.txt"

echo "== export FP32 and INT8 (any input size)"
"$odisp" export --model models/$p.odisp --out models/$p.onnx --any-size --force -q
"$odisp" export --model models/$p.odisp --out models/$p-int8.onnx --int8 --any-size \
    --calib-data "$calib" --calib-count 200 --force -q

echo "== eval reports (burn engine)"
common=(--data "$test" --split test --threads "$threads" -q)
"$odisp" eval "${common[@]}" --model models/$p.odisp --shift-probe 20,40,60 \
    --json models/$p-eval.json --force > models/$p-eval.txt
if [ "$p" = od320 ]; then # the zoomed pass of a full-resolution preset would run at 1280x640
    "$odisp" eval "${common[@]}" --model models/$p.odisp --shift-probe 20,40,60 --zoom 2 \
        --json models/$p-eval-zoom2.json --force > models/$p-eval-zoom2.txt
fi

echo "== engines on $test (at the model's own score threshold)"
"$odisp" eval "${common[@]}" --model models/$p.onnx --engine ort --json "$work/fp32.json" > /dev/null
"$odisp" eval "${common[@]}" --model models/$p-int8.onnx --engine ort --json "$work/int8.json" > /dev/null
python3 - models/$p-eval.json "$work/fp32.json" "$work/int8.json" <<'PY'
import json, sys
for name, path in zip(("burn .odisp", "ort FP32 .onnx", "ort INT8 -int8.onnx"), sys.argv[1:]):
    d = json.load(open(path))
    print(f"{name:26} score >= {d['score_threshold']:g}: precision {100 * d['precision']:.2f} %, "
          f"recall {100 * d['recall']:.2f} %, mAP {d['map']:.4f}, "
          f"dx {d['disparity']['mean_abs_error']:.3f} px, within 3 px {100 * d['disparity']['within_3px']:.2f} %")
PY

echo "== files"
for f in models/$p.odisp models/$p.onnx models/$p-int8.onnx; do
    printf '%-24s %10s bytes  %s\n' "$f" "$(stat -c %s "$f")" "$(sha256sum "$f" | cut -d' ' -f1)"
done
