#!/usr/bin/env bash
# Image baselines trained to convergence on the xArm lift (issue 14), resumable: every stage skips what
# it already produced, and an interrupted training resumes from its last checkpoint.
#   nohup bash benchmarks/image_baselines.sh > benchmarks/out/baselines/run.log 2>&1 &
# Why these sizes (measured here, DESIGN §9): ResNet-18 from scratch dominates ACT's step on this CPU;
# at 96x96 RGB a small ACT runs ~4.9 steps/s at batch 8 (1.5-1.8 at 224 px), so two hours give ~35k
# steps instead of ~10k. The demonstrations are the P3-PO benchmark's (seeds 0-29, the same expert
# trajectories), re-rendered at 96 px without depth; lerobot-eval renders the same 96 px camera.
# Every SAVE steps a checkpoint is kept; `curve` evaluates each on CURVE_EPISODES seeds from 1000 (the
# learning curve), `final` the last one on every lift condition of benchmarks/success_table.py (30
# episodes each, seeds from 1000, as P3-PO's table), cached in $OUT/success/cells.
#   METHODS="act diffusion act_rgbd act_2cam act_128"   STEPS=(per method)  SAVE=(per method)  STAGES=record,train,curve,final
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
PY=.venv/bin/python
OUT=${BENCH_OUT:-benchmarks/out/baselines}
DATA=${BASELINE_DATA:-benchmarks/out/baselines}  # the 96 px demonstrations, shared by every training seed
METHODS=${METHODS:-act}
# About 2 h of training each (the issue's budget), from the rates measured here: ACT 3.4 steps/s,
# Diffusion 0.85 s a step (batch 32, bf16 autocast; 1.1 s in fp32). act_rgbd runs ~1 step/s (two cameras
# through the backbone: 24000 steps are ~7 h here; the 32nd session evaluated 5000, STEPS=15000), act_2cam
# 1.3-1.9 steps/s on the AVX2 AMD (the 38th session trained 9000 steps in ~2 h 10 min).
steps() { case $1 in act|act_rgbd|act_2cam|act_128) echo "${STEPS:-24000}" ;; *) echo "${STEPS:-8000}" ;; esac; }
save() { case $1 in act|act_rgbd|act_2cam|act_128) echo "${SAVE:-5000}" ;; *) echo "${SAVE:-2000}" ;; esac; }
CURVE_EPISODES=${CURVE_EPISODES:-10}
STAGES=${STAGES:-record,train,curve,final}
SEED=${TRAIN_SEED:-1000}  # the training seed (lerobot-train --seed); 1000 is LeRobot's default
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p "$OUT" "$DATA"
has() { [[ ",$STAGES," == *",$1,"* ]]; }
ENV96=(--env.type=xarm --env.observation_height=96 --env.observation_width=96 --env.render_depth=false)
ENV128=(--env.type=xarm --env.observation_height=128 --env.observation_width=128 --env.render_depth=false)

if has record; then
  if [[ " $METHODS " == *" act "* || " $METHODS " == *" diffusion "* ]]; then
    [ -d "$DATA/xarm_lift_96" ] || $BIN/lerobot-p3po record "${ENV96[@]}" --dataset.repo_id=local/xarm_lift_96 \
      --dataset.root="$DATA/xarm_lift_96" --num_episodes=30 --seed=0 > "$DATA/record.log" 2>&1
    # ACT and Diffusion take every numeric observation.* column as state: keep RGB, state and action only.
    [ -d "$DATA/xarm_lift_96_rgb" ] || $PY benchmarks/make_image_dataset.py "$DATA/xarm_lift_96" "$DATA/xarm_lift_96_rgb"
  fi
  if [[ " $METHODS " == *" act_rgbd "* ]]; then  # the same seeds with depth, the depth as a second camera
    [ -d "$DATA/xarm_lift_96_depth" ] || $BIN/lerobot-p3po record "${ENV96[@]}" --env.render_depth=true \
      --dataset.repo_id=local/xarm_lift_96_depth --dataset.root="$DATA/xarm_lift_96_depth" --num_episodes=30 --seed=0 \
      > "$DATA/record_depth.log" 2>&1
    [ -d "$DATA/xarm_lift_96_rgbd" ] || $PY benchmarks/make_image_dataset.py "$DATA/xarm_lift_96_depth" \
      "$DATA/xarm_lift_96_rgbd" --depth_image
  fi
  if [[ " $METHODS " == *" act_2cam "* ]]; then  # the same seeds seen by the front and the side camera
    [ -d "$DATA/xarm_lift_96_2cam" ] || $BIN/lerobot-p3po record "${ENV96[@]}" --env.cameras='[front,side]' \
      --dataset.repo_id=local/xarm_lift_96_2cam --dataset.root="$DATA/xarm_lift_96_2cam" --num_episodes=30 --seed=0 \
      > "$DATA/record_2cam.log" 2>&1
    [ -d "$DATA/xarm_lift_96_2cam_rgb" ] || $PY benchmarks/make_image_dataset.py "$DATA/xarm_lift_96_2cam" \
      "$DATA/xarm_lift_96_2cam_rgb"
  fi
  if [[ " $METHODS " == *" act_128 "* ]]; then  # the same seeds at 128 px: the cube ~1.3x as many pixels across
    [ -d "$DATA/xarm_lift_128" ] || $BIN/lerobot-p3po record "${ENV128[@]}" --dataset.repo_id=local/xarm_lift_128 \
      --dataset.root="$DATA/xarm_lift_128" --num_episodes=30 --seed=0 > "$DATA/record_128.log" 2>&1
    [ -d "$DATA/xarm_lift_128_rgb" ] || $PY benchmarks/make_image_dataset.py "$DATA/xarm_lift_128" "$DATA/xarm_lift_128_rgb"
  fi
