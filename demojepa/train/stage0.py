"""`djepa train stage0`: the action-conditioned world model `F_wm` on a target store.

`E` is frozen (loaded from `--encoder`: a `djepa train encoder` run or a V-JEPA 2 file). Targets
are the layer-normed per-frame latents `h_t = LN(E(o_t))`; with `stage0.cache_latents` every frame
of the split is encoded once up front (no augmentation, so this is exact and much faster),
otherwise each batch is encoded on the fly. The loss is teacher-forcing L1 plus
`rollout_weight` x rollout L1 (`WorldModel.losses`; stacked views weighed by `view_weights`), plus
`probe_weight` x the state probe's loss when the world model has one. At the end the run directory holds
`world_model.{safetensors,json}` and `encoder.{safetensors,json}`: everything the evaluation and the
planner load (`demojepa.runs.load_world_model`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch

from demojepa.config import DemoJepaConfig
from demojepa.data import DataError, StoreFrames, WindowDataset, split_episodes, split_seed
from demojepa.encoder import VisionTransformer
from demojepa.encoder_io import load_encoder
from demojepa.latents import encode_source
from demojepa.runs import save_encoder, save_world_model
from demojepa.train.loop import FitResult, is_main_process, default_device, fit, seed_everything
from demojepa.world_model import WorldModel, check_view_weights
from pipelines.store import EpisodeStore


PRETRAINED_ENCODER = "encoder_pretrain"  # where train_stage0 pretrains an encoder when given none
LEARNT_RATIO = 0.95   # a stage 0 whose held-out one-step error is above this x copy-last's has learnt ~nothing
# the recipe's early look (scripts/closed_loop.sh): a stage 0 still at ESCAPE_RATIO x copy-last's error at
# step ESCAPE_STEP is set aside for the next seed. Measured (README, a stage 0 stuck at copy-last): the stuck
# run 1.013 at 1500 (1.006 at 6000); the four that left copy-last 0.77-0.95 at 1500 (0.57-0.68 at 6000)
ESCAPE_STEP, ESCAPE_RATIO = 1500, 0.98


def copy_last_ratio(val: dict | None) -> float | None:
    """The held-out one-step error over copying the current frame (validation's `val_tf` /
    `val_copy_last`; None without validation). Under 1 the world model predicts the next frame's
    latents better than copy-last; near 1 it has learnt nothing a planner can steer by: a stage 0 can
    stay there for its whole run (README: the twin camera's rerun ended at 1.006 after 6000 steps,
    where the same recipe had reached 0.70), and every evaluation built on it is then wasted."""
    if not val or "val_tf" not in val or not val.get("val_copy_last"):
        return None
    return float(val["val_tf"]) / float(val["val_copy_last"])


def not_learnt(val: dict | None, limit: float = LEARNT_RATIO) -> str | None:
    """The line telling the user a stage 0 has learnt next to nothing to plan with (its
    `copy_last_ratio` at `limit` or above), or None. Shared by `djepa train stage0`'s warning on a
    finished run and the closed-loop recipe's checks (scripts/closed_loop.sh: `ESCAPE_RATIO` at
    `ESCAPE_STEP`, then `LEARNT_RATIO` at the end)."""
    ratio = copy_last_ratio(val)
    if ratio is None or ratio < limit:
        return None
    return (f"the world model predicts held-out frames at {ratio:.3f} x the error of copying the current one "
            f"(>= {limit}): it has learnt next to nothing to plan with; train it again with another "
            f"run.seed (data.split_seed=<this run's seed> keeps its held-out scenes; README, a stage 0 stuck "
            f"at copy-last)")


class Stage0Objective:
    def __init__(self, wm: WorldModel, encoder: VisionTransformer | None, cfg: DemoJepaConfig):
        self.module, self.encoder, self.cfg = wm, encoder, cfg

    def trainable(self):
        return list(self.module.parameters())

    def clip_groups(self):
        """F_wm's parameters and, with `stage0.clip_probe_apart`, the state probe's apart: the probe
        shares no weight with F_wm, but its gradient is ~30x F_wm's, so under one global clip it decides
        how much of F_wm's update survives (README, a stage 0 stuck at copy-last)."""
        probe = self.module.state_probe
        if probe is None or not self.cfg.stage0.clip_probe_apart:
            return {"": self.trainable()}
        ids = {id(p) for p in probe.parameters()}
        return {"": [p for p in self.trainable() if id(p) not in ids], "probe": list(probe.parameters())}

    def _h(self, batch):
        if "h" in batch:
            return batch["h"]
        with torch.no_grad():
            return self.encoder.latents(batch["rgb"])

    def _losses(self, h, batch, plain: bool = False):
        """The world model's losses on a window, plus the state probe's when it has one; `plain`: mean L1
        over every channel (validation), whatever the training loss and its view weights."""
        c, wm = self.cfg.stage0, self.module
        kind, view_weights = ("l1", None) if plain else (c.loss, c.view_weights)
        parts = wm.losses(h, batch["state"], batch["action"], c.rollout_steps, kind, c.smooth_l1_beta, view_weights)
        if wm.state_probe is not None:
            parts["probe"] = wm.probe_loss(h, batch["state"])
        return parts

    def loss(self, batch, g):
        parts = self._losses(self._h(batch), batch)
        c = self.cfg.stage0
        loss = parts["tf"] + c.rollout_weight * parts.get("rollout", 0.0) + c.probe_weight * parts.get("probe", 0.0)
        return loss, {k: float(v.detach()) for k, v in parts.items()}

    def validate(self, batch, g):
        h = self._h(batch)   # plain L1, comparable to copy-last
        parts = self._losses(h, batch, plain=True)
        copy_last = (h[:, :-1] - h[:, 1:]).abs().mean()
        out = {**{k: float(v) for k, v in parts.items()}, "copy_last": float(copy_last)}
        if self.module.state_probe is not None:   # the probe's tool-position error in mm
            xyz = self.module.probe_state(h)[..., :3]
            out["probe_mm"] = float(1e3 * (xyz - batch["state"][..., :3]).norm(dim=-1).mean())
        return out


