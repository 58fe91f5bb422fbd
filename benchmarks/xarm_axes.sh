#!/usr/bin/env bash
# The paper's generalisation axes in the xArm sim (issue 13), resumable: every stage skips what it
# already produced.   nohup make bench-xarm-axes > benchmarks/out/axes/bench.log 2>&1 &
# Lift: 30 expert demonstrations on [cube,box] (one drawn per episode) turned within +-45 degrees,
# with the wrist-yaw action; evaluated in-domain, on each new shape, turned up to +-90, and on a new
# shape with a new colour and 2 distractors. Place: 30 demonstrations with the cube and the default
# target; evaluated in-domain, with a new object shape, a new target colour and size, 2 distractors.
# One annotation per task (the ground truth of episode 0, frame 0); P3-PO (3D; METHODS names the
# rows below), the landmark oracle and ACT (METHODS=act: the converged image baseline of
# benchmarks/image_baselines.sh, on the same demonstrations re-rendered at 96 px without depth,
# ACT_STEPS steps, a checkpoint every ACT_SAVE); 30 lerobot-eval episodes per cell (seeds from 2000).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
PY=.venv/bin/python
OUT=${BENCH_OUT:-benchmarks/out/axes}
N_DEMOS=${N_DEMOS:-30}
N_EVAL=${N_EVAL:-30}
P3PO_STEPS=${P3PO_STEPS:-5000}
# The lift's ACT plateaued after ~10k steps (ninth session: 8/10 at 10k, 7/10 at 15k and 20k).
ACT_STEPS=${ACT_STEPS:-12000}
ACT_SAVE=${ACT_SAVE:-4000}
METHODS=${METHODS:-p3po_shift oracle}
# P3-PO's rows and their lerobot-train flags (the same keypoints): p3po is the paper's points only,
# p3po_shift the policy's defaults since the 48th session (the points and the robot state without the
# gripper's opening, the whole scene shifted +-3 cm in training), p3po_arm the defaults before it (no shift);
# p3po_state the whole state (FULL_STATE, with the gripper).
# p3po_noise: the defaults to the 47th + a 5 mm training offset per keypoint (a new object's other point layout).
# p3po_spread: the same + each handled object's points spread about their mean in training (x0.5-1.5).
declare -A VARIANT=([p3po]="--policy.use_state=false" [p3po_arm]="--policy.scene_shift_m=0" [oracle]="--policy.use_state=false"
  [p3po_noise]="--policy.keypoint_noise_m=0.005 --policy.scene_shift_m=0"
  [p3po_spread]="--policy.object_scale_jitter=0.5 --policy.scene_shift_m=0" [p3po_shift]="--policy.scene_shift_m=0.03")
declare -A FULL_STATE=([lift]="[eef.x,eef.y,eef.z,gripper,wrist_yaw]" [place]="[eef.x,eef.y,eef.z,gripper]")
TASKS=${TASKS:-lift place}
# TRAIN_SEED: P3-PO's and the oracle's lerobot-train --seed (1000, LeRobot's default), ACT_SEED the image
# baseline's (METHODS=act); another seed wants another BENCH_OUT (its task folders may link the first
# one's demos, kp, oracle_data and annotation.json; its record and plot are written beside them, not
# into the committed ones).
# RECORD_EXTRA: flags for the demonstrations only (the training set's variation, e.g. several instances:
# RECORD_EXTRA='--env.object_scales=[0.8,1,1.2]'); the evaluation cells keep the task's flags.
read -r -a RECORD_EXTRA <<< "${RECORD_EXTRA:-}"
# CONDITIONS=name,name runs only those cells (e.g. a task's cells over two processes, OMP_NUM_THREADS=1 each;
# CONDITIONS=none: the trainings only).
CONDITIONS=${CONDITIONS:-}
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p "$OUT"
CK=checkpoints/last/pretrained_model
source benchmarks/baseline_flags.sh
ENV96=(--env.observation_height=96 --env.observation_width=96 --env.render_depth=false)

YELLOW='[0.9,0.8,0.15,1]'
declare -A TRAIN=(
  [lift]="--env.object=[cube,box] --env.object_yaw_range=45 --env.control_yaw=true"
  [place]="--env.task=XarmPlace-v0"
)
declare -A POINTS=(
  [lift]=object_top_center,object_top_corner_pp,object_top_corner_mm,left_fingertip,right_fingertip
  [place]=object_top_center,object_top_corner_pp,object_top_corner_mm,left_fingertip,right_fingertip,target_center,target_rim_pp
)
# condition name -> env flags (added to the task's training flags; later flags win)
CONDITIONS_lift=(
  "in_domain|"
  "cylinder|--env.object=cylinder"
  "prism|--env.object=prism"
  "capsule|--env.object=capsule"
  "yaw_90|--env.object_yaw_range=90"
  "cylinder_yellow_2_distractors|--env.object=cylinder --env.cube_rgba=$YELLOW --env.num_distractors=2"
)
CONDITIONS_place=(
  "in_domain|"
  "cylinder|--env.object=cylinder"
  "target_blue_large|--env.target_rgba=[0.2,0.35,0.85,1] --env.target_radius=0.08"
  "distractors_2|--env.num_distractors=2"
)

