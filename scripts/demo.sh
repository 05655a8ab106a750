#!/usr/bin/env bash
# `make demo`: the main job on the embedded default data, from a fresh clone.
set -euo pipefail
PY="$1"; OUT="$2"
mkdir -p "$OUT"
"$PY" synthesize.py --out "$OUT/dataset" --layout occlusion --num-objects 3 --num-images 40 --seed 0
echo "dataset: $OUT/dataset"
