#!/usr/bin/env bash
# The default model's switch measurements (the model card's "Each switch measured" table), end to end:
#   1. train the default configuration with one of its switches set back to the paper's value, for
#      every training-time switch, on the same data and budget (50 epochs), and the default itself
#      with another training seed (how far two runs of one recipe differ; resumable: rerun to
#      continue; 8-17 min per run on one core, two at a time, 12 runs in 6 rounds: 1-1.7 hours on 2
#      cores; a run with a model.pt is kept). Not a row: train.rollout (frames per training window,
#      the discriminator's stack), where the paper is silent: 20 is a decision, not a departure,
#      and the `paper` configuration's 10 is one too,
#   2. make the sampling-time variants of the default model (scripts/model_variant.py: the same
#      weights with one sampling switch set back) and give every trained candidate the default's
#      sampling-time settings (smoothing, its weight and passes, the temperature, the noise blend),
#      so only the switch differs,
#   3. evaluate all of them on the validation split in one run (WORK/eval_switches), and on the
#      held-out espeak-ng voice's validation split too when WORK has that corpus
#      (WORK/eval_switches_valrp; `build-corpus seg --val-voice "en-gb-x-rp+m4@165,40"`).
# Usage: bash scripts/measure_switches.sh [WORK_DIR]   (after scripts/train_default.sh, which trains
# WORK/runs/default; then `scripts/ship_models.py WORK` puts the table in the card).
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-$HOME/cgvu-work}
py=.venv/bin/python
R=$work/runs
S=$work/variants
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
mkdir -p "$S"
[[ -f $R/default/model.pt ]] || { echo "no $R/default/model.pt: run scripts/train_default.sh $work first" >&2; exit 1; }
train() {  # NAME KEY=VALUE...: the default configuration with these fields changed
  local name=$1
  shift
  [[ -f $R/$name/model.pt ]] && return 0
  local resume=()
  [[ -f $R/$name/checkpoint.pt ]] && resume=(--resume)
  $py -m cgvu train "$work/corpus_seg" --out "$R/$name" --config default --set "$@" --cache-dir "$work/cache" "${resume[@]}" \
    >> "$R/$name.log" 2>&1  # appended: a resumed run keeps the log of its first part
}
# NAME | the switch set back to the paper's value (KEY=VALUE...) | the row's label
rows=(
  "sw_past|train.past_dropout=0|reads its past poses (train.past_dropout 0: teacher forcing, as the paper)"
  "sw_lr|train.lr_g=5e-5 train.lr_d=1e-5|the paper's learning rates (5e-5 / 1e-5)"
  "sw_noema|train.ema_decay=0|the last step's weights (no average over the steps)"
  "sw_noaug|train.audio_offset_std=0 train.audio_noise_std=0|no speech augmentation"
  "sw_noroom|train.audio_room=0|no simulated rooms (train.audio_room 0)"
  "sw_novel|train.lambda_velocity=0|no velocity loss"
  "sw_hold1|model.noise_hold=1 model.noise_blend=0|a fresh Gumbel draw every frame (noise_hold 1)"
  "sw_entropy|train.entropy=per_alpha|the entropy of each alpha (eq. 9 as printed)"
  "sw_wctx0|model.word_context=0|no past words (future words only)"
  "sw_gumbel|model.temperature_mode=gumbel|the temperature on the Gumbel-softmax (eq. 4), not on the draw"
  "sw_nophrase|model.phrase_features=false|no phrase vectors"
  "sw_seed1|train.seed=1|this recipe, training seed 1 (the spread of two runs)"
)
for ((i = 0; i < ${#rows[@]}; i += 2)); do
  pids=() names=()
  IFS='|' read -r n1 s1 _ <<< "${rows[i]}"
  # shellcheck disable=SC2086  # KEY=VALUE... are separate words
  train "$n1" $s1 &
  pids+=($!) names+=("$n1")
  if ((i + 1 < ${#rows[@]})); then
    IFS='|' read -r n2 s2 _ <<< "${rows[i + 1]}"
    # shellcheck disable=SC2086
    train "$n2" $s2 &
    pids+=($!) names+=("$n2")
  fi
  for k in "${!pids[@]}"; do  # a bare `wait` would hide a failed run until its model file is missing
    wait "${pids[k]}" || { echo "training ${names[k]} failed: see $R/${names[k]}.log (rerun to resume)" >&2; exit 1; }
  done
done
# the default's sampling-time settings, given to every trained candidate; a run's own sampling-time
# switch is passed after them and wins (noise_hold 1 keeps its value and leaves nothing to blend)
read -r -a inf < <($py -c "from cgvu.config import SAMPLING_ONLY_FIELDS as F, preset; m = preset('default').model
print(*(f'model.{f}={getattr(m, f)}' for f in F))")
v() { $py scripts/model_variant.py "$@"; }
D=$R/default/model.pt
v "$D" "$S/sw_smooth1.pt" model.smoothing_passes=1
v "$D" "$S/sw_eq11.pt" model.smoothing=alternate model.smoothing_passes=1
v "$D" "$S/sw_temp.pt" model.sample_temperature=0
v "$D" "$S/sw_blend0.pt" model.noise_blend=0
v "$D" "$S/sw_sampling.pt" model.smoothing=alternate model.smoothing_passes=1 model.sample_temperature=0 model.noise_blend=0
ablations=(
  "eq. 11 once (its weights on every frame, 1 pass, not 3)=$S/sw_smooth1.pt"
  "eq. 11 as printed (frames 2, 4, 6, ..., once)=$S/sw_eq11.pt"
  "the trained temperature 0.5 (not 1.25)=$S/sw_temp.pt"
  "a new draw in one frame (no noise blend)=$S/sw_blend0.pt"
  "the paper's sampling (eq. 11 as printed, T 0.5, no blend)=$S/sw_sampling.pt"
)
# the fields model_variant.py may change (its INFERENCE_FIELDS)
read -r -a sampling_fields < <(PYTHONPATH=scripts $py -c "from model_variant import INFERENCE_FIELDS as F; print(*sorted(F))")
for row in "${rows[@]}"; do
  IFS='|' read -r n s label <<< "$row"
  own=()
  for kv in $s; do [[ " ${sampling_fields[*]} " == *" ${kv%%=*} "* ]] && own+=("$kv"); done
  v "$R/$n/model.pt" "$S/$n.pt" "${inf[@]}" "${own[@]}"
  ablations+=("$label=$S/$n.pt")
done
$py -m cgvu evaluate "$work/corpus_seg" --split val --cache-dir "$work/cache" --checkpoint "$D" \
  --ablations "${ablations[@]}" --out "$work/eval_switches"
if [[ -d $work/corpus_seg_valrp ]]; then
  $py -m cgvu evaluate "$work/corpus_seg_valrp" --split val --cache-dir "$work/cache" --checkpoint "$D" \
    --ablations "${ablations[@]}" --out "$work/eval_switches_valrp"
fi
