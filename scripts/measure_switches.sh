#!/usr/bin/env bash
# The default model's switch measurements (the model card's "Each switch measured" table), end to end:
#   1. train every training-recipe candidate: the `default` configuration with one or two switches
#      changed, the same data and budget (resumable: rerun to continue; about 15 min per run on one
#      core, two at a time, 35 runs: about 5.5 hours on 2 cores; a run with a model.pt is kept),
#   2. make the sampling-time variants of the default model (scripts/model_variant.py), and give
#      every candidate the shipped model's sampling-time settings (smoothing, its weight, the
#      sampling temperature, the noise blend), so only the switch differs,
#   3. evaluate all of them on the validation split in one run (WORK/eval_switches).
# Usage: bash scripts/measure_switches.sh [WORK_DIR]   (after scripts/train_default.sh, which trains
# WORK/runs/default; then `scripts/ship_models.py WORK` puts the table in the card). Set V1=FILE to add
# a cgvu 0.1 model file as a row (that code is gone: its runs cannot be retrained here).
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-$HOME/cgvu-work}
py=.venv/bin/python
R=$work/runs
S=$work/variants
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
mkdir -p "$S"
train() {  # NAME KEY=VALUE...: the default configuration with these fields changed
  local name=$1
  shift
  [[ -f $R/$name/model.pt ]] && return 0
  local resume=()
  [[ -f $R/$name/checkpoint.pt ]] && resume=(--resume)
  $py -m cgvu train "$work/corpus_seg" --out "$R/$name" --config default --set "$@" --cache-dir "$work/cache" "${resume[@]}" \
    > "$R/$name.log" 2>&1
}
# Older rows keep the recipe they were measured against: SEQ is the default before parallel
# scheduled sampling (the window rolled out frame by frame; rows "sequential ..."), PREV the one
# before that (40 epochs, no phrase vectors, frame by frame; rows "previous ...").
SEQ="train.sched_sampling_passes=0"
PREV="$SEQ model.phrase_features=false train.epochs=40 train.sched_sampling_warmup=0.3"
pairs=(
  "pss2_ema999_s0 train.ema_decay=0.999"
  "pss2_ema999_s1 train.ema_decay=0.999 train.seed=1"
  "pss2_bf16_s0 train.bf16=true"
  "pss2_bf16_s1 train.bf16=true train.seed=1"
  "pss2_bf16_f30_s0 train.bf16=true model.future_frames=30"
  "pss2_bf16_f30_s1 train.bf16=true model.future_frames=30 train.seed=1"
  "phr_e80_pss2_s1 train.seed=1"
  "phr_e80_pss2_s2 train.seed=2"
  "pss2_acc1 train.lambda_acceleration=1"
  "pss2_acc3 train.lambda_acceleration=3"
  "phr_e80_pss2 train.seed=0"
  "pss2_fused train.fused_optimizer=true"
  "phr_e80_pss1 train.sched_sampling_passes=1"
  "phr_e80_pss1_s1 train.sched_sampling_passes=1 train.seed=1"
  "pss2_mrec model.mel_norm=recording"
  "phr_e160_pss2 train.epochs=160 train.sched_sampling_warmup=0.075"
  "wctx40_phr_e80 $SEQ"
  "wctx40_phr_e80_s1 $SEQ train.seed=1"
  "phr_e160 $SEQ train.epochs=160 train.sched_sampling_warmup=0.075"
  "phr_e160_s1 $SEQ train.epochs=160 train.sched_sampling_warmup=0.075 train.seed=1"
  "wctx40_e80 $SEQ model.phrase_features=false"
  "wctx40 $PREV"
  "wctx40_s1 $PREV train.seed=1"
  "wctx40_phr $SEQ train.epochs=40 train.sched_sampling_warmup=0.3"
  "wctx40_phr_s1 $SEQ train.epochs=40 train.sched_sampling_warmup=0.3 train.seed=1"
  "default_nowctx $PREV model.word_context=0"
  "wctx20 $PREV model.word_context=20"
  "wctx80 $PREV model.word_context=80"
  "default_s1 $PREV model.word_context=0 train.seed=1"
  "wctx40_free $PREV train.rollout=40 train.sched_sampling_max=0.9"
  "wctx40_lr2e4 $PREV train.lr_g=2e-4 train.lr_d=4e-5"
  "wctx40_lr5e4 $PREV train.lr_g=5e-4 train.lr_d=1e-4"
  "wctx40_h512 $PREV model.hidden=512"
  "wctx40_gan10 $PREV train.lambda_gan=0.1"
  "recipe_a $PREV model.word_context=0 train.rollout=10 train.sched_sampling_max=0 train.epochs=39"
  "recipe_b $PREV model.word_context=0 train.rollout=10 train.sched_sampling_max=0 train.past_noise_std=0.5 train.past_dropout=0.5"
  "nowctx_e100 $PREV model.word_context=0 train.epochs=100 train.sched_sampling_warmup=0.12"
  "wctx40_f30 $PREV model.future_frames=30"
  "wctx40_f40 $PREV model.future_frames=40"
  "wctx40_drop3 $PREV train.past_dropout=0.3"
  "wctx40_vel2 $PREV train.lambda_velocity=2.0"
)
for ((i = 0; i < ${#pairs[@]}; i += 2)); do
  # shellcheck disable=SC2086  # each entry is NAME KEY=VALUE...
  train ${pairs[i]} &
  if ((i + 1 < ${#pairs[@]})); then train ${pairs[i + 1]} & fi
  wait
done
# the shipped model's sampling-time settings, given to every candidate
read -r -a inf < <($py -c "from cgvu.config import SAMPLING_ONLY_FIELDS as F, preset; m = preset('default').model
print(*(f'model.{f}={getattr(m, f)}' for f in F))")
v() { $py scripts/model_variant.py "$@"; }
v "$R/default/model.pt" "$S/hold1.pt" model.noise_hold=1 model.noise_blend=0
v "$R/default/model.pt" "$S/no_blend.pt" model.noise_blend=0
v "$R/default/model.pt" "$S/blend3.pt" model.noise_blend=3
v "$R/default/model.pt" "$S/blend8.pt" model.noise_blend=8
v "$R/default/model.pt" "$S/sampling_s10.pt" model.noise_blend=0 model.smoothing_weight=0.14
v "$R/default/model.pt" "$S/eq11_printed.pt" model.smoothing=alternate model.smoothing_weight=0.25
v "$R/default/model.pt" "$S/every_frame.pt" model.smoothing=every_frame model.smoothing_weight=0.25
v "$R/default/model.pt" "$S/temp_trained.pt" model.sample_temperature=0
v "$R/default/model.pt" "$S/paper_sampling.pt" model.smoothing=alternate model.smoothing_weight=0.25 model.sample_temperature=0 \
  model.noise_blend=0
for p in "${pairs[@]}"; do
  n=${p%% *}
  v "$R/$n/model.pt" "$S/$n.pt" "${inf[@]}"
done
# the paper's configuration after 40 epochs (a fresh draw every frame: nothing to blend)
v "$R/ablations/srrfc_gan/model.pt" "$S/paper_e40.pt" "${inf[@]}" model.noise_blend=0
extra=()
[[ -n ${V1:-} ]] && extra=("cgvu 0.1 default, 100 ep=$V1")
$py -m cgvu evaluate "$work/corpus_seg" --split val --cache-dir "$work/cache" --checkpoint "$R/default/model.pt" \
  --ablations "noise held 1 frame=$S/hold1.pt" "a new draw in one frame (no noise blend)=$S/no_blend.pt" \
  "noise blend 3 frames=$S/blend3.pt" "noise blend 8 frames=$S/blend8.pt" \
  "no noise blend, eq. 11 weight 0.14 (the previous default's sampling)=$S/sampling_s10.pt" \
  "eq. 11 as printed (every 2nd frame, 0.25 / 0.5 / 0.25)=$S/eq11_printed.pt" \
  "eq. 11's weights on every frame=$S/every_frame.pt" "sampling temperature 0.5 (the trained one)=$S/temp_trained.pt" \
  "the paper's sampling: eq. 11 as printed, temperature 0.5, no blend=$S/paper_sampling.pt" \
  "speech normalised per recording (mel_norm)=$S/pss2_mrec.pt" \
  "this recipe, training seed 1=$S/phr_e80_pss2_s1.pt" "this recipe, training seed 2=$S/phr_e80_pss2_s2.pt" \
  "this recipe, a second run (other float rounding)=$S/phr_e80_pss2.pt" \
  "acceleration loss weight 1 (train.lambda_acceleration)=$S/pss2_acc1.pt" "acceleration loss weight 3=$S/pss2_acc3.pt" \
  "weights averaged over the steps (train.ema_decay 0.999)=$S/pss2_ema999_s0.pt" \
  "weights averaged, training seed 1=$S/pss2_ema999_s1.pt" \
  "products in bfloat16 (train.bf16, 1.4-1.5x faster steps)=$S/pss2_bf16_s0.pt" \
  "products in bfloat16, training seed 1=$S/pss2_bf16_s1.pt" \
  "bfloat16, future 30 frames (1.5 s)=$S/pss2_bf16_f30_s0.pt" "bfloat16, future 30 frames, training seed 1=$S/pss2_bf16_f30_s1.pt" \
  "this recipe with the fused AdamW (train.fused_optimizer, other float rounding)=$S/pss2_fused.pt" \
  "1 parallel pass=$S/phr_e80_pss1.pt" "1 parallel pass, training seed 1=$S/phr_e80_pss1_s1.pt" \
  "160 epochs=$S/phr_e160_pss2.pt" "sequential: frame-by-frame sched. sampling (the previous default)=$S/wctx40_phr_e80.pt" \
  "sequential, training seed 1=$S/wctx40_phr_e80_s1.pt" "sequential, 160 ep=$S/phr_e160.pt" \
  "sequential, 160 ep, training seed 1=$S/phr_e160_s1.pt" "sequential, no phrase vectors, 80 ep=$S/wctx40_e80.pt" \
  "sequential, phrase vectors, 40 ep=$S/wctx40_phr.pt" "sequential, phrase vectors, 40 ep, training seed 1=$S/wctx40_phr_s1.pt" \
  "previous default: no phrase vectors, 40 ep=$S/wctx40.pt" "previous, training seed 1=$S/wctx40_s1.pt" \
  "previous, no word context=$S/default_nowctx.pt" "previous, word context 20 frames=$S/wctx20.pt" \
  "previous, word context 80 frames=$S/wctx80.pt" "previous, no word context, training seed 1=$S/default_s1.pt" \
  "previous + 40-frame rollouts, sched. sampling 0.9=$S/wctx40_free.pt" \
  "previous, lr 2e-4 (G) / 4e-5 (D)=$S/wctx40_lr2e4.pt" "previous, lr 5e-4 (G) / 1e-4 (D)=$S/wctx40_lr5e4.pt" \
  "previous, hidden 512=$S/wctx40_h512.pt" "previous, GAN weight 0.1=$S/wctx40_gan10.pt" \
  "teacher forcing + noise (A), no context, 39 ep=$S/recipe_a.pt" "A + dropout .5, noise .5 (B), 40 ep=$S/recipe_b.pt" \
  "previous, no word context, 100 epochs=$S/nowctx_e100.pt" "previous, future 30 frames (1.5 s)=$S/wctx40_f30.pt" \
  "previous, future 40 frames (2 s)=$S/wctx40_f40.pt" "previous, past-pose dropout 0.3=$S/wctx40_drop3.pt" \
  "previous, velocity loss weight 2=$S/wctx40_vel2.pt" "paper, 40 ep=$S/paper_e40.pt" "${extra[@]}" \
  --out "$work/eval_switches"