fi
# What each method trains on and is evaluated in. act_rgbd: the paper's RGB-D image baseline, LeRobot's
# ACT given the depth as a second camera (observation.images.depth, 3 grey channels; its backbone is
# shared across cameras, as LeRobot's ACT does). act_2cam: ACT with a second RGB camera at the table's far
# end (observation.images.side), which sees along the front camera's depth axis, where every RGB ACT's
# grasp misses (RESULTS.md). act_128: the same ACT on the same camera at 128 px, not 96 (every 96 px
# ACT's grasp misses by about a pixel there).
data_of() {
  case $1 in
    act_rgbd) echo xarm_lift_96_rgbd ;; act_2cam) echo xarm_lift_96_2cam_rgb ;; act_128) echo xarm_lift_128_rgb ;;
    *) echo xarm_lift_96_rgb ;;
  esac
}
env_of() {
  case $1 in
    act_rgbd) echo "${ENV96[*]} --env.depth_image=true" ;;
    act_2cam) echo "${ENV96[*]} --env.cameras=[front,side]" ;;
    act_128) echo "${ENV128[*]}" ;;
    *) echo "${ENV96[*]}" ;;
  esac
}

# The policies' sizes: benchmarks/baseline_flags.sh (shared with benchmarks/xarm_axes.sh).
source benchmarks/baseline_flags.sh

CK=checkpoints/last/pretrained_model
for m in $METHODS; do
  d="$OUT/train_$m"
  STEPS_M=$(steps "$m")
  if has train; then
    train_baseline "$m" "$d" "$OUT/train_$m.log" "$STEPS_M" "$(save "$m")" "local/$(data_of "$m")" \
      "$DATA/$(data_of "$m")" --seed="$SEED"
  fi
  if has curve; then  # every kept checkpoint, on the same seeds
    for ck in "$d"/checkpoints/[0-9]*; do
      [ -d "$ck" ] || continue
      step=$((10#$(basename "$ck")))
      e="$OUT/eval_${m}_$step"
      [ -f "$e/eval_info.json" ] && continue
      rm -rf "$e"
      echo "[baselines] $m: evaluating step $step on $CURVE_EPISODES episodes"
      # shellcheck disable=SC2046
      $BIN/lerobot-eval --policy.path="$ck/pretrained_model" $(env_of "$m") --eval.n_episodes="$CURVE_EPISODES" \
        --eval.batch_size=1 --seed=1000 --policy.device=cpu --output_dir="$e" > "$e.log" 2>&1
    done
  fi
  if has final && [ -d "$d/$CK" ]; then  # two cells at once, one core each
    OMP_NUM_THREADS=1 $PY benchmarks/success_table.py --out "$OUT/success" --jobs 2 --n_episodes=30 \
      --methods "${m}_converged=$d/$CK::$(env_of "$m" | cut -d' ' -f2-)"
  fi
done
$PY - "$OUT" <<'EOF'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
for f in sorted(out.glob("eval_*/eval_info.json"), key=lambda p: (p.parent.name.rsplit("_", 1)[0], int(p.parent.name.rsplit("_", 1)[1]))):
    o = json.loads(f.read_text())["overall"]
    n = int(o["n_episodes"]); k = round(o["pc_success"] * n / 100)
    print(f"{f.parent.name}: {k}/{n}")
EOF
