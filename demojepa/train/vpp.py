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
from demojepa.latents import PairLatents
from demojepa.train.phases import both_arms_videos, fit_first_phase
from demojepa.vpp import LatentVideoModel, VideoClips, VideoObjective, VPPAdapter


def prepare_vpp(latents: PairLatents, encoder, cfg: DemoJepaConfig, run_dir: Path, *, device=None,
                max_steps=None, progress=None):
    """The video model (resumed in `run_dir/video_model`); (adapter, its FitResult), adapter None
    while unfinished."""
    c = cfg.vpp
    tasks = sorted(set(cfg.split.stage1_tasks) or set(latents.tasks))
    data = both_arms_videos(latents, encoder, cfg, "vpp", c.pool, lambda i, arm: tasks.index(latents.tasks[i]))
    model = LatentVideoModel(c, encoder.cfg, tasks)
    pooled, train, _ = data
    model.scale.fill_(float(pooled[torch.cat([torch.arange(r0, r0 + L) for r0, L, _ in train])].std()))
    result = fit_first_phase(VideoObjective(model), VideoClips, data, c, cfg, run_dir, "video_model",
                             "vpp-video", device=device, max_steps=max_steps, progress=progress)
    if result.steps < result.total_steps:
        return None, result
    model = model.cpu().eval().requires_grad_(False)
    return VPPAdapter(model, c, cfg.policy.dim, cfg.policy.heads, {"step": result.steps, "validation": result.val}), result
