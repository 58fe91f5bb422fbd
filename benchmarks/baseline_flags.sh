# Sourced by benchmarks/image_baselines.sh and benchmarks/xarm_axes.sh: `flags METHOD` prints the
# lerobot-train flags of an image baseline, so every table trains the same ACT.
# The policies' sizes. ACT: LeRobot's architecture, narrower (dim 128, 2 encoder + 1 decoder layers), no
# VAE (one expert, one mode), chunk 20 (ACT_CHUNK) with temporal ensembling (re-planned every step, as P3-PO), and
# lr 1e-4 for a backbone trained from scratch (LeRobot's 1e-5 suits a pretrained one). Diffusion:
# LeRobot's UNet at a quarter of its widths, two observation frames, DDIM with 10 inference steps (CPU
# evaluation), batch 32 in bf16 autocast where the CPU has bf16 units (38 samples/s against 30 at batch 16;
# fp32 25).
# ACT_AUG=1 adds LeRobot's own training-time image augmentation (--dataset.image_transforms.enable=true:
# 3 of colour jitter x4, sharpness, and a small affine shift/rotation per frame), the usual remedy for a
# backbone trained from scratch on 30 demonstrations; measured on the lift, it bought nothing in-domain
# (20/30 at 15k against 19/30 without; RESULTS.md, twenty-second session) for ~3x the data time.
# ACT_AMP=1 trains (and lerobot-eval then runs) ACT under bf16 autocast (--policy.use_amp=true): ~1.8x per
# update on a CPU with AMX (thirty-third session). bf16 autocast is only ever asked for where the CPU has
# bf16 units (amp below): without them torch emulates it, 11x slower a step for ACT (an AVX2 AMD EPYC,
# thirty-fourth session).
amp() {
  if grep -qwE 'amx_bf16|avx512_bf16' /proc/cpuinfo; then echo --policy.use_amp=true
  else echo "[baseline_flags] no bf16 units on this CPU: training in fp32" >&2; fi
}
flags() {
  case $1 in
    act|act_rgbd|act_2cam|act_128) echo --policy.type=act --policy.pretrained_backbone_weights=null --policy.dim_model=128 \
      --policy.n_heads=8 --policy.dim_feedforward=512 --policy.n_encoder_layers=2 --policy.n_decoder_layers=1 \
      --policy.use_vae=false --policy.chunk_size=${ACT_CHUNK:-20} --policy.n_action_steps=1 --policy.temporal_ensemble_coeff=0.01 \
      --policy.optimizer_lr=1e-4 --policy.optimizer_lr_backbone=1e-4 --batch_size=8 \
      ${ACT_AUG:+--dataset.image_transforms.enable=true} ${ACT_AMP:+$(amp)} ;;
    diffusion) echo --policy.type=diffusion --policy.pretrained_backbone_weights=null \
      --policy.down_dims='[128,256,512]' --policy.crop_shape='[84,84]' --policy.noise_scheduler_type=DDIM \
      --policy.use_group_norm=true --policy.num_inference_steps=10 --policy.n_obs_steps=2 --policy.horizon=16 --policy.n_action_steps=8 \
      $(amp) --batch_size=32 ;;
  esac
}

# train_baseline METHOD DIR LOG STEPS SAVE_FREQ REPO_ID ROOT [lerobot-train flags...]: trains the image
# baseline METHOD on the dataset at ROOT into DIR up to STEPS (a checkpoint every SAVE_FREQ), resuming
# from DIR's last checkpoint when a run was interrupted; nothing when DIR already holds STEPS.
train_baseline() {
  local m=$1 d=$2 log=$3 steps=$4 save=$5 repo=$6 root=$7 last
  shift 7
  last=$(.venv/bin/python -c 'import json, sys; print(json.load(open(sys.argv[1]))["step"])' \
    "$d/checkpoints/last/training_state/training_step.json" 2>/dev/null || echo 0)
  [ "$last" -ge "$steps" ] && return
  if [ -d "$d/checkpoints/last" ]; then
    echo "[baseline] $m: resuming $d at step $last of $steps"
    .venv/bin/lerobot-train --config_path="$d/checkpoints/last/pretrained_model/train_config.json" --resume=true \
      --steps="$steps" >> "$log" 2>&1
  else
    rm -rf "$d"
    echo "[baseline] $m: training $d ($steps steps)"
    # shellcheck disable=SC2046
    .venv/bin/lerobot-train $(flags "$m") --dataset.repo_id="$repo" --dataset.root="$root" --policy.device=cpu \
      --policy.push_to_hub=false --wandb.enable=false --num_workers=0 --steps="$steps" --save_freq="$save" \
      --log_freq=250 --output_dir="$d" "$@" > "$log" 2>&1
  fi
}
