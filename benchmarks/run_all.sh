#!/usr/bin/env bash
# The whole benchmark suite (issue 5), resumable: every stage skips what it already produced.
# Run in the background:  nohup make bench > benchmarks/out/bench.log 2>&1 &
# Budget, measured stage by stage on 2026-12-14 on the idle 2-core Xeon (benchmarks/RESULTS.md):
# recording 5 min, propagation 1 min, each P3-PO training ~12 min (5000 steps), ACT 13 min (the
# same wall clock), 22 evaluation cells at 4-7 min each, two at once, keypoint quality 12 min
# (rendering included), speed 3 min, the figures 1 min: ~2 h 30 min in all.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
BIN=.venv/bin
OUT=${BENCH_OUT:-benchmarks/out}
TRAIN_MINUTES=${TRAIN_MINUTES:-13}
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p "$OUT"
# Points on surfaces only: the free-space gripper_center has no appearance to track and no depth to read.
POINTS=object_top_center,object_top_corner_pp,object_top_corner_mm,left_fingertip,right_fingertip

# 1. 30 in-domain demonstrations (seeds 0, 1, ...), their keypoints, and the image-only copy.
[ -d "$OUT/xarm_lift" ] || $BIN/lerobot-p3po record --env.type=xarm --dataset.repo_id=local/xarm_lift \
  --dataset.root="$OUT/xarm_lift" --num_episodes=30 --seed=0
[ -f "$OUT/annotation.json" ] || $BIN/lerobot-p3po annotate --dataset.repo_id=local/xarm_lift \
  --dataset.root="$OUT/xarm_lift" --episode=0 --frame=0 --from_landmarks=$POINTS --output="$OUT/annotation.json"
[ -d "$OUT/xarm_lift_kp" ] || $BIN/lerobot-p3po propagate --dataset.repo_id=local/xarm_lift \
  --dataset.root="$OUT/xarm_lift" --annotation="$OUT/annotation.json" --output.repo_id=local/xarm_lift_kp \
  --output.root="$OUT/xarm_lift_kp" --output.points_only=true
[ -d "$OUT/xarm_lift_rgb" ] || $PY benchmarks/make_image_dataset.py "$OUT/xarm_lift" "$OUT/xarm_lift_rgb"
# 2. The oracle's training set: the same episodes with the ground-truth 3D landmarks as keypoints.
[ -d "$OUT/xarm_lift_oracle" ] || $PY benchmarks/make_oracle_dataset.py "$OUT/xarm_lift_kp" "$OUT/xarm_lift_oracle"

# 3. Training budget: p3po trains P3PO_STEPS steps (~TRAIN_MINUTES here); the image baseline trains
#    for the same TRAIN_MINUTES of wall clock (stopped then, its last checkpoint kept).
train() {  # name, steps, extra flags...
  local name=$1 steps=$2; shift 2
  [ -d "$OUT/train_$name/checkpoints/last" ] && return
  rm -rf "$OUT/train_$name"
  echo "[bench] training $name: $steps steps"
  $BIN/lerobot-train --policy.device=cpu --policy.push_to_hub=false --wandb.enable=false --num_workers=0 \
    --batch_size="${BATCH:-64}" --steps="$steps" --save_freq="$steps" --log_freq=250 --output_dir="$OUT/train_$name" "$@" \
    > "$OUT/train_$name.log" 2>&1
}
train_for() {  # name, minutes, extra flags...: as many steps as fit (a checkpoint every SAVE steps)
  local name=$1 minutes=$2; shift 2
  [ -d "$OUT/train_$name/checkpoints/last" ] && return
  rm -rf "$OUT/train_$name"
  echo "[bench] training $name for $minutes min"
  timeout -s INT -k 60 "${minutes}m" $BIN/lerobot-train --policy.device=cpu --policy.push_to_hub=false --wandb.enable=false \
    --num_workers=0 --batch_size="${BATCH:-64}" --steps=1000000 --save_freq="${SAVE:-100}" --log_freq=50 \
    --output_dir="$OUT/train_$name" "$@" > "$OUT/train_$name.log" 2>&1 || true
  [ -d "$OUT/train_$name/checkpoints/last" ] || { echo "[bench] $name saved no checkpoint"; exit 1; }
}
P3PO_STEPS=${P3PO_STEPS:-5000}  # ~12.5 min at the ~6.7 steps/s lerobot-train logs here (batch 64)
KP=(--dataset.repo_id=local/xarm_lift_kp --dataset.root="$OUT/xarm_lift_kp")
# The policy's defaults are the benchmark's settings (a 3 s history: RESULTS.md, "History span"), but
# for the robot state: the p3po rows are the paper's points only (p3po_state, WITH_STATE=1, adds the
# default state: without the gripper's opening since the twenty-fourth session; xarm_axes.sh's p3po_state is the whole state).
P3PO=(--policy.type=p3po --policy.use_state=false)

