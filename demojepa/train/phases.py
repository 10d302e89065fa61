"""The first phase of a two-phase baseline (XSkill's skill discovery, VPP's video model): both arms'
videos of the stage-I tasks as pooled latents, and its resumable training in a directory of the run."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch

from demojepa.config import DemoJepaConfig
from demojepa.data import DataError
from demojepa.latents import PairLatents, pool_grid
from demojepa.train.loop import FitResult, fit


def both_arms_videos(latents: PairLatents, encoder, cfg: DemoJepaConfig, section: str, pool: int, label: Callable):
    """A first phase's data (XSkill's skill discovery, VPP's video model): both arms' videos of the
    pairs of `split.stage1_tasks` (all when empty), latents pooled to `pool` x `pool` tokens, target
    rows then source rows stacked; (pooled rows, training episodes, held-out episodes), an episode =
    (first row, length, `label(pair, arm)`; arm 0 target, 1 source)."""
    if cfg.policy.vision != "latents":
        raise DataError(f"{section} learns on the encoder's latents: policy.vision must be latents")
    g = encoder.cfg.img_size // encoder.cfg.patch_size
    if g % pool:
        raise DataError(f"{section}.pool {pool} must divide the encoder's {g}x{g} patch grid")
    n_t = len(latents.h_t)

    def episodes(ids):
        out = []
        for i in ids:
            t0, s0, fm = latents.pairs[i]
            out += [(t0, len(fm), label(i, 0)), (n_t + s0, latents.source_length(i), label(i, 1))]
        return out

    train_ids, val_ids = latents.task_ids(cfg.split.stage1_tasks, "split.stage1_tasks")
    train, val = episodes(train_ids), episodes(val_ids)
    return torch.cat([pool_grid(latents.h_t, pool), pool_grid(latents.h_s, pool)]), train, val


def fit_first_phase(objective, dataset_cls, data: tuple, section, cfg: DemoJepaConfig, run_dir: Path, name: str,
                    stage: str, **fit_kw) -> FitResult:
    """Train (or resume) a baseline's first phase `stage` in `run_dir/name` on `both_arms_videos`'
    data, `dataset_cls(pooled, episodes, section)` its samples, `section.optim` its schedule."""
    pooled, train, val = data
    config = {**cfg.to_dict(), "stage": stage}
    return fit(objective, dataset_cls(pooled, train, section), section.optim, cfg.run, run_dir / name, config,
               val_dataset=dataset_cls(pooled, val, section) if val else None, **fit_kw)
