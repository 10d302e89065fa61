# One-GPU preset: a ViT-S/16 encoder at 128 px and a 12-layer, 384-wide world model.
name: base
encoder: {img_size: 128, patch_size: 16, tubelet: 2, embed_dim: 384, depth: 12, heads: 6, mlp_ratio: 4.0}
pretrain:
  frames: 8
  image_prob: 0.25
  predictor_dim: 192
  predictor_depth: 6
  predictor_heads: 6
  mask_blocks: 8
  optim: {batch_size: 32, lr: 4.25e-4, min_lr: 1.0e-6, weight_decay: 0.04, unit: epochs, total: 100, warmup: 5}
world_model: {dim: 384, depth: 12, heads: 6, mlp_ratio: 4.0, frame_causal: true, state_probe: true}
stage0:
  clip_probe_apart: true   # the state probe's gradient clipped apart from F_wm's (README, a stage 0 stuck at copy-last)
  frames: 8
  rollout_steps: 2
  loss: smooth_l1
  cache_latents: true
  optim: {batch_size: 32, lr: 4.25e-4, min_lr: 1.0e-6, weight_decay: 0.04, unit: epochs, total: 100, warmup: 5}
dreamer: {dim: 384, heads: 6, depth: 4, mlp_ratio: 4.0, up_dim: 64, init_std: 0.02, fusion: conv3d}
stage1:
  n: 2
  r: 1
  optim: {batch_size: 32, lr: 4.25e-4, min_lr: 1.0e-6, weight_decay: 0.04, unit: epochs, total: 100, warmup: 5}
stage2:
  stage0_weight: 0.5
  optim: {batch_size: 32, lr: 4.25e-4, min_lr: 1.0e-6, weight_decay: 0.04, unit: epochs, total: 100, warmup: 5}
split:   # the paper's simulation split: grounding = both stages, bridging = stage I only, zero-shot = neither
  stage1_tasks: [basketball_in_hoop, change_channel, close_box, push_button, pick_and_lift, slide_block_to_target, pick_up_cup]
  stage2_tasks: [basketball_in_hoop, change_channel, close_box]
plan: {horizon: 2, samples: 200, elites: 20, iterations: 5, momentum: 0.1, distance: l1, freeze_rotation: true}
imitate: {epsilon: 0.06, patience: 0, max_steps_factor: 2.0, grip_threshold: 0.3}
data: {key: rgb, val_fraction: 0.1, workers: 4, in_memory: true}
run: {seed: 0, log_every: 20, ckpt_every: 1000, keep_checkpoints: 2, bf16: true}
