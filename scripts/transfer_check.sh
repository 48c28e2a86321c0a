#!/usr/bin/env bash
# The transfer protocol (docs/TRANSFER.md): how a model does outside the world it was trained in.
#
#   scripts/transfer_check.sh MODEL OUT_DIR
#
# 1. Real OAK-D pairs (indoor; no real car, truck or cyclist: `cycles` shows a toy ride-on car and a
#    kids' bike, `selfie` and `pov_hands` a person): every detection at score >= 0.5 is counted, and
#    again at the model's own threshold (its operating point), which are drawn (OUT_DIR/oakd-drawn/).
#    The rig's focal length and baseline are read from the folder's stereodemo_calibration.json
#    (fx 451 px, baseline 0.075 m), so detections carry distances and get the size check (`odisp
#    detect --help`, --no-size-check); ODISP_FLAGS adds flags to every detect and eval run (e.g. --no-size-check).
#    Steps 2-4 score at the model's own threshold (`odisp eval`'s default).
# 2. The held-out synthetic style (`odisp synth --style heldout`, a world no training style draws
#    from): 120 pairs, seed 9101, scored by `odisp eval`.
# 3. The in-world test split (`street` style, seed 9001, 200 pairs), scored with the shift probe.
# 4. A set that mixes two rigs (rectified, and vertically misaligned up to 2 px), scored per rig.
#
# The real pairs are evaluation data only: never train on them or tune on them. Their folder is
# ODISP_OAKD (default ../shared/data/oakd-real-stereo). ODISP (default target/release/odisp) is the
# binary. Each step writes its JSON report into OUT_DIR.
set -euo pipefail
if [ $# -ne 2 ]; then
    sed -n 2,17p "$0" | sed 's/^# \{0,1\}//'
    exit 2
fi
model=$1
out=$2
odisp=${ODISP:-target/release/odisp}
oakd=${ODISP_OAKD:-../shared/data/oakd-real-stereo}
threads=${ODISP_THREADS:-2}
[ -f "$model" ] || { echo "error: model $model not found" >&2; exit 1; }
[ -x "$odisp" ] || { echo "error: $odisp not found; build it with cargo build --release" >&2; exit 1; }
[ -d "$oakd" ] || { echo "error: OAK-D pairs not found in $oakd (set ODISP_OAKD)" >&2; exit 1; }
mkdir -p "$out/oakd-stacked"
# the rig: focal length and baseline from the pairs' calibration file
rig=()
if [ -f "$oakd/stereodemo_calibration.json" ]; then
    read -r fx baseline < <(python3 -c 'import json,sys; c=json.load(open(sys.argv[1])); print(c["fx"], c["baseline_meters"])' "$oakd/stereodemo_calibration.json")
    rig=(--focal "$fx" --baseline "$baseline")
fi
# shellcheck disable=SC2206 # extra flags are split on purpose
extra=(${ODISP_FLAGS:-})

echo "== real OAK-D pairs ($oakd), score >= 0.5${rig:+, rig ${rig[*]}}"
for left in "$oakd"/*_left.png; do
    name=$(basename "$left" _left.png)
    stacked="$out/oakd-stacked/$name.png"
    [ -f "$stacked" ] || "$odisp" stack "$left" "$oakd/${name}_right.png" -o "$stacked" >/dev/null
done
"$odisp" detect "$out/oakd-stacked" --model "$model" --threads "$threads" --force \
    --score-threshold 0.5 "${rig[@]}" "${extra[@]}" --json "$out/oakd-detections.json" | tee "$out/oakd.txt" | tail -3
echo "== real OAK-D pairs at the model's own score threshold (drawn)"
"$odisp" detect "$out/oakd-stacked" --model "$model" --threads "$threads" --force \
    "${rig[@]}" "${extra[@]}" --draw "$out/oakd-drawn" --json "$out/oakd-detections-default.json" \
    | tee "$out/oakd-default.txt" | grep '^score threshold' | cut -c1-40
tail -3 "$out/oakd-default.txt"

summary() { # one line of figures from an `odisp eval --json` report
    python3 - "$1" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
rb = d["recall_by_height"]
tall = [rb[k] for k in ("32-64", "64+") if k in rb]
gt = sum(b["gt"] for b in tall)
r32 = sum(b["tp"] for b in tall) / gt if gt else float("nan")
line = (f"score >= {d['score_threshold']:g}: "
        f"precision {100 * d['precision']:.1f} %, recall {100 * d['recall']:.1f} % "
        f"(objects >= 32 px: {100 * r32:.1f} %), mAP {100 * d['map']:.1f} %, "
        f"mean |dx error| {d['disparity']['mean_abs_error']:.2f} px, "
        f"within 3 px {100 * d['disparity']['within_3px']:.1f} %")
for p in d.get("shift_probe") or []:
    line += f"; shift probe k = {p['k']:g}: {p['mean_abs_deviation']:.2f} px"
print(line)
PY
}

echo "== held-out synthetic style (heldout, seed 9101, 120 pairs)"
[ -d "$out/heldout-test" ] || "$odisp" synth --out "$out/heldout-test" --count 120 --seed 9101 \
    --style heldout --val-fraction 0 --test-fraction 1 >/dev/null
"$odisp" eval --data "$out/heldout-test" --split test --model "$model" --threads "$threads" "${extra[@]}" --json \
    > "$out/heldout-eval.json"
summary "$out/heldout-eval.json"

echo "== in-world test split (street, seed 9001, 200 pairs), shift probe k = 20, 40, 60"
[ -d "$out/synth-test" ] || "$odisp" synth --out "$out/synth-test" --count 200 --seed 9001 \
    --val-fraction 0 --test-fraction 1 >/dev/null
"$odisp" eval --data "$out/synth-test" --split test --model "$model" --threads "$threads" "${extra[@]}" \
    --shift-probe 20,40,60 --json > "$out/synth-test-eval.json"
summary "$out/synth-test-eval.json"

echo "== mixed rigs (street, seed 9201, 200 pairs: rectified, and misaligned up to dy 2 px)"
[ -d "$out/rigs-test" ] || "$odisp" synth --out "$out/rigs-test" --count 200 --seed 9201 \
    --rig rectified:0 --rig misaligned:2 --val-fraction 0 --test-fraction 1 >/dev/null
"$odisp" eval --data "$out/rigs-test" --split test --model "$model" --threads "$threads" "${extra[@]}" --json \
    > "$out/rigs-eval.json"
python3 - "$out/rigs-eval.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
for name, r in d["per_rig"].items():
    print(f"{name}: {r['images']} pairs, precision {100 * r['precision']:.1f} %, "
          f"recall {100 * r['recall']:.1f} %, mean |dx error| {r['disparity']['mean_abs_error']:.2f} px, "
          f"mean |dy error| {r['disparity']['mean_abs_dy_error']:.2f} px")
PY
