#!/usr/bin/env bash
# Issue 44's screening tables and bar charts, one per PlaNet-100k task, from the committed run folders:
#   bash benchmarks/planet100k_fix_tables.sh
# writes docs/results/planet100k_fixes_<task>{,_last5}.{md,png}: the final evaluation and the mean of the last
# five (`compare --metric eval_return_last_5`; cheetah: last three). A row whose folder is missing is skipped,
# so the script runs while runs are still being added. Each row is one run folder of
# docs/results/planet100k_fix_runs (bf16, one-hot PointNet, 3 frames; its seed_N/config.json holds the
# overrides), docs/results/planet100k_bounds_runs (the bounds) or docs/results/planet100k_runs (the table).
set -euo pipefail
cd "$(dirname "$0")/.."
F=docs/results/planet100k_fix_runs
B=docs/results/planet100k_bounds_runs
P=docs/results/planet100k_runs

table() {  # table OUT_STEM TITLE LAST_K "REFERENCE=VALUE"... -- "NAME=FOLDER"...
  local stem=$1 title=$2 last=$3
  shift 3
  local refs=() rows=()
  while [ "$1" != "--" ]; do refs+=(--reference "$1"); shift; done
  shift
  for row in "$@"; do [ -d "${row##*=}" ] && rows+=("$row"); done
  python -m sb3_pointcloud.experiments.compare "${rows[@]}" "${refs[@]}" --title "$title" \
    --table "docs/results/$stem.md" --out "docs/results/$stem.png"
  python -m sb3_pointcloud.experiments.compare "${rows[@]}" "${refs[@]}" --metric "eval_return_last_$last" \
    --title "$title, mean of the last $last evaluations" \
    --table "docs/results/${stem}_last$last.md" --out "docs/results/${stem}_last$last.png"
}

DECOUPLED="latent prediction alone (decoupled)"
table planet100k_fixes_ball_in_cup "ball_in_cup-catch, PlaNet-100k CPU sizes" 5 "DrQ state=894" "random=21" -- \
  "as built (bf16)=$F/ball_in_cup-catch-as-built-bf16" \
  "n_steps=3=$F/ball_in_cup-catch-n-steps-3-bf16" \
  "self_predictive_coef=1=$F/ball_in_cup-catch-self-predictive-1-bf16" \
  "$DECOUPLED=$F/ball_in_cup-catch-spr-decoupled-bf16" \
  "latent + reward prediction, decoupled=$F/ball_in_cup-catch-spr-reward-decoupled-bf16" \
  "latent + 0.1 reward prediction, decoupled=$F/ball_in_cup-catch-spr-reward-0.1-decoupled-bf16" \
  "latent prediction, critic grad 0.1=$F/ball_in_cup-catch-spr-critic-grad-0.1-bf16" \
  "inverse_dynamics_coef=1=$F/ball_in_cup-catch-inverse-dynamics-1-bf16" \
  "ground_points=0=$F/ball_in_cup-catch-ground-points-0-bf16" \
  "encoder_lr_scale=0.1=$F/ball_in_cup-catch-encoder-lr-0.1-bf16" \
  "actor_encoder_head=$F/ball_in_cup-catch-actor-encoder-head-bf16" \
  "released shift=$F/ball_in_cup-catch-released-shift-bf16" \
  "released shift and gamma=$F/ball_in_cup-catch-released-shift-gamma-bf16" \
  "probe-trained start, trained=$F/ball_in_cup-catch-probe-trained-init-trainable-bf16" \
  "probe-trained, frozen=$B/ball-in-cup-catch-drq-pointnet-one-hot-encoder-probe-frozen-3-frames" \
  "frozen at init (fp32)=$B/ball-in-cup-catch-drq-pointnet-one-hot-encoder-frozen-3-frames"

table planet100k_fixes_cartpole "cartpole-swingup, PlaNet-100k CPU sizes" 5 "DrQ state=847" "random=113" -- \
  "as built (bf16)=$F/cartpole-swingup-as-built-bf16" \
  "n_steps=3=$F/cartpole-swingup-n-steps-3-bf16" \
  "self_predictive_coef=1=$F/cartpole-swingup-self-predictive-1-bf16" \
  "$DECOUPLED=$F/cartpole-swingup-spr-decoupled-bf16" \
  "latent + 0.1 reward prediction, decoupled=$F/cartpole-swingup-spr-reward-0.1-decoupled-bf16" \
  "inverse_dynamics_coef=1=$F/cartpole-swingup-inverse-dynamics-1-bf16" \
  "encoder_lr_scale=0.1=$F/cartpole-swingup-encoder-lr-0.1-bf16" \
  "ground_points=0=$F/cartpole-swingup-ground-points-0-bf16" \
  "actor_encoder_head=$F/cartpole-swingup-actor-encoder-head-bf16" \
  "probe-trained, frozen=$B/cartpole-swingup-drq-pointnet-one-hot-encoder-probe-frozen-3-frames" \
  "probe on state-agent data, frozen=$B/cartpole-swingup-drq-pointnet-one-hot-encoder-probe-state-policy-frozen-3-frames" \
  "frozen at init (fp32)=$B/cartpole-swingup-drq-pointnet-one-hot-encoder-frozen-3-frames"

table planet100k_fixes_reacher_easy "reacher-easy, PlaNet-100k CPU sizes" 5 "DrQ state=187" "random=42" -- \
  "as built (bf16)=$F/reacher-easy-as-built-bf16" \
  "as built (fp32, the table)=$P/reacher-easy-drq-pointnet-one-hot-3-frames" \
  "$DECOUPLED=$F/reacher-easy-spr-decoupled-bf16" \
  "latent + 0.1 reward prediction, decoupled=$F/reacher-easy-spr-reward-0.1-decoupled-bf16"

table planet100k_fixes_cheetah "cheetah-run, PlaNet-100k CPU sizes" 3 "DrQ state=275" "random=11" -- \
  "as built (bf16)=$F/cheetah-run-as-built-bf16" \
  "as built (fp32, the table)=$P/cheetah-run-drq-pointnet-one-hot-3-frames" \
  "encoder_lr_scale=0.1=$F/cheetah-run-encoder-lr-0.1-bf16" \
  "stack_origin=newest=$F/cheetah-run-stack-origin-newest-bf16" \
  "$DECOUPLED=$F/cheetah-run-spr-decoupled-bf16" \
  "latent + 0.1 reward prediction, decoupled=$F/cheetah-run-spr-reward-0.1-decoupled-bf16"
