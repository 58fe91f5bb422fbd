#!/usr/bin/env bash
# The whole benchmark suite (issue 5), resumable: every stage skips what it already produced.
# Run in the background:  nohup make bench > benchmarks/out/bench.log 2>&1 &
# Budget on the idle 2-core CPU, estimated from this session's stage timings (the suite has not
# yet run end to end): recording ~6 min, propagation ~3 min, four trainings of TRAIN_MINUTES
# (default 15), 20 evaluation cells of 30 episodes at ~5-7 min each: ~3 h.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
BIN=.venv/bin
OUT=${BENCH_OUT:-benchmarks/out}
TRAIN_MINUTES=${TRAIN_MINUTES:-12}
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p "$OUT"
POINTS=cube_top_center,cube_top_corner_pp,cube_top_corner_mm,left_fingertip,right_fingertip,gripper_center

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

# 3. Training: every method gets the same wall-clock budget, TRAIN_MINUTES (steps from the rates
#    lerobot-train logged on this machine: p3po ~7 steps/s at batch 64, the small ACT ~S_ACT steps/s).
train() {  # name, steps, extra flags...
  local name=$1 steps=$2; shift 2
  [ -d "$OUT/train_$name/checkpoints/last" ] && return
  rm -rf "$OUT/train_$name"
  echo "[bench] training $name: $steps steps"
  $BIN/lerobot-train --policy.device=cpu --policy.push_to_hub=false --wandb.enable=false --num_workers=0 \
    --batch_size="${BATCH:-64}" --steps="$steps" --save_freq="$steps" --log_freq=250 --output_dir="$OUT/train_$name" "$@" \
    > "$OUT/train_$name.log" 2>&1
}
P3PO_STEPS=${P3PO_STEPS:-$((TRAIN_MINUTES * 60 * 7))}
ACT_STEPS=${ACT_STEPS:-$((TRAIN_MINUTES * 60 * ${S_ACT_X100:-100} / 100))}
KP=(--dataset.repo_id=local/xarm_lift_kp --dataset.root="$OUT/xarm_lift_kp")
train p3po "$P3PO_STEPS" --policy.type=p3po "${KP[@]}"
train p3po_oracle "$P3PO_STEPS" --policy.type=p3po --policy.keypoints_source=landmarks \
  --dataset.repo_id=local/xarm_lift_oracle --dataset.root="$OUT/xarm_lift_oracle"
train p3po_graph "$P3PO_STEPS" --policy.type=p3po --policy.representation=graph "${KP[@]}"
BATCH=8 train act "$ACT_STEPS" --policy.type=act --dataset.repo_id=local/xarm_lift_rgb --dataset.root="$OUT/xarm_lift_rgb" \
  --policy.pretrained_backbone_weights=null --policy.dim_model=64 --policy.dim_feedforward=256 \
  --policy.n_encoder_layers=1 --policy.n_decoder_layers=1 --policy.use_vae=false --policy.chunk_size=10 \
  --policy.n_action_steps=10
[ -z "${WITH_STATE:-}" ] || train p3po_state "$P3PO_STEPS" --policy.type=p3po --policy.use_state=true "${KP[@]}"

# 4. The success table: 50 in-domain episodes for P3-PO (issue 4's target), 30 per other cell, fixed
#    seeds from 1000; two lerobot-eval processes at once (one core each).
CK=checkpoints/last/pretrained_model
ST="$PY benchmarks/success_table.py --out $OUT/success --jobs 2"
$ST --n_episodes=50 --conditions in_domain --methods "p3po=$OUT/train_p3po/$CK"
$ST --n_episodes=30 --conditions spatial_x2,new_colour_orange,new_colour_purple,new_size_small,distractors_2,distractors_4 \
  --methods "p3po=$OUT/train_p3po/$CK"
THREE=in_domain,new_colour_purple,distractors_2
$ST --n_episodes=30 --conditions $THREE --methods "p3po_oracle=$OUT/train_p3po_oracle/$CK" \
  "p3po_graph=$OUT/train_p3po_graph/$CK" "act=$OUT/train_act/$CK::--env.render_depth=false"
[ -z "${WITH_STATE:-}" ] || $ST --n_episodes=30 --conditions $THREE --methods "p3po_state=$OUT/train_p3po_state/$CK"

# 5. Keypoint quality of the propagation on every evaluation condition (ground truth of the sim).
$PY benchmarks/keypoint_quality.py --cache "$OUT/keypoint_rollouts" --json "$OUT/keypoint_quality.json" \
  || echo "keypoint benchmark failed (see above)"

# 5. Speed, each figure a ratio measured in one run.
$PY benchmarks/speed.py --p3po "$OUT/train_p3po/$CK" | tee "$OUT/speed.txt"
