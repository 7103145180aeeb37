#!/usr/bin/env bash
# Reproduce the shipped default model (assets/default_model.pt) and its model card, end to end:
#   1. unpack SeG from ../shared/data (CGVU_SHARED_DATA) and build the speech+motion corpus,
#   2. train the default model (100 epochs; ~35 min on 2 CPU cores; resumable: rerun to continue),
#   3. train the Fig. 4 ablations and the anti-drift comparison (scripts/train_ablations.sh),
#   4. write assets/default_model.pt and assets/MODEL_CARD.md (scripts/ship_default_model.py).
# Usage: bash scripts/train_default.sh [WORK_DIR]   (default WORK_DIR: .cache; runs go to runs/)
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-.cache}
py=.venv/bin/python
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}  # one thread per process: faster on 2 busy cores
seg=$($py -c "from cgvu import paths; print(paths.seg_dir())")
[[ -f $work/corpus_seg/build_report.json ]] || $py -m cgvu build-corpus seg "$seg" "$work/corpus_seg"
resume=(); [[ -f runs/default/checkpoint.pt ]] && resume=(--resume)
$py -m cgvu train "$work/corpus_seg" --out runs/default --epochs 100 "${resume[@]}"
bash scripts/train_ablations.sh "$work/corpus_seg" runs/ablations
$py scripts/ship_default_model.py runs/default runs/ablations
