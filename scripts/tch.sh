#!/usr/bin/env bash
# burn's libtorch backend for odisp: `--device tch` (CPU) and `--device tch:cuda:N` (NVIDIA GPUs).
#
#   bash scripts/tch.sh install      # PyTorch into a virtual environment (a multi-GB download)
#   bash scripts/tch.sh build        # odisp with --features tch into target-tch/ (~12 minutes)
#   bash scripts/tch.sh test         # the tch build's checks: a training step on tch and on flex
#   bash scripts/tch.sh run ARGS...  # the tch build of odisp, e.g. `run train --device tch ...`
#   bash scripts/tch.sh env          # the LD_LIBRARY_PATH line for running target-tch/ by hand
#
# tch 0.22 binds libtorch 2.9; PyPI's torch 2.9.1 builds and runs with its version check bypassed
# (ODISP_TORCH_VERSION=2.9.0 pins the exact version instead). The PyPI wheel carries CUDA, so the
# same build trains on a GPU with `--device tch:cuda:0`. The binary loads libtorch from the
# environment's torch/lib: `run` and `test` put it on LD_LIBRARY_PATH (`bash scripts/tch.sh env`
# prints the line to do the same in a shell). None of this is part of the default build or of
# `bash .ci/run`.
#
# Environment: ODISP_TORCH_VENV (default ~/.cache/odisp/torch-venv), ODISP_TORCH_VERSION (2.9.1).
set -euo pipefail
cd "$(dirname "$0")/.."
venv=${ODISP_TORCH_VENV:-$HOME/.cache/odisp/torch-venv}
version=${ODISP_TORCH_VERSION:-2.9.1}
bin=target-tch/release/odisp

need_venv() {
  [ -x "$venv/bin/python" ] && "$venv/bin/python" -c "import torch" 2>/dev/null || {
    echo "no PyTorch in $venv: run \`bash scripts/tch.sh install\` first (or set ODISP_TORCH_VENV)" >&2
    exit 1
  }
}

torch_lib() {
  "$venv/bin/python" -c "import os, torch; print(os.path.join(os.path.dirname(torch.__file__), 'lib'))"
}

need_bin() {
  [ -x "$bin" ] || { echo "$bin is missing: run \`bash scripts/tch.sh build\` first" >&2; exit 1; }
}

case "${1:-}" in
  install)
    python3 -m venv "$venv"
    "$venv/bin/pip" install "torch==$version" numpy
    "$venv/bin/python" -c "import torch; print('PyTorch', torch.__version__, 'CUDA available:', torch.cuda.is_available())"
    ;;
  build)
    need_venv
    LIBTORCH_USE_PYTORCH=1 LIBTORCH_BYPASS_VERSION_CHECK=1 PATH="$venv/bin:$PATH" \
      CARGO_TARGET_DIR=target-tch cargo build --release --features tch
    echo "built $bin"
    ;;
  env)
    need_venv
    echo "export LD_LIBRARY_PATH=$(torch_lib)\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
    ;;
  test)
    need_venv
    need_bin
    export LD_LIBRARY_PATH="$(torch_lib)${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
    # One timed training step on each backend from the bundled model's weights: both must run
    # and agree on the first step's loss (same weights, same batch) to 1e-3 relative.
    out=$(mktemp -d)
    for dev in cpu tch; do
      "$bin" bench --train --model models/od320.odisp --device "$dev" --iters 1 --warmup 0 \
        --batch 4 --json > "$out/$dev.json"
    done
    "$venv/bin/python" - "$out/cpu.json" "$out/tch.json" <<'PY'
import json, sys
a, b = (json.load(open(p)) for p in sys.argv[1:3])
la, lb = a["losses"][0], b["losses"][0]
rel = abs(la - lb) / abs(la)
print(f"first-step loss: flex {la:.5f}, tch {lb:.5f} (relative difference {rel:.1e})")
print(f"step: flex {a['step']['median_ms']:.0f} ms, tch {b['step']['median_ms']:.0f} ms (batch 4)")
sys.exit(0 if rel < 1e-3 else 1)
PY
    if "$venv/bin/python" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
      "$bin" bench --train --device tch:cuda:0 --iters 5 --warmup 2
    fi
    ;;
  run)
    need_venv
    need_bin
    export LD_LIBRARY_PATH="$(torch_lib)${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
    shift
    exec "$bin" "$@"
    ;;
  *)
    sed -n '2,18p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
    ;;
esac
