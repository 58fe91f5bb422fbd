#!/usr/bin/env bash
# P3-PO on LeRobot's MetaWorld (issue 12), resumable: every stage skips what it already produced.
#   nohup make bench-metaworld > benchmarks/out/mw/bench.log 2>&1 &
# Per task: 30 expert demonstrations (seeds 0, 1, ...) on the depth variant (224 px) and on LeRobot's
# stock env (480 px), one annotation (episode 0, frame 0; see frame_of), keypoints (3D with the rendered depth;
# 2D with --depth=none on the stock env), their score against the ground truth, then trainings and
# lerobot-eval cells on 30 unseen seeds (from 1000). STAGES limits what runs (default: all).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
PY=.venv/bin/python
OUT=${BENCH_OUT:-benchmarks/out/mw}
# A pick-and-place, an articulated object, a button, an insertion (the ring onto the peg) and a push.
TASKS=${TASKS:-pick-place-v3 door-open-v3 button-press-topdown-v3 assembly-v3 plate-slide-v3}
STAGES=${STAGES:-record,keypoints,train,eval}
# The recordings made and propagated: the depth variant (3D rows, oracle) and LeRobot's stock env (2D rows).
VARIANTS=${VARIANTS:-rgbd stock}
N_DEMOS=${N_DEMOS:-30}
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p "$OUT"
has() { [[ ",$STAGES," == *",$1,"* ]]; }

# The annotated points of each task: the object, the goal where the scene draws one (pick-place's
# sphere, assembly's peg, plate-slide's marker) and the finger pads. `hand` (the tool centre between
# the pads) is a point in the air: nothing there to click or track.
points() {
  case $1 in
    pick-place-v3|assembly-v3|plate-slide-v3) echo object,goal,left_pad,right_pad ;;
    *) echo object,left_pad,right_pad ;;
  esac
}

# The frame each variant's annotation is clicked on (episode 0). LeRobot's stock reset frame draws the
# bodies MetaWorld places through the model where the previous episode had them, while their ground
# truth is already the new place: a click from the ground truth there lands where nothing is drawn.
# Assembly's peg: on frame 1, where drawing and truth agree. Plate-slide's goal stays on frame 0: its
# stale truth falls on the cage's post (a good point to track), the fresh one inside the cage's net.
frame_of() { [ "$1:$2" = assembly-v3:stock ] && echo 1 || echo 0; }

for task in $TASKS; do
  d="$OUT/$task"
  mkdir -p "$d"
  if has record; then
    for variant in $VARIANTS; do
      [ -d "$d/$variant" ] && continue
      if [ $variant = rgbd ]; then env=(--env.type=metaworld_rgbd); else env=(--env.type=metaworld); fi
      echo "[mw] $task: recording $N_DEMOS $variant demonstrations"
      $BIN/lerobot-p3po record "${env[@]}" --env.task="metaworld-$task" --dataset.repo_id="local/mw_${task}_$variant" \
        --dataset.root="$d/$variant" --num_episodes="$N_DEMOS" --seed=0 > "$d/record_$variant.log" 2>&1
    done
  fi
  if has keypoints; then
    for variant in $VARIANTS; do
      [ -f "$d/annotation_$variant.json" ] || $BIN/lerobot-p3po annotate --dataset.repo_id="local/mw_${task}_$variant" \
        --dataset.root="$d/$variant" --episode=0 --frame="$(frame_of "$task" $variant)" --from_landmarks="$(points "$task")" \
        --output="$d/annotation_$variant.json" > /dev/null
      if [ $variant = rgbd ]; then depth=dataset; else depth=none; fi
      if [ ! -d "$d/${variant}_kp" ]; then
        echo "[mw] $task: propagating $variant (--depth=$depth)"
        $BIN/lerobot-p3po propagate --dataset.repo_id="local/mw_${task}_$variant" --dataset.root="$d/$variant" \
          --annotation="$d/annotation_$variant.json" --depth=$depth --output.repo_id="local/mw_${task}_${variant}_kp" \
          --output.root="$d/${variant}_kp" --output.points_only=true > "$d/propagate_$variant.log" 2>&1
      fi
      [ -f "$d/score_$variant.json" ] || $BIN/lerobot-p3po score-keypoints --dataset.root="$d/${variant}_kp" \
        --output_json="$d/score_$variant.json" | tee "$d/score_$variant.txt"
    done
  fi
done

