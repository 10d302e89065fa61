"""`djepa train stage2`: action co-training (Algorithm 2, stage 2).

`P_theta` (a stage-1 run) is frozen and gives the latent goal of each target window; `F_wm` (from
a stage-0 run, same encoder) is fine-tuned so that its rollout with the recorded target actions
reaches it:  L_plan = ||F_wm(z^t_k, s^t_k, a^t_{k:k+n-1}) - z_goal||^2  (the last of the n
predicted frames), plus `stage2.stage0_weight` x the stage-0 loss on the same window (keeps the
dynamics). Trains on the pairs of `split.stage2_tasks`. The run directory ends with
`world_model.*` (the fine-tuned `F_wm`, loadable like a stage-0 run), `encoder.*` and `dreamer.*`:
everything the planner needs.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch

from demojepa.checkpoint import CheckpointError
from demojepa.config import DemoJepaConfig
from demojepa.encoder_io import same_weights
from demojepa.latents import pair_latents
from demojepa.runs import DREAMER, ENCODER, copy_models, load_dreamer, load_world_model, save_world_model
from demojepa.train.loop import FitResult, default_device, fit, is_main_process, seed_everything
from demojepa.train.stage1 import stage_windows
from demojepa.world_model import check_view_weights


class Stage2Objective:
    def __init__(self, wm, predictor, cfg: DemoJepaConfig):
        self.module, self.predictor, self.cfg = wm, predictor, cfg

    def trainable(self):
        return list(self.module.parameters())

    def _losses(self, batch) -> dict:
        with torch.no_grad():
            z_goal = self.predictor(batch["z_t"], batch["z_s"], batch["z_sn"])
        n = self.cfg.stage1.n
        z_pred = self.module.rollout(batch["z_t"], batch["state"][:, 0], batch["action"][:, :n])[:, -1]
        out = {"plan": ((z_pred - z_goal) ** 2).mean()}
        if self.cfg.stage2.stage0_weight > 0:
            c = self.cfg.stage0
            parts = self.module.losses(batch["h"], batch["state"], batch["action"], min(c.rollout_steps, n),
                                       c.loss, c.smooth_l1_beta, c.view_weights)
            out["stage0"] = parts["tf"] + c.rollout_weight * parts.get("rollout", 0.0)
        return out

    def loss(self, batch, g):
        parts = self._losses(batch)
        loss = parts["plan"] + self.cfg.stage2.stage0_weight * parts.get("stage0", 0.0)
        return loss, {k: float(v.detach()) for k, v in parts.items()}

    def validate(self, batch, g):
        return {k: float(v) for k, v in self._losses(batch).items()}


def train_stage2(pairs_path: str, cfg: DemoJepaConfig, run_dir: str | Path, stage0: str | Path, stage1: str | Path, *,
                 max_steps: int | None = None, device: torch.device | None = None,
                 progress: Callable[[dict], None] | None = None,
                 encode_progress: Callable[[int, int], None] | None = None) -> FitResult:
    device = device or default_device()
    seed_everything(cfg.run.seed)
    encoder, wm, wm_meta = load_world_model(stage0, device)
    check_view_weights(cfg.stage0.view_weights, encoder.cfg.views, "stage0.view_weights")
    enc1, predictor, p_meta = load_dreamer(stage1, device)
    if not same_weights(encoder, enc1):
        raise CheckpointError(f"the stage-1 run {stage1} was trained on another encoder than the stage-0 run "
                              f"{stage0}; train stage 1 with --encoder {stage0}")
    if p_meta["stage1"]["n"] != cfg.stage1.n:
        raise CheckpointError(f"stage1.n is {cfg.stage1.n} in this config but the predictor was trained with "
                              f"n = {p_meta['stage1']['n']}")
    wm.requires_grad_(True).train()
    latents = pair_latents(pairs_path, encoder, cfg, device, encode_progress)
    ds, vds = stage_windows(latents, cfg.split.stage2_tasks, "split.stage2_tasks", cfg.stage1.n, cfg.stage1.r,
                            with_actions=True)
    config = {"stage": "stage2", "pairs": str(pairs_path), "stage0": str(stage0), "stage1": str(stage1),
              **cfg.to_dict()}
    result = fit(Stage2Objective(wm, predictor, cfg), ds, cfg.stage2.optim, cfg.run, run_dir, config,
                 val_dataset=vds, device=device, max_steps=max_steps, progress=progress)
    if result.steps >= result.total_steps and is_main_process():
        run_dir = Path(run_dir)
        copy_models(run_dir, (stage0, ENCODER), (stage1, DREAMER))
        save_world_model(run_dir, wm,
                   {**wm_meta, "stage2": cfg.stage2.model_dump(mode="json"), "stage1_run": str(stage1),
                    "stage0_run": str(stage0), "pairs": str(pairs_path), "step": result.steps})
    return result