def train_stage0(store: str, cfg: DemoJepaConfig, run_dir: str | Path, encoder_spec: str | Path | None, *,
                 max_steps: int | None = None, device: torch.device | None = None,
                 progress: Callable[[dict], None] | None = None,
                 encode_progress: Callable[[int, int], None] | None = None,
                 pretrain_progress: Callable[[dict], None] | None = None) -> FitResult:
    """Train F_wm on `store`'s play episodes and stage-II demos with the frozen encoder `encoder_spec`
    (a run directory, its encoder.safetensors or a V-JEPA 2 file; None: pretrain one first on the
    same store, in `run_dir`/encoder_pretrain, resumable like every run)."""
    if encoder_spec is None:
        from demojepa.train.encoder import train_encoder

        encoder_spec = Path(run_dir) / PRETRAINED_ENCODER
        train_encoder(store, cfg, encoder_spec, progress=pretrain_progress)
    device = device or default_device()
    seed_everything(cfg.run.seed)
    encoder, enc_info = load_encoder(encoder_spec, hint=cfg.encoder)
    check_view_weights(cfg.stage0.view_weights, encoder.cfg.views, "stage0.view_weights")
    with EpisodeStore.open(store) as s:
        # play episodes + the demos of the stage-II tasks (bridging / zero-shot tasks get no actions)
        split = split_episodes(s, cfg.data.val_fraction, split_seed(cfg), cfg.split.stage2_tasks)
    if not split.train:
        raise DataError(f"{store}: nothing to train stage 0 on: no play episodes and no demos of the stage-II "
                        f"tasks {list(cfg.split.stage2_tasks)}")
    train = StoreFrames(store, split.train, cfg.data.key, cfg.data.in_memory or cfg.stage0.cache_latents)
    encoder.check_frames(*train.frame_shape[:2])
    val = (StoreFrames(store, split.val, cfg.data.key, cfg.data.in_memory or cfg.stage0.cache_latents)
           if split.val else None)
    enc_cfg = encoder.cfg
    wm = WorldModel(cfg.world_model, enc_cfg)
    wm.set_normalisation(torch.from_numpy(train.all_rows("state")), torch.from_numpy(train.all_rows("action")))
    encoder.to(device)
    if cfg.stage0.cache_latents:   # frames are not read again: keep only their latents in RAM
        ds = WindowDataset(train, cfg.stage0.frames, encode_source(encoder, train, device, encode_progress))
        vds = WindowDataset(val, cfg.stage0.frames, encode_source(encoder, val, device)) if val else None
        for source in (train, val) if val else (train,):
            source.release(cfg.data.key)
    else:
        ds = WindowDataset(train, cfg.stage0.frames)
        vds = WindowDataset(val, cfg.stage0.frames) if val else None
    objective = Stage0Objective(wm, encoder, cfg)
    config = {"stage": "stage0", "store": str(store), "encoder": enc_info.get("path"),
              "encoder_step": enc_info.get("step"), **cfg.to_dict()}
    result = fit(objective, ds, cfg.stage0.optim, cfg.run, run_dir, config, val_dataset=vds,
                 workers=cfg.data.workers, device=device, max_steps=max_steps, progress=progress)
    if result.steps >= result.total_steps and is_main_process():
        run_dir = Path(run_dir)
        save_encoder(run_dir, encoder, cfg, enc_info)
        save_world_model(run_dir, wm,
                   {"world_model": cfg.world_model.model_dump(mode="json"),
                    "encoder": enc_cfg.model_dump(mode="json"), "stage0": cfg.stage0.model_dump(mode="json"),
                    "config": cfg.to_dict(), "store": str(Path(store).resolve()),   # absolute: evaluations run anywhere
                    "split": {"train": split.train, "val": split.val},
                    "robot": train.robot, "fps": train.fps, "data_key": cfg.data.key, "step": result.steps})
    return result
