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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from demojepa.checkpoint import save_model
from demojepa.config import DemoJepaConfig, DreamerConfig
from demojepa.data import DataError, PairWindows, StoreFrames, split_episodes
from demojepa.dreamer import DreamerPredictor
from demojepa.encoder import VisionTransformer
from demojepa.encoder_io import load_encoder, load_with_encoder
from demojepa.train.encoder import export_encoder
from demojepa.train.loop import FitResult, default_device, fit, is_main_process, seed_everything
from demojepa.train.stage0 import encode_source
from pipelines.pairs import open_pairs


@dataclass
class PairLatents:
    """Latents of every paired episode, and which pairs are train / validation, with their tasks."""

    h_t: torch.Tensor
    h_s: torch.Tensor
    pairs: list[tuple[int, int, np.ndarray]]
    tasks: list[str]
    train: list[int]
    val: list[int]
    states: torch.Tensor | None = None     # target rows' states / actions (stage 2), when the store has them
    actions: torch.Tensor | None = None

    def windows(self, ids: list[int], n: int, r: int, with_actions: bool = False) -> PairWindows:
        """Stage-1 (or, `with_actions`, stage-2) samples of the pairs `ids`."""
        if with_actions and self.actions is None:
            raise DataError("the pairs' target store has no actions; stage 2 needs the target arm's actions")
        return PairWindows(self.h_t, self.h_s, [self.pairs[i] for i in ids], n, r,
                           self.states if with_actions else None, self.actions if with_actions else None)


def pair_latents(pairs_path: str, encoder: VisionTransformer, cfg: DemoJepaConfig, device,
                 progress: Callable[[int, int], None] | None = None) -> PairLatents:
    pairs = open_pairs(pairs_path)
    meta = pairs.store.meta_table()
    n_pairs = pairs.n_pairs
    if not n_pairs:
        raise DataError(f"pairs store {pairs_path} holds no pairs")
    lengths = [pairs.store.episode_slice(i).stop - pairs.store.episode_slice(i).start for i in range(n_pairs)]
    if max(lengths) <= cfg.stage1.n:
        raise DataError(f"stage1.n = {cfg.stage1.n} is not shorter than any paired episode "
                        f"(longest {max(lengths)} frames)")
    t_eps = [int(e) for e in meta["target_episode"]]
    # a pair is held out iff its target episode is: the same scenes as stage 0's split of that store
    held_out = set(split_episodes(pairs.target, cfg.data.val_fraction, cfg.run.seed).val)
    val = [p for p in range(n_pairs) if t_eps[p] in held_out]
    train = [p for p in range(n_pairs) if t_eps[p] not in held_out]
    s_eps = [int(e) for e in meta["source_episode"]]
    key = cfg.data.key
    has_actions = "action" in pairs.target.keys
    t_src = StoreFrames(pairs.target.path, t_eps, key, in_memory=True, need_actions=has_actions)
    s_src = StoreFrames(pairs.source.path, s_eps, key, in_memory=True, need_actions=False)
    encoder.check_frames(*t_src.frame_shape[:2])
    encoder.check_frames(*s_src.frame_shape[:2])
    h_t = encode_source(encoder, t_src, device, progress)
    h_s = encode_source(encoder, s_src, device, progress)
    maps = [pairs.pair(i)["frame_map"] for i in range(n_pairs)]
    rows = [(int(t_src.offsets[i]), int(s_src.offsets[i]), np.asarray(maps[i])) for i in range(n_pairs)]
    states = torch.from_numpy(t_src.all_rows("state").astype(np.float32)) if has_actions else None
    actions = torch.from_numpy(t_src.all_rows("action").astype(np.float32)) if has_actions else None
    return PairLatents(h_t, h_s, rows, [str(t) for t in meta["task"]], train, val, states, actions)


def stage_windows(latents: PairLatents, tasks: tuple[str, ...], field: str, n: int, r: int,
                  with_actions: bool = False) -> tuple[PairWindows, PairWindows | None]:
    """Training (perturbed) and validation (unperturbed) samples of the pairs whose task is in
    `tasks` (every task when empty); `field` names the config field in the error."""
    def select(ids):
        return [i for i in ids if not tasks or latents.tasks[i] in tasks]

    train_ids, val_ids = select(latents.train), select(latents.val)
    if not train_ids:
        raise DataError(f"no training pairs: none of the pairs' tasks ({sorted(set(latents.tasks))}) is in "
                        f"{field} {list(tasks)}")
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
        export_encoder(run_dir, encoder, cfg, enc_info)
        save_model(run_dir / "dreamer", predictor.state_dict(),
                   {"kind": "dreamer", "dreamer": cfg.dreamer.model_dump(mode="json"),
                    "encoder": encoder.cfg.model_dump(mode="json"), "stage1": cfg.stage1.model_dump(mode="json"),
                    "split": cfg.split.model_dump(mode="json"), "config": cfg.to_dict(), "pairs": str(pairs_path),
                    "pairs_split": {"train": latents.train, "val": latents.val}, "data_key": cfg.data.key,
                    "step": result.steps})
    return result


def load_stage1(path: str | Path, device: torch.device | None = None) -> tuple[VisionTransformer, DreamerPredictor, dict]:
    """Encoder and Dreamer Predictor of a finished stage-1 (or stage-2) run."""
    return load_with_encoder(path, "dreamer", lambda meta, enc: DreamerPredictor(DreamerConfig(**meta["dreamer"]), enc),
                             device)
