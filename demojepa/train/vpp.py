"""`djepa train vpp`: VPP's two phases on our pairs store (issue 19; models in `demojepa.vpp`).

1. The video model (`run_dir/video_model`, resumable): future latents from the current frame and the task,
   on both arms' videos of `split.stage1_tasks` (the tasks whose paired videos stage I sees; the
   arms half and half, as every pair has one episode of each), training pairs only.
2. Action learning (`run_dir`, `demojepa.train.policy`): the frozen video model's predictive
   features of every target frame (computed once), a Video Former and the Diffusion Policy trained
   jointly on the target demos of `split.stage2_tasks`, as DP is.

The run ends with `video.*`, `former.*`, `policy.*`, `encoder.*`.
"""

from __future__ import annotations

from pathlib import Path

import torch

from demojepa.config import DemoJepaConfig
from demojepa.data import DataError
from demojepa.latents import PairLatents, pool_grid
from demojepa.train.loop import fit
from demojepa.vpp import LatentVideoModel, VideoClips, VideoObjective, VPPAdapter


def _episodes(latents: PairLatents, ids: list[int], tasks: list[str]) -> list[tuple[int, int, int]]:
    """(first row in the stacked target + source rows, length, task id) of both sides of pairs `ids`."""
    n_t, out = len(latents.h_t), []
    for i in ids:
        if latents.tasks[i] in tasks:
            t0, s0, fm = latents.pairs[i]
            task = tasks.index(latents.tasks[i])
            out += [(t0, len(fm), task), (n_t + s0, latents.source_length(i), task)]
    return out


def prepare_vpp(latents: PairLatents, encoder, cfg: DemoJepaConfig, run_dir: Path, *, device=None,
                max_steps=None, progress=None):
    """The video model (resumed in `run_dir/video_model`); (adapter, its FitResult), adapter None while unfinished."""
    if cfg.policy.vision != "latents":
        raise DataError("VPP's video model predicts the encoder's latents: policy.vision must be latents")
    c = cfg.vpp
    g = encoder.cfg.img_size // encoder.cfg.patch_size
    if g % c.pool:
        raise DataError(f"vpp.pool {c.pool} must divide the encoder's {g}x{g} patch grid")
    tasks = sorted(set(cfg.split.stage1_tasks) or set(latents.tasks))
    pooled = torch.cat([pool_grid(latents.h_t, c.pool), pool_grid(latents.h_s, c.pool)])
    train_eps, val_eps = _episodes(latents, latents.train, tasks), _episodes(latents, latents.val, tasks)
    if not train_eps:
        raise DataError(f"no videos for the video model: no training pair of tasks {tasks}")
    model = LatentVideoModel(c, encoder.cfg, tasks)
    rows = torch.cat([torch.arange(r0, r0 + L) for r0, L, _ in train_eps])
    model.scale.fill_(float(pooled[rows].std()))
    config = {**cfg.to_dict(), "stage": "vpp-video"}
    result = fit(VideoObjective(model), VideoClips(pooled, train_eps, c), c.optim, cfg.run, run_dir / "video_model", config,
                 val_dataset=VideoClips(pooled, val_eps, c) if val_eps else None, device=device,
                 max_steps=max_steps, progress=progress)
    if result.steps < result.total_steps:
        return None, result
    model = model.cpu().eval().requires_grad_(False)
    return VPPAdapter(model, cfg.vpp, cfg.policy.dim, cfg.policy.heads,
                      {"step": result.steps, "validation": result.val}), result
