#!/usr/bin/env bash
# Reproduce both shipped models and their model cards, end to end:
#   1. unpack SeG from ../shared/data (CGVU_SHARED_DATA) and build the speech+motion corpus,
#   2. train the default model (--config default) and the paper's configuration (--config paper,
#      500 epochs, about 90 min on one CPU core), both resumable: rerun the script to continue,
#   3. train the Fig. 4 ablations with one shared budget (scripts/train_ablations.sh),
#   4. evaluate on the validation split and write assets/default_model.pt, assets/paper_model.pt
#      and their cards (scripts/ship_models.py).
# The card's table of every switch measured comes from scripts/measure_switches.sh (about 2 more
# hours); run it before this script's last step, or rerun scripts/ship_models.py after it.
# Usage: bash scripts/train_default.sh [WORK_DIR]   (default WORK_DIR: $HOME/cgvu-work; it holds the
# corpus, the feature cache and the runs, outside the work tree so a long run survives a checkout)
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-$HOME/cgvu-work}
py=.venv/bin/python
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}  # one thread per process: two runs share the 2 cores
mkdir -p "$work/runs"
seg=$($py -c "from cgvu import paths; print(paths.seg_dir())")
[[ -f $work/corpus_seg/build_report.json ]] || $py -m cgvu build-corpus seg "$seg" "$work/corpus_seg"
run() {  # NAME CONFIG: train (or resume) a run
  local resume=(); [[ -f $work/runs/$1/checkpoint.pt ]] && resume=(--resume)
  $py -m cgvu train "$work/corpus_seg" --out "$work/runs/$1" --config "$2" --cache-dir "$work/cache" "${resume[@]}"
}
run default default &
run paper paper &
wait
PY=$py bash scripts/train_ablations.sh "$work/corpus_seg" "$work/runs/ablations" "$work/cache"
# choose on validation, report on test (every condition in one run), then ship
$py -m cgvu evaluate "$work/corpus_seg" --split val --cache-dir "$work/cache" --checkpoint "$work/runs/default/model.pt" \
  --ablations paper="$work/runs/paper/model.pt" --temperatures 0.25 0.5 1 2 --out "$work/eval_val"
abl=(); for n in $($py -c "from cgvu.config import FIG4; print(*FIG4)"); do abl+=("$n=$work/runs/ablations/$n/model.pt"); done
$py -m cgvu evaluate "$work/corpus_seg" --split test --cache-dir "$work/cache" --checkpoint "$work/runs/default/model.pt" \
  --ablations paper="$work/runs/paper/model.pt" "${abl[@]}" --temperatures 0.25 0.5 1 2 --out "$work/eval_test"
# the same split with 8 samples: how far apart several samples for one speech are (the card's variety table)
$py -m cgvu evaluate "$work/corpus_seg" --split test --cache-dir "$work/cache" --samples 8 --seed 0 --checkpoint "$work/runs/default/model.pt" \
  --ablations paper="$work/runs/paper/model.pt" --temperatures 0.25 0.5 1 2 --out "$work/eval_test8"
# the same test takes spoken by piper's neural voice (train and validation unchanged): a kind of voice never heard in training
[[ -f $work/corpus_seg_piper/build_report.json ]] || $py -m cgvu build-corpus seg "$seg" "$work/corpus_seg_piper" --test-voice piper:joe
$py -m cgvu evaluate "$work/corpus_seg_piper" --split test --cache-dir "$work/cache" --checkpoint "$work/runs/default/model.pt" \
  --ablations paper="$work/runs/paper/model.pt" --temperatures 0.25 0.5 1 2 --out "$work/eval_test_piper"
# the same test takes recorded in a room over a noise floor (speech as users record it)
[[ -f $work/corpus_seg_testnoise/noise_report.json ]] || $py scripts/noisy_corpus.py "$work/corpus_seg" "$work/corpus_seg_testnoise" --split test --seed 2
$py -m cgvu evaluate "$work/corpus_seg_testnoise" --split test --cache-dir "$work/cache" --checkpoint "$work/runs/default/model.pt" \
  --out "$work/eval_testnoise"
$py scripts/ship_models.py "$work"