for task in $TASKS; do
  d="$OUT/$task"
  mkdir -p "$d"
  read -r -a flags <<< "${TRAIN[$task]}"
  [ -d "$d/demos" ] || { echo "[axes] $task: recording $N_DEMOS demonstrations"; $BIN/lerobot-p3po record --env.type=xarm \
    "${flags[@]}" "${RECORD_EXTRA[@]}" --dataset.repo_id="local/axes_$task" --dataset.root="$d/demos" --num_episodes="$N_DEMOS" --seed=0 \
    > "$d/record.log" 2>&1; }
  [ -f "$d/annotation.json" ] || $BIN/lerobot-p3po annotate --dataset.repo_id="local/axes_$task" --dataset.root="$d/demos" \
    --episode=0 --frame=0 --from_landmarks="${POINTS[$task]}" --output="$d/annotation.json" > /dev/null
  [ -d "$d/kp" ] || { echo "[axes] $task: propagating"; $BIN/lerobot-p3po propagate --dataset.repo_id="local/axes_$task" \
    --dataset.root="$d/demos" --annotation="$d/annotation.json" --output.repo_id="local/axes_${task}_kp" \
    --output.root="$d/kp" --output.points_only=true > "$d/propagate.log" 2>&1; }
  [ -f "$d/score.json" ] || $BIN/lerobot-p3po score-keypoints --dataset.root="$d/kp" --output_json="$d/score.json" \
    | tee "$d/score.txt"
  [ -d "$d/oracle_data" ] || $PY benchmarks/make_oracle_dataset.py "$d/kp" "$d/oracle_data"
  for m in $METHODS; do
    if [ "$m" = act ]; then
      [ -d "$d/demos_96" ] || { echo "[axes] $task: recording $N_DEMOS demonstrations at 96 px"; $BIN/lerobot-p3po record \
        --env.type=xarm "${flags[@]}" "${RECORD_EXTRA[@]}" "${ENV96[@]}" --dataset.repo_id="local/axes_${task}_96" --dataset.root="$d/demos_96" \
        --num_episodes="$N_DEMOS" --seed=0 > "$d/record_96.log" 2>&1; }
      [ -d "$d/demos_96_rgb" ] || $PY benchmarks/make_image_dataset.py "$d/demos_96" "$d/demos_96_rgb"
      train_baseline act "$d/train_act" "$d/train_act.log" "$ACT_STEPS" "$ACT_SAVE" "local/axes_${task}_96_rgb" \
        "$d/demos_96_rgb" --seed="${ACT_SEED:-1000}"
      env_extra=("${ENV96[@]}")
    elif [ ! -d "$d/train_$m/$CK" ]; then
      rm -rf "$d/train_$m"
      if [ "$m" = oracle ]; then data=(--policy.keypoints_source=landmarks --dataset.repo_id="local/axes_${task}_oracle"
        --dataset.root="$d/oracle_data"); else data=(--dataset.repo_id="local/axes_${task}_kp" --dataset.root="$d/kp"); fi
      read -r -a variant <<< "${VARIANT[$m]:-}"
      [ "$m" != p3po_state ] || variant=(--policy.state_names="${FULL_STATE[$task]}" --policy.scene_shift_m=0)
      data+=("${variant[@]}")
      echo "[axes] $task: training $m ($P3PO_STEPS steps)"
      $BIN/lerobot-train --policy.type=p3po --policy.device=cpu --policy.push_to_hub=false --wandb.enable=false \
        --num_workers=0 --batch_size=64 --steps="$P3PO_STEPS" --save_freq="$P3PO_STEPS" --log_freq=500 \
        --seed="${TRAIN_SEED:-1000}" --output_dir="$d/train_$m" "${data[@]}" > "$d/train_$m.log" 2>&1
    fi
    [ "$m" = act ] || env_extra=()
    conds="CONDITIONS_$task[@]"
    for c in "${!conds}"; do
      name=${c%%|*}
      [ -z "$CONDITIONS" ] || [[ ",$CONDITIONS," == *",$name,"* ]] || continue
      read -r -a extra <<< "${c#*|}"
      e="$d/eval_${m}_$name"
      [ -f "$e/eval_info.json" ] && continue
      rm -rf "$e"
      echo "[axes] $task: evaluating $m on $name ($N_EVAL episodes)"
      $BIN/lerobot-eval --policy.path="$d/train_$m/$CK" --env.type=xarm "${flags[@]}" "${extra[@]}" "${env_extra[@]}" \
        --eval.n_episodes="$N_EVAL" --eval.batch_size=1 --seed=2000 --policy.device=cpu --output_dir="$e" \
        > "$e.log" 2>&1
    done
  done
done
if [ ${#RECORD_EXTRA[@]} -eq 0 ] && [ "${TRAIN_SEED:-1000}" = 1000 ] && [ "${ACT_SEED:-1000}" = 1000 ]; then
  $PY benchmarks/xarm_axes_table.py --out "$OUT"
else  # another training set or seed: its own record and plot, beside the folders, never the committed ones
  $PY benchmarks/xarm_axes_table.py --out "$OUT" --record "$OUT/xarm_axes.json" --figure "$OUT/xarm_axes_success.png"
fi
