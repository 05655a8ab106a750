#!/usr/bin/env bash
# The GPU check, one command to run whenever a GPU machine is at hand (issue 15):
#
#   bash scripts/gpu_check.sh [OUT_DIR] [--dry-run]
#
# Writes OUT_DIR/gpu_check.json (default OUT_DIR: gpu_check_output) and OUT_DIR/gpu_check.log:
# Table 5 on the GPU (φ=0 end to end, Keras and SavedModel, 1 and 8 objects, with and without the
# pose heads), φ=0 training steps/s at 512 with batch 1 and 8, mixed_float16 off and on, the peak
# GPU memory of each, and whether XLA compiles the loss and a training step. It stops after
# GPU_CHECK_TIMEOUT seconds (default 480, the 8-minute budget); the JSON keeps every section
# finished by then. Without a GPU it runs a toy dry mode (φ=0 at 128, 2 steps) that CI runs
# (tests/e2e/test_gpu_check.py). PYTHON picks the interpreter (default: .venv/bin/python).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-.venv/bin/python}"
[ -x "$PY" ] || PY=python3
OUT="${1:-gpu_check_output}"
shift || true
mkdir -p "$OUT"
export TF_CPP_MIN_LOG_LEVEL="${TF_CPP_MIN_LOG_LEVEL:-2}"
status=0
timeout "${GPU_CHECK_TIMEOUT:-480}" "$PY" tests/bench/gpu_check.py --output "$OUT/gpu_check.json" "$@" \
    > "$OUT/gpu_check.log" 2>&1 || status=$?
tail -n 20 "$OUT/gpu_check.log"
if [ "$status" -eq 124 ]; then
    echo "gpu_check: stopped after ${GPU_CHECK_TIMEOUT:-480} s; $OUT/gpu_check.json has the sections finished by then" >&2
fi
exit "$status"
