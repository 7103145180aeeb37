#!/usr/bin/env bash
# The paper's Fig. 4 conditions, as the paper defines them, each a named configuration of
# cgvu.config.PRESETS, all trained with the same budget (ABLATION_EPOCHS, default 40 epochs of one
# pass over the training frames each) on the same corpus:
#   fc_relu         plain FC stack, ReLU, no GAN        fc_sine   plain FC stack, sine, no GAN
#   sr_no_residual  SRRFC without residual, no GAN      srrfc     SRRFC, no GAN
#   srrfc_gan       SRRFC + GAN (the paper's configuration)
# The first E epochs of a longer paper run are exactly an E-epoch srrfc_gan run (the temperature
# schedule depends on the epoch only), so a paper run's snapshot at epoch E may stand in for it.
# Usage: scripts/train_ablations.sh CORPUS_DIR RUNS_DIR [CACHE_DIR]  (resumable: finished runs are skipped)
set -euo pipefail
corpus=${1:?corpus folder}; runs=${2:?runs folder}; cache=${3:-}
epochs=${ABLATION_EPOCHS:-40}
cache_args=(); [[ -n $cache ]] && cache_args=(--cache-dir "$cache")
py=${PY:-.venv/bin/python}
for name in $($py -c "from cgvu.config import FIG4; print(*FIG4)"); do  # the one list of Fig. 4 conditions
  out="$runs/$name"
  if [[ -f $out/model.pt ]] && $py -c "import csv,sys; r=list(csv.DictReader(open('$out/losses.csv'))); sys.exit(0 if len(r)>=$epochs else 1)" 2>/dev/null; then
    echo "$name: done"; continue
  fi
  resume=(); [[ -f $out/checkpoint.pt ]] && resume=(--resume)
  $py -m cgvu train "$corpus" --out "$out" --config "$name" --epochs "$epochs" "${resume[@]}" "${cache_args[@]}"
done