# 4. Each method is trained, then evaluated (most important first, so a cut-short run still has the
#    headline). Success: 50 in-domain episodes for P3-PO (issue 4's target), 30 per other cell, fixed
#    seeds from 1000, two lerobot-eval processes at once (one core each).
CK=checkpoints/last/pretrained_model
ST="$PY benchmarks/success_table.py --out $OUT/success --jobs 2"
THREE=in_domain,new_colour_purple,distractors_2
REST=spatial_x2,new_colour_orange,new_size_small,distractors_4  # every condition: $THREE,$REST (that order)
train p3po "$P3PO_STEPS" "${P3PO[@]}" "${KP[@]}"
$ST --n_episodes=50 --conditions in_domain --methods "p3po=$OUT/train_p3po/$CK"
$ST --n_episodes=30 --conditions new_colour_purple,distractors_2,$REST \
  --methods "p3po=$OUT/train_p3po/$CK"
BATCH=8 train_for act "$TRAIN_MINUTES" --policy.type=act --dataset.repo_id=local/xarm_lift_rgb --dataset.root="$OUT/xarm_lift_rgb" \
  --policy.pretrained_backbone_weights=null --policy.dim_model=64 --policy.dim_feedforward=256 \
  --policy.n_encoder_layers=1 --policy.n_decoder_layers=1 --policy.use_vae=false --policy.chunk_size=10 \
  --policy.n_action_steps=10
# one thread per lerobot-eval: two processes with two threads each on two cores run ~3x slower
OMP_NUM_THREADS=1 $ST --n_episodes=30 --conditions $THREE,$REST --methods "act=$OUT/train_act/$CK::--env.render_depth=false"
# 5. Speed, each figure a ratio measured in one run (on the idle machine, between trainings).
$PY benchmarks/speed.py --p3po "$OUT/train_p3po/$CK" | tee "$OUT/speed.txt"
train p3po_oracle "$P3PO_STEPS" "${P3PO[@]}" --policy.keypoints_source=landmarks \
  --dataset.repo_id=local/xarm_lift_oracle --dataset.root="$OUT/xarm_lift_oracle"
$ST --n_episodes=30 --conditions $THREE,$REST --methods "p3po_oracle=$OUT/train_p3po_oracle/$CK"
# The oracle's exact points never change their spacing over its 30 demonstrations (one cube size), so
# a smaller cube is outside its data (issue 14, item 5). ORACLE_NOISE_M=m also trains it with a random
# offset per point and sample (the policy's keypoint_noise_m) at the propagation's 3D error level.
if [ -n "${ORACLE_NOISE_M:-}" ]; then
  train p3po_oracle_noise "$P3PO_STEPS" "${P3PO[@]}" --policy.keypoints_source=landmarks \
    --policy.keypoint_noise_m="$ORACLE_NOISE_M" --dataset.repo_id=local/xarm_lift_oracle --dataset.root="$OUT/xarm_lift_oracle"
  $ST --n_episodes=30 --conditions ${ORACLE_NOISE_CONDITIONS:-$THREE,$REST} \
    --methods "p3po_oracle_noise=$OUT/train_p3po_oracle_noise/$CK"
fi
if [ -n "${WITH_STATE:-}" ]; then
  train p3po_state "$P3PO_STEPS" "${P3PO[@]}" --policy.use_state=true "${KP[@]}"
  $ST --n_episodes=30 --conditions $THREE --methods "p3po_state=$OUT/train_p3po_state/$CK"
fi

# 6. Keypoint quality of the propagation on every evaluation condition (ground truth of the sim).
$PY benchmarks/keypoint_quality.py --episodes "${KQ_EPISODES:-30}" --variant_episodes "${KQ_VARIANT_EPISODES:-10}" \
  --cache "$OUT/keypoint_rollouts" --json "$OUT/keypoint_quality.json" \
  || echo "keypoint benchmark failed (see above)"

# 7. The graph representation against points.
train p3po_graph "$P3PO_STEPS" "${P3PO[@]}" --policy.representation=graph "${KP[@]}"
$ST --n_episodes=30 --conditions ${GRAPH_CONDITIONS:-$THREE} --methods "p3po_graph=$OUT/train_p3po_graph/$CK"

# 8. Figures: the success plot, and overlay videos of one P3-PO success and one failure (with 4
#    distractors, the hardest cell, so the first seeds hold a failure).
cp "$OUT/success/success.png" benchmarks/figures/success.png
$PY benchmarks/rollout_videos.py --policy "$OUT/train_p3po/$CK" --env '{"num_distractors": 4}' --seed 1000 \
  --tries 10 --out benchmarks/figures
