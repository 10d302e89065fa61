"""`djepa train encoder`: V-JEPA pretraining of `E` on a store's frames (`demojepa.vjepa`).

The run directory holds the training checkpoints, logs and, at the end, `encoder.safetensors` +
`encoder.json`: the EMA target encoder, the `E` every later stage loads frozen.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch

from demojepa.checkpoint import save_model
from demojepa.config import DemoJepaConfig
from demojepa.data import ClipDataset, StoreFrames, split_episodes, split_seed
from demojepa.vjepa import VJEPA
from demojepa.runs import ENCODER, encoder_meta
from demojepa.train.loop import FitResult, is_main_process, fit, seed_everything
from pipelines.store import EpisodeStore


class EncoderObjective:
    def __init__(self, cfg: DemoJepaConfig):
        self.module = VJEPA(cfg.encoder, cfg.pretrain)

    def trainable(self):
        return self.module.trainable()

    def loss(self, batch, g):
        return self.module.loss(batch, g)

    def validate(self, batch, g):
        loss, _ = self.module.loss(batch, g)
        return {"loss": float(loss)}

    def after_step(self, progress: float) -> None:
        self.module.update_target(progress)


def train_encoder(store: str, cfg: DemoJepaConfig, run_dir: str | Path, *, max_steps: int | None = None,
                  device: torch.device | None = None, progress: Callable[[dict], None] | None = None) -> FitResult:
    seed_everything(cfg.run.seed)
    with EpisodeStore.open(store) as s:
        split = split_episodes(s, cfg.data.val_fraction, split_seed(cfg))
    train = StoreFrames(store, split.train, cfg.data.key, cfg.data.in_memory, need_actions=False)
    H, W = train.frame_shape[:2]
    objective = EncoderObjective(cfg)
    objective.module.encoder.check_frames(H, W)
    val = StoreFrames(store, split.val, cfg.data.key, cfg.data.in_memory, need_actions=False) if split.val else None
    ds = ClipDataset(train, cfg.pretrain.frames, cfg.pretrain.image_prob)
    vds = ClipDataset(val, cfg.pretrain.frames) if val else None
    config = {"stage": "encoder", "store": str(store), **cfg.to_dict()}
    result = fit(objective, ds, cfg.pretrain.optim, cfg.run, run_dir, config, val_dataset=vds,
                 workers=cfg.data.workers, device=device, max_steps=max_steps, progress=progress)
    if result.steps >= result.total_steps and is_main_process():
        save_model(Path(run_dir) / ENCODER, objective.module.target_encoder.state_dict(),
                   encoder_meta(cfg, store, result.steps))
    return result
