#!/usr/bin/env bash
# The walk-through of docs/custom_objects.md, command for command: your PLY models -> a synthetic
# BOP dataset -> training -> ADD(-S) and BOP19 evaluation -> inference on photos -> export.
#
#   [SCALE=ci|demo] [OBJECT_IDS=1,5,6] [REAL_DATA=BOP_DIR] bash scripts/custom_objects.sh PYTHON OUT_DIR [MODELS_DIR]
#
# SCALE=ci (the default) is the tiny scale that tests/e2e/test_custom_objects.py runs in CI (2 LM-O
# models, 24 images, 3 training steps at input 128): it checks that the commands work, not that the
# model learns. SCALE=demo learns 3 models on 2 CPU cores (docs/custom_objects.md, "Demo scale"):
# 2100 images (2000 training) of a 320x240 centre crop of the LM-O camera at 600-800 mm, within 30°
# of a canonical view, and the `cpu-custom` recipe (2800 steps of 2 images at input 256, bounded by
# steps).
# REAL_DATA=DIR (a BOP folder with the same object ids, e.g. ../shared/data/lmo_sample/bop) also
# evaluates the model on those real images, restricted to OBJECT_IDS, into OUT/evaluation_real.json.
# Any variable below can be set to override the scale's value.
set -euo pipefail
PY="$1"; OUT="$2"
MODELS="${3:-../shared/data/lmo_sample/bop/models}"
SCALE="${SCALE:-ci}"
# Your camera's intrinsics fx,fy,cx,cy in pixels (here Linemod's, the camera of the LM-O models).
LMO_CAMERA="572.4114,573.57043,325.2611,242.04899"
case "$SCALE" in
  ci)
    OBJECT_IDS="${OBJECT_IDS:-1,9}"
    NUM_IMAGES="${NUM_IMAGES:-24}"
    RENDER="${RENDER:---width 640 --height 480 --train-fraction 0.9 --max-rotation-deg 30}"
    CAMERA="${CAMERA:-$LMO_CAMERA}"
    # --run-eagerly: three steps do not repay the minute that compiling the training graph takes.
    RECIPE="${RECIPE:-cpu-demo}"
    TRAIN_SCALE="${TRAIN_SCALE:---input-size 128 --batch-size 2 --epochs 1 --steps 3 --no-evaluation --run-eagerly}"
    REAL_INPUT_SIZE="${REAL_INPUT_SIZE:-128}"  # the training input size
    ;;
  demo)
    OBJECT_IDS="${OBJECT_IDS:-1,5,6}"
    NUM_IMAGES="${NUM_IMAGES:-2100}"
    # A 320x240 centre crop of the LM-O camera (same focal length, principal point moved with the
    # crop): objects as large in pixels as in LM-O's 640x480 images, in a quarter of the pixels.
    # At input 256 (a 0.8 scale) the ape is 45-60 px, above the 32 px smallest anchor.
    CAMERA="${CAMERA:-572.4114,573.57043,165.2611,122.04899}"
    RENDER="${RENDER:---width 320 --height 240 --train-fraction 0.9524 --min-depth 600 --max-depth 800 --max-rotation-deg 30 --occlusion 0}"
    RECIPE="${RECIPE:-cpu-custom}"
    TRAIN_SCALE="${TRAIN_SCALE:-}"
    # The real 640x480 images at input 512: the same 0.8 scale, so objects at a given depth have the
    # size in the network input that they had in training (the depth is read from that size).
    REAL_INPUT_SIZE="${REAL_INPUT_SIZE:-512}"
    ;;
  *) echo "SCALE must be ci or demo, not '$SCALE'" >&2; exit 2 ;;
esac
DATA="$OUT/dataset"; SNAP="$OUT/snapshots"
mkdir -p "$OUT"
stage() { echo "== $1 (${SECONDS}s so far)"; }

stage "1/6 render the models into a BOP dataset"
rm -rf "$DATA"
"$PY" synthesize.py --out "$DATA" --models "$MODELS" --object-ids "$OBJECT_IDS" \
    --num-images "$NUM_IMAGES" --camera "$CAMERA" $RENDER --seed 0 \
    --lighting varied --blur 1.0 --noise 2 --quiet

stage "2/6 look at what the network will be fed"
"$PY" debug.py --out "$OUT/debug" --num-images 2 bop "$DATA"

stage "3/6 train"
# shellcheck disable=SC2086  # TRAIN_SCALE is a list of options
"$PY" train.py --recipe "$RECIPE" --seed 0 --verbose 2 --snapshot-path "$SNAP" --overwrite --tensorboard-dir "" $TRAIN_SCALE \
    bop "$DATA"
WEIGHTS=$(ls "$SNAP"/phi_0_bop_best_*.weights.h5 2>/dev/null | head -n 1 || true)
WEIGHTS="${WEIGHTS:-$SNAP/last.weights.h5}"

stage "4/6 evaluate: ADD(-S) and the BOP19 average recall on the test split"
"$PY" evaluate.py --weights "$WEIGHTS" --no-progress --output "$OUT/evaluation.json" \
    --bop-results "$OUT/bop/" bop "$DATA" --test-split test
if [ -n "${REAL_DATA:-}" ]; then
  stage "4b/6 evaluate on the real images of REAL_DATA (objects $OBJECT_IDS only)"
  "$PY" evaluate.py --weights "$WEIGHTS" --no-progress --input-size "$REAL_INPUT_SIZE" \
      --output "$OUT/evaluation_real.json" --bop-results "$OUT/bop_real/" \
      bop "$REAL_DATA" --test-split test --object-ids "$OBJECT_IDS"
fi

stage "5/6 inference on photos (here: two rendered test images)"
PHOTOS="$OUT/photos"
rm -rf "$PHOTOS"; mkdir -p "$PHOTOS"
ls "$DATA"/test/000000/rgb/*.png | head -n 2 | xargs -I{} cp {} "$PHOTOS/"
"$PY" inference.py --weights "$WEIGHTS" --input "$PHOTOS" --camera "$CAMERA" \
    --models-info "$DATA/models/models_info.json" --output "$OUT/inference" --no-progress

stage "6/6 export a SavedModel"
"$PY" export.py --weights "$WEIGHTS" --format saved_model --output "$OUT/saved_model" \
    --verify-image "$(ls "$PHOTOS"/*.png | head -n 1)"

echo "custom objects walk-through done in ${SECONDS}s: $OUT"
