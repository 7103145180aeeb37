#!/usr/bin/env bash
# The paper's Fig. 4 conditions plus the anti-drift comparison, trained with identical short
# budgets (25 epochs of 20 steps) on the SeG-built corpus, for the model card and the notebook.
# Usage: scripts/train_ablations.sh CORPUS_DIR RUNS_DIR   (resumable: finished runs are skipped)
set -euo pipefail
corpus=${1:?corpus folder}; runs=${2:?runs folder}
common=(train.epochs=25 train.steps_per_epoch=20)
declare -A conds=(
  [fc_relu]="model.activation=relu model.use_states=false train.use_gan=false"
  [fc_sine]="model.use_states=false train.use_gan=false"
  [sine_states]="train.use_gan=false"
  [full_srgan]=""
  [full_teacher_forcing]="train.sched_sampling_max=0 train.past_noise_std=0"
)
for name in fc_relu fc_sine sine_states full_srgan full_teacher_forcing; do
  out="$runs/$name"
  if [[ -f $out/model.pt ]] && python3 -c "import csv,sys; r=list(csv.DictReader(open('$out/losses.csv'))); sys.exit(0 if len(r)>=25 else 1)" 2>/dev/null; then
    echo "$name: done"; continue
  fi
  resume=(); [[ -f $out/checkpoint.pt ]] && resume=(--resume)
  # shellcheck disable=SC2086
  .venv/bin/python -m cgvu train "$corpus" --out "$out" "${resume[@]}" --set "${common[@]}" ${conds[$name]}
done