# Trainings (the policy's defaults, but the p3po and oracle rows read the points only, as the paper;
# 5000 steps of batch 64 as on the xArm lift) and lerobot-eval cells on 30 unseen seeds. Most
# important first: P3-PO 3D, then 2D on the stock env, the oracle; p3po_2d_defaults (2D with the policy's
# defaults: + hand xyz), p3po_2d_state (2D + the whole state) and act (the image baseline) run when METHODS names them.
P3PO_STEPS=${P3PO_STEPS:-5000}
# ACT as on the xArm (benchmarks/baseline_flags.sh): 96 px RGB + state from the depth variant's camera
# (the same expert episodes, recorded again without depth), ACT_STEPS steps, a checkpoint every ACT_SAVE.
ACT_STEPS=${ACT_STEPS:-12000}
ACT_SAVE=${ACT_SAVE:-4000}
MW96=(--env.type=metaworld_rgbd --env.observation_height=96 --env.observation_width=96 --env.render_depth=false)
source benchmarks/baseline_flags.sh
N_EVAL=${N_EVAL:-30}
CK=checkpoints/last/pretrained_model
METHODS=${METHODS:-p3po_3d p3po_2d oracle}
train() {  # dir, name, flags...
  local d=$1 name=$2; shift 2
  [ -d "$d/train_$name/$CK" ] && return
  rm -rf "$d/train_$name"
  echo "[mw] $(basename "$d"): training $name ($P3PO_STEPS steps)"
  $BIN/lerobot-train --policy.type=p3po --policy.device=cpu --policy.push_to_hub=false --wandb.enable=false \
    --num_workers=0 --batch_size=64 --steps="$P3PO_STEPS" --save_freq="$P3PO_STEPS" --log_freq=500 \
    --output_dir="$d/train_$name" "$@" > "$d/train_$name.log" 2>&1
}
evaluate() {  # dir, task, name, env flags...
  local d=$1 task=$2 name=$3; shift 3
  [ -f "$d/eval_$name/eval_info.json" ] && return
  rm -rf "$d/eval_$name"
  echo "[mw] $task: evaluating $name on $N_EVAL episodes"
  $BIN/lerobot-eval --policy.path="$d/train_$name/$CK" --env.task="metaworld-$task" --eval.n_episodes="$N_EVAL" \
    --eval.batch_size=1 --seed=1000 --policy.device=cpu --output_dir="$d/eval_$name" "$@" > "$d/eval_$name.log" 2>&1
}
for task in $TASKS; do
  d="$OUT/$task"
  for m in $METHODS; do
    case $m in
      p3po_3d)
        has train && train "$d" p3po_3d --policy.use_state=false --dataset.repo_id="local/mw_${task}_rgbd_kp" --dataset.root="$d/rgbd_kp"
        has eval && evaluate "$d" "$task" p3po_3d --env.type=metaworld_rgbd ;;
      p3po_2d)
        has train && train "$d" p3po_2d --policy.use_state=false --dataset.repo_id="local/mw_${task}_stock_kp" --dataset.root="$d/stock_kp"
        has eval && evaluate "$d" "$task" p3po_2d --env.type=metaworld ;;
      p3po_2d_defaults)  # the same 2D points, every policy flag at its default: + the state less the gripper (hand xyz)
        has train && train "$d" p3po_2d_defaults --dataset.repo_id="local/mw_${task}_stock_kp" --dataset.root="$d/stock_kp"
        has eval && evaluate "$d" "$task" p3po_2d_defaults --env.type=metaworld ;;
      p3po_2d_state)  # the same 2D points plus the robot state: pixels cannot tell the hand's height
        has train && train "$d" p3po_2d_state --policy.use_state=true --dataset.repo_id="local/mw_${task}_stock_kp" \
          --dataset.root="$d/stock_kp"
        has eval && evaluate "$d" "$task" p3po_2d_state --env.type=metaworld ;;
      oracle)
        if has train; then
          [ -d "$d/rgbd_oracle" ] || $PY benchmarks/make_oracle_dataset.py "$d/rgbd_kp" "$d/rgbd_oracle"
          train "$d" oracle --policy.keypoints_source=landmarks --policy.use_state=false --dataset.repo_id="local/mw_${task}_oracle" \
            --dataset.root="$d/rgbd_oracle"
        fi
        has eval && evaluate "$d" "$task" oracle --env.type=metaworld_rgbd ;;
      act)
        if has train; then
          [ -d "$d/demos_96" ] || { echo "[mw] $task: recording $N_DEMOS demonstrations at 96 px"; $BIN/lerobot-p3po record \
            "${MW96[@]}" --env.task="metaworld-$task" --dataset.repo_id="local/mw_${task}_96" --dataset.root="$d/demos_96" \
            --num_episodes="$N_DEMOS" --seed=0 > "$d/record_96.log" 2>&1; }
          [ -d "$d/demos_96_rgb" ] || $PY benchmarks/make_image_dataset.py "$d/demos_96" "$d/demos_96_rgb"
          train_baseline act "$d/train_act" "$d/train_act.log" "$ACT_STEPS" "$ACT_SAVE" "local/mw_${task}_96_rgb" \
            "$d/demos_96_rgb"
        fi
        has eval && evaluate "$d" "$task" act "${MW96[@]}" ;;
    esac
  done
done
# Every task measured so far (benchmarks/records/metaworld.json), not only this run's TASKS. A scratch
# BENCH_OUT gets its own record and plot beside its folders: its cells never enter the committed ones.
if [ "$OUT" = benchmarks/out/mw ]; then
  $PY benchmarks/metaworld_table.py --out "$OUT"
else
  $PY benchmarks/metaworld_table.py --out "$OUT" --record "$OUT/metaworld.json" --figure "$OUT/metaworld_success.png"
fi
