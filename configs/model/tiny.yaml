# CPU preset: a few minutes on 2 cores; the tests and the quick start use it.
name: tiny
encoder: {img_size: 128, patch_size: 16, tubelet: 2, embed_dim: 96, depth: 4, heads: 4, mlp_ratio: 4.0}
pretrain:
  frames: 4
  image_prob: 0.25
  predictor_dim: 64
  predictor_depth: 2
  predictor_heads: 4
  mask_blocks: 4
  optim: {batch_size: 8, lr: 1.0e-3, min_lr: 1.0e-5, weight_decay: 0.04, unit: steps, total: 500, warmup: 20}
world_model: {dim: 128, depth: 4, heads: 4, mlp_ratio: 4.0, frame_causal: true, state_probe: true}
stage0:
  clip_probe_apart: true   # the state probe's gradient clipped apart from F_wm's (README, a stage 0 stuck at copy-last)
  frames: 4
  rollout_steps: 2
  loss: smooth_l1         # quadratic below 0.05: most tokens do not move, see demojepa/world_model.py
  cache_latents: true
  optim: {batch_size: 16, lr: 1.0e-3, min_lr: 1.0e-5, weight_decay: 0.04, unit: steps, total: 800, warmup: 20}
dreamer: {dim: 128, heads: 4, depth: 4, mlp_ratio: 4.0, up_dim: 64, init_std: 0.02, fusion: conv3d}
stage1:
  n: 2
  r: 1
  optim: {batch_size: 16, lr: 1.0e-3, min_lr: 1.0e-5, weight_decay: 0.04, unit: steps, total: 400, warmup: 20}
stage2:
  stage0_weight: 0.5
  optim: {batch_size: 16, lr: 3.0e-4, min_lr: 1.0e-5, weight_decay: 0.04, unit: steps, total: 200, warmup: 10}
split: {stage1_tasks: [], stage2_tasks: []}   # every task in both stages (the paper's split: base / paper)
plan: {horizon: 2, samples: 64, elites: 8, iterations: 3, momentum: 0.1, distance: l1, freeze_rotation: true}
imitate: {epsilon: 0.06, patience: 0, max_steps_factor: 2.0, grip_threshold: 0.3}
data: {key: rgb, val_fraction: 0.15, workers: 0, in_memory: true}
run: {seed: 0, log_every: 10, ckpt_every: 200, keep_checkpoints: 2}
