#!/usr/bin/env bash
# `make demo`: the main job on the embedded default data, from a fresh clone, on the CPU.
# Synthesise an easy Occlusion-layout dataset, train φ=0 with the `cpu-demo` recipe (a fixed number
# of steps, with evaluation), evaluate, run inference on the test images and export a SavedModel.
# The evaluation also writes the BOP19 results file of the same test images: the dataset is
# synthesised a second time in the BOP layout with the same seed, which gives identical images,
# objects and poses (plus depth, for VSD), and scored with the BOP19 average recall.
set -euo pipefail
PY="$1"; OUT="$2"
DATA="$OUT/dataset"; SNAP="$OUT/snapshots"
mkdir -p "$OUT"
start=$(date +%s)
# The same numbers on every machine: the demo trains for a fixed number of steps (never a time
# budget), on 2 threads, with oneDNN's kernels capped at AVX2 (which every x86-64 CPU the demo
# targets has), so that an AVX-512/AMX CPU runs the same arithmetic as an AVX2-only one.
export TF_NUM_INTRAOP_THREADS="${TF_NUM_INTRAOP_THREADS:-2}" TF_NUM_INTEROP_THREADS="${TF_NUM_INTEROP_THREADS:-2}"
export ONEDNN_MAX_CPU_ISA="${ONEDNN_MAX_CPU_ISA:-AVX2}"
step_start=$start
elapsed() { local now; now=$(date +%s); echo "   ($((now - step_start)) s)"; step_start=$now; }

echo "== 1/5 synthesise the dataset"
rm -rf "$DATA"
# Easy on purpose: rotations within 20° of an upright view, depths 390-410 mm, no forced occlusion.
# 940 training and 60 test images: training sees each training image about once, where 270 images
# seen three times each were learned by heart (docs/benchmarks.md); synthesis takes seconds.
# The same dataset in the BOP layout (same seed and options: the same images, objects and poses),
# written alongside on the second core (synthesis is single-threaded).
SCENES=(--num-objects 3 --num-images 1000 --seed 0 --train-fraction 0.94 --width 320 --height 240
        --min-depth 390 --max-depth 410 --occlusion 0 --max-rotation-deg 20)
BOP_DATA="$OUT/dataset_bop"
rm -rf "$BOP_DATA"
"$PY" synthesize.py --out "$BOP_DATA" --layout bop "${SCENES[@]}" --quiet &
bop_synthesis=$!
"$PY" synthesize.py --out "$DATA" --layout occlusion "${SCENES[@]}"
wait "$bop_synthesis"

elapsed
echo "== 2/5 train φ=0 (recipe cpu-demo: 5 epochs of 100 steps of 2 images, evaluated after each)"
"$PY" train.py --recipe cpu-demo --seed 0 --verbose 2 --snapshot-path "$SNAP" --overwrite \
    --tensorboard-dir "$OUT/tensorboard" --validation-image-save-path "$OUT/validation_images" \
    occlusion "$DATA"
WEIGHTS=$(ls "$SNAP"/phi_0_occlusion_best_*.weights.h5 | head -n 1)

elapsed
echo "== 3/5 evaluate, with 4/5 inference on the test images alongside (its log follows)"
# Inference reads only the weights and the test images, so it runs beside the evaluation: much of
# each command's time is single-threaded start-up (imports, building and tracing the model).
TEST_IMAGES="$OUT/test_images"
rm -rf "$TEST_IMAGES"; mkdir -p "$TEST_IMAGES"
while read -r id; do cp "$DATA/data/02/rgb/$id.png" "$TEST_IMAGES/"; done < "$DATA/data/02/test.txt"
"$PY" inference.py --weights "$WEIGHTS" --input "$TEST_IMAGES" \
    --camera-file "$DATA/data/02/info.yml" --models-info "$DATA/models/models_info.yml" \
    --output "$OUT/inference" --no-progress > "$OUT/inference.log" 2>&1 &
inference=$!
# One evaluation of the test split, on the BOP copy of the dataset (the same images and poses, so the
# same ADD(-S) as on the Occlusion layout): every metric to evaluation.json, the ADD(-S) curve, and
# the BOP19 results file (ADD(-S) and AR are printed). Then the file is scored on its own, as any
# method's would be.
BOP_DIR="$OUT/bop"
"$PY" evaluate.py --weights "$WEIGHTS" --no-progress --output "$OUT/evaluation.json" \
    --plot "$OUT/add_curve.png" --bop-results "$BOP_DIR/" bop "$BOP_DATA" --test-split test
"$PY" evaluate.py --score-bop-results "$BOP_DIR/efficientpose_datasetbop-test.csv" \
    bop "$BOP_DATA" --test-split test --output "$BOP_DIR/scores.json"
status=0; wait "$inference" || status=$?
echo "-- inference.py (log: $OUT/inference.log)"
cat "$OUT/inference.log"
[ "$status" -eq 0 ] || { echo "inference.py failed (exit $status)" >&2; exit "$status"; }

elapsed
echo "== 5/5 export a SavedModel"
# The export check compares the SavedModel with Keras on a test image (objects in view).
"$PY" export.py --weights "$WEIGHTS" --format saved_model --output "$OUT/saved_model" \
    --verify-image "$TEST_IMAGES/$(head -n 1 "$DATA/data/02/test.txt").png"
elapsed
end=$(date +%s)
cat <<SUMMARY

make demo finished in $((end - start)) s. Outputs:
  dataset            $DATA
  checkpoints, log   $SNAP (training_log.csv, training_info.json, $(basename "$WEIGHTS"))
  TensorBoard        $OUT/tensorboard
  validation images  $OUT/validation_images
  evaluation         $OUT/evaluation.json, ADD(-S) curve $OUT/add_curve.png
  BOP19              $OUT/bop/efficientpose_datasetbop-test.csv (results), $OUT/bop/scores.json (AR)
  annotated images   $OUT/inference (annotated/, detections.jsonl) of $TEST_IMAGES
  SavedModel         $OUT/saved_model
SUMMARY
