#!/usr/bin/env bash
# The walk-through of docs/custom_objects.md, command for command: your PLY models -> a synthetic
# BOP dataset -> training -> ADD(-S) and BOP19 evaluation -> inference on photos -> export.
#
#   bash scripts/custom_objects.sh PYTHON OUT_DIR [MODELS_DIR]
#
# The defaults are the tiny scale that tests/e2e/test_custom_objects.py runs in CI (2 LM-O models,
# 24 images, 3 training steps at input 128): it checks that the commands work, not that the model
# learns. For a real run set NUM_IMAGES=2000 TRAIN_SCALE="" (the cpu-demo recipe alone) or see the
# GPU recipe in the document.
set -euo pipefail
PY="$1"; OUT="$2"
MODELS="${3:-../shared/data/lmo_sample/bop/models}"
OBJECT_IDS="${OBJECT_IDS:-1,9}"
NUM_IMAGES="${NUM_IMAGES:-24}"
# --run-eagerly: three steps do not repay the minute that compiling the training graph takes.
TRAIN_SCALE="${TRAIN_SCALE:---input-size 128 --batch-size 2 --epochs 1 --steps 3 --no-evaluation --run-eagerly}"
# Your camera's intrinsics fx,fy,cx,cy in pixels (here Linemod's, the camera of the LM-O models).
CAMERA="${CAMERA:-572.4114,573.57043,325.2611,242.04899}"
DATA="$OUT/dataset"; SNAP="$OUT/snapshots"
mkdir -p "$OUT"
stage() { echo "== $1 (${SECONDS}s so far)"; }

stage "1/6 render the models into a BOP dataset"
rm -rf "$DATA"
"$PY" synthesize.py --out "$DATA" --models "$MODELS" --object-ids "$OBJECT_IDS" \
    --num-images "$NUM_IMAGES" --camera "$CAMERA" --width 640 --height 480 \
    --train-fraction 0.9 --max-rotation-deg 30 --lighting varied --blur 1.0 --noise 2 --quiet

stage "2/6 look at what the network will be fed"
"$PY" debug.py --out "$OUT/debug" --num-images 2 bop "$DATA"

stage "3/6 train"
# shellcheck disable=SC2086  # TRAIN_SCALE is a list of options
"$PY" train.py --recipe cpu-demo --seed 0 --snapshot-path "$SNAP" --overwrite --tensorboard-dir "" $TRAIN_SCALE \
    bop "$DATA"
WEIGHTS=$(ls "$SNAP"/phi_0_bop_best_*.weights.h5 2>/dev/null | head -n 1 || true)
WEIGHTS="${WEIGHTS:-$SNAP/last.weights.h5}"

stage "4/6 evaluate: ADD(-S) and the BOP19 average recall on the test split"
"$PY" evaluate.py --weights "$WEIGHTS" --no-progress --output "$OUT/evaluation.json" \
    --bop-results "$OUT/bop/" bop "$DATA" --test-split test

stage "5/6 inference on photos (here: two rendered test images)"
PHOTOS="$OUT/photos"
rm -rf "$PHOTOS"; mkdir -p "$PHOTOS"
ls "$DATA"/test/000000/rgb/*.png | head -n 2 | xargs -I{} cp {} "$PHOTOS/"
"$PY" inference.py --weights "$WEIGHTS" --input "$PHOTOS" --camera "$CAMERA" \
    --models-info "$DATA/models/models_info.json" --output "$OUT/inference" --no-progress

stage "6/6 export a SavedModel"
"$PY" export.py --weights "$WEIGHTS" --format saved_model --output "$OUT/saved_model"

echo "custom objects walk-through done in ${SECONDS}s: $OUT"
