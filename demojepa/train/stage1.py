"""`djepa train stage1`: the Dreamer Predictor `P_theta` on a pairs store (Algorithm 2, stage 1).

`E` is the frozen encoder of a stage-0 run (so goals live in the world model's latent space); every
frame of the paired episodes is encoded once. Pairs are split by whole pair per task (held-out
scenes: a pair is held out iff its target episode is in stage 0's validation split of the target
store, so the three stages hold out the same scenes); training uses the pairs of
`split.stage1_tasks` only (all tasks when empty). Loss
`||z_goal - LN(E(o^t_{k+n}))||^2` with the temporal perturbation delta ~ U(-r, r) on the source
current frame. Only `P_theta` is optimised. The run directory ends with `dreamer.{safetensors,json}`
and a copy of the encoder.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch

from demojepa.config import DemoJepaConfig
from demojepa.data import PairWindows
from demojepa.dreamer import DreamerPredictor
from demojepa.encoder_io import load_encoder
from demojepa.latents import PairLatents, pair_latents
from demojepa.runs import save_dreamer, save_encoder
from demojepa.train.loop import FitResult, default_device, fit, is_main_process, seed_everything


def stage_windows(latents: PairLatents, tasks: tuple[str, ...], field: str, n: int, r: int,
                  with_actions: bool = False) -> tuple[PairWindows, PairWindows | None]:
    """Training (perturbed) and validation (unperturbed) samples of the pairs whose task is in
    `tasks` (every task when empty); `field` names the config field in the error."""
    train_ids, val_ids = latents.task_ids(tasks, field)
    return (latents.windows(train_ids, n, r, with_actions),
            latents.windows(val_ids, n, 0, with_actions) if val_ids else None)


class Stage1Objective:
    """The goal loss d(P(z^t_k, z^s_k, z^s_{k+n}), E(o^t_{k+n})), d = mean squared (`"l2"`, the paper)
    or mean absolute (`"l1"`) error; validation reports the naive and copy-current goals on the same d."""

    def __init__(self, predictor: DreamerPredictor, loss: str = "l2"):
        self.module = predictor
        self.d = (lambda a, b: ((a - b) ** 2).mean()) if loss == "l2" else (lambda a, b: (a - b).abs().mean())

    def trainable(self):
        return list(self.module.parameters())

    def loss(self, batch, g):
        z_goal = self.module(batch["z_t"], batch["z_s"], batch["z_sn"])
        return self.d(z_goal, batch["goal"]), {}

    def validate(self, batch, g):
        loss, _ = self.loss(batch, g)
        naive = self.d(batch["z_sn"], batch["goal"])
        copy = self.d(batch["z_t"], batch["goal"])
        return {"loss": float(loss), "naive": float(naive), "copy_current": float(copy)}


def train_stage1(pairs_path: str, cfg: DemoJepaConfig, run_dir: str | Path, encoder_spec: str | Path, *,
                 max_steps: int | None = None, device: torch.device | None = None,
                 progress: Callable[[dict], None] | None = None,
                 encode_progress: Callable[[int, int], None] | None = None) -> FitResult:
    device = device or default_device()
    seed_everything(cfg.run.seed)
    encoder, enc_info = load_encoder(encoder_spec, hint=cfg.encoder)
    encoder.to(device)
    latents = pair_latents(pairs_path, encoder, cfg, device, encode_progress)
    ds, vds = stage_windows(latents, cfg.split.stage1_tasks, "split.stage1_tasks", cfg.stage1.n, cfg.stage1.r)
    predictor = DreamerPredictor(cfg.dreamer, encoder.cfg)
    config = {"stage": "stage1", "pairs": str(pairs_path), "encoder": enc_info.get("path"), **cfg.to_dict()}
    result = fit(Stage1Objective(predictor, cfg.stage1.loss), ds, cfg.stage1.optim, cfg.run, run_dir, config, val_dataset=vds,
                 device=device, max_steps=max_steps, progress=progress)
    if result.steps >= result.total_steps and is_main_process():
        run_dir = Path(run_dir)
        save_encoder(run_dir, encoder, cfg, enc_info)
        save_dreamer(run_dir, predictor,
                   {"dreamer": cfg.dreamer.model_dump(mode="json"),
                    "encoder": encoder.cfg.model_dump(mode="json"), "stage1": cfg.stage1.model_dump(mode="json"),
                    "split": cfg.split.model_dump(mode="json"), "config": cfg.to_dict(), "pairs": str(pairs_path),
                    "pairs_split": {"train": latents.train, "val": latents.val}, "data_key": cfg.data.key,
                    "step": result.steps})
    return result
