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
world_model: {dim: 384, depth: 12, heads: 6, mlp_ratio: 4.0, frame_causal: true}
stage0:
  frames: 8
  rollout_steps: 2
  loss: smooth_l1
  cache_latents: true
  optim: {batch_size: 32, lr: 4.25e-4, min_lr: 1.0e-6, weight_decay: 0.04, unit: epochs, total: 100, warmup: 5}
data: {key: rgb, val_fraction: 0.1, workers: 4, in_memory: true}
run: {seed: 0, log_every: 20, ckpt_every: 1000, keep_checkpoints: 2, bf16: true}
