# The paper's training tables (appendix "Training Details"): crop 256, patch 16, tubelet 2, 8 context
# frames at 5 fps, AdamW lr 4.25e-4, 15 warm-up of 315 epochs, weight decay 0.04, no augmentation;
# stage-0 predictor depth 24, width 1024, 16 heads, frame-causal, batch 24 per GPU. The encoder is a
# ViT-L/16 with RoPE (V-JEPA 2 layout; load its weights with --encoder path/to/vitl.pt).
name: paper
encoder: {img_size: 256, patch_size: 16, tubelet: 2, embed_dim: 1024, depth: 24, heads: 16, mlp_ratio: 4.0}
pretrain:
  frames: 8
  image_prob: 0.25
  predictor_dim: 384
  predictor_depth: 12
  predictor_heads: 12
  mask_blocks: 8
  optim: {batch_size: 24, lr: 4.25e-4, min_lr: 1.0e-6, weight_decay: 0.04, unit: epochs, total: 315, warmup: 15}
world_model: {dim: 1024, depth: 24, heads: 16, mlp_ratio: 4.0, frame_causal: true, residual: false}
stage0:
  frames: 8
  rollout_steps: 2
  loss: l1
  cache_latents: false
  optim: {batch_size: 24, lr: 4.25e-4, min_lr: 1.0e-6, weight_decay: 0.04, unit: epochs, total: 315, warmup: 15}
dreamer: {dim: 1024, heads: 16, depth: 4, mlp_ratio: 4.0, up_dim: 64, init_std: 0.02, fusion: conv3d}
stage1:
  n: 2
  r: 1
  optim: {batch_size: 16, lr: 4.25e-4, min_lr: 1.0e-6, weight_decay: 0.04, unit: epochs, total: 315, warmup: 15}
stage2:
  stage0_weight: 0.5
  optim: {batch_size: 16, lr: 4.25e-4, min_lr: 1.0e-6, weight_decay: 0.04, unit: epochs, total: 315, warmup: 15}
split:   # the paper's simulation split: grounding = both stages, bridging = stage I only, zero-shot = neither
  stage1_tasks: [basketball_in_hoop, change_channel, close_box, push_button, pick_and_lift, slide_block_to_target, pick_up_cup]
  stage2_tasks: [basketball_in_hoop, change_channel, close_box]
# The paper gives no CEM settings; these are V-JEPA 2-AC-scale (800 samples, 10 elites, 10 iterations).
plan: {horizon: 2, samples: 800, elites: 10, iterations: 10, momentum: 0.1, distance: l1, freeze_rotation: true}
imitate: {epsilon: 0.06, patience: 0, max_steps_factor: 2.0, grip_threshold: 0.3}
data: {key: rgb, val_fraction: 0.1, workers: 8, in_memory: false}
run: {seed: 0, log_every: 50, ckpt_every: 2000, keep_checkpoints: 3, bf16: true}
