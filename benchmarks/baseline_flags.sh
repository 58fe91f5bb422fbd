# Sourced by benchmarks/image_baselines.sh and benchmarks/xarm_axes.sh: `flags METHOD` prints the
# lerobot-train flags of an image baseline, so every table trains the same ACT.
# The policies' sizes. ACT: LeRobot's architecture, narrower (dim 128, 2 encoder + 1 decoder layers), no
# VAE (one expert, one mode), chunk 20 with temporal ensembling (re-planned every step, as P3-PO), and
# lr 1e-4 for a backbone trained from scratch (LeRobot's 1e-5 suits a pretrained one). Diffusion:
# LeRobot's UNet at a quarter of its widths, two observation frames, DDIM with 10 inference steps (CPU
# evaluation), batch 32 in bf16 autocast (38 samples/s against 30 at batch 16; fp32 25).
flags() {
  case $1 in
    act|act_rgbd) echo --policy.type=act --policy.pretrained_backbone_weights=null --policy.dim_model=128 \
      --policy.n_heads=8 --policy.dim_feedforward=512 --policy.n_encoder_layers=2 --policy.n_decoder_layers=1 \
      --policy.use_vae=false --policy.chunk_size=20 --policy.n_action_steps=1 --policy.temporal_ensemble_coeff=0.01 \
      --policy.optimizer_lr=1e-4 --policy.optimizer_lr_backbone=1e-4 --batch_size=8 ;;
    diffusion) echo --policy.type=diffusion --policy.pretrained_backbone_weights=null \
      --policy.down_dims='[128,256,512]' --policy.crop_shape='[84,84]' --policy.noise_scheduler_type=DDIM \
      --policy.use_group_norm=true --policy.num_inference_steps=10 --policy.n_obs_steps=2 --policy.horizon=16 --policy.n_action_steps=8 \
      --policy.use_amp=true --batch_size=32 ;;
  esac
}
