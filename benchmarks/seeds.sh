#!/usr/bin/env bash
# The main lift table over training seeds (issue 14), resumable: each training and each cell is kept.
#   nohup bash benchmarks/seeds.sh > benchmarks/out/seeds/run.log 2>&1 &
# P3-PO (the policy's defaults, 5000 steps, ~15 min each here; p3po_noise: + --policy.keypoint_noise_m=0.005)
# and the best ACT of benchmarks/image_baselines.sh (96 px, chunk 100, no augmentation, 10k steps: where every RGB
# ACT peaked, RESULTS.md; ~52 min each on an AVX2 CPU in fp32) trained with SEEDS, every condition of
# success_table.py on 30 episodes (seeds 1000..), then seeds_table.py: per-seed k/n, the mean and a
# two-level bootstrap interval. Same 30 demonstrations for every run (benchmarks/out/xarm_lift*).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
PY=.venv/bin/python
OUT=${BENCH_OUT:-benchmarks/out/seeds}
SEEDS=${SEEDS:-1000 1001 1002}
METHODS=${METHODS:-p3po act}
CONDITIONS=${CONDITIONS:-in_domain,new_colour_purple,distractors_2,spatial_x2,new_colour_orange,new_size_small,distractors_4}
ACT_STEPS=${ACT_STEPS:-10000}
export ACT_CHUNK=${ACT_CHUNK:-100}  # read by benchmarks/baseline_flags.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p "$OUT"
CK=checkpoints/last/pretrained_model
ST="$PY benchmarks/success_table.py --out $OUT --jobs 2 --n_episodes=30 --conditions $CONDITIONS"
for seed in $SEEDS; do
  for m in $METHODS; do
    case $m in
      p3po|p3po_noise)  # p3po_noise: the defaults + a 5 mm training offset per keypoint (the candidate default)
        d="$OUT/train_${m}_s$seed"
        extra=()
        [ "$m" = p3po ] || extra=(--policy.keypoint_noise_m=0.005)
        if [ ! -d "$d/$CK" ]; then
          rm -rf "$d"
          echo "[seeds] training $m, seed $seed"
          $BIN/lerobot-train --policy.type=p3po --dataset.repo_id=local/xarm_lift_kp \
            --dataset.root=benchmarks/out/xarm_lift_kp --policy.device=cpu --policy.push_to_hub=false \
            --wandb.enable=false --num_workers=0 --batch_size=64 --steps=5000 --save_freq=5000 --seed="$seed" \
            "${extra[@]}" --output_dir="$d" > "$d.log" 2>&1
        fi
        $ST --methods "${m}_s$seed=$d/$CK" ;;
      act)  # image_baselines.sh trains it (resumable) in its own folder per seed
        BENCH_OUT="$OUT/act_s$seed" TRAIN_SEED="$seed" METHODS=act STEPS="$ACT_STEPS" STAGES=record,train \
          bash benchmarks/image_baselines.sh
        $ST --methods "act_s$seed=$OUT/act_s$seed/train_act/$CK::--env.observation_height=96 --env.observation_width=96 --env.render_depth=false" ;;
    esac
  done
done
$PY benchmarks/seeds_table.py --cells "$OUT/cells" --out "$OUT"
