#!/usr/bin/env bash
# Long robustness run: every parser's property test (mutated VOC, KITTI label and calibration
# files, detections JSON, synth styles, training configs, label-server request bodies) with
# CASES cases each (default 1,000,000), in release. `bash .ci/run` runs the same tests with 256
# (128 for training configs). A failure prints the smallest failing input and saves it in
# crates/*/tests/*.proptest-regressions, which every later run replays first: commit that file.
#
#   bash tests/fuzz.sh            # a million cases per test
#   CASES=20000 bash tests/fuzz.sh
set -euo pipefail
cd "$(dirname "$0")/.."
CASES="${CASES:-1000000}"
export PROPTEST_CASES="$CASES"
for t in "odisp-data robustness" "odisp-label robustness" "odisp-net robustness"; do
  set -- $t
  echo "== $1 --test $2, $CASES cases per test"
  start=$(date +%s)
  cargo test --release --locked -p "$1" --test "$2" -- --test-threads 2
  echo "== $1: $(( $(date +%s) - start )) s"
done
