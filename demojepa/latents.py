"""Latents of stored frames, encoded once by the frozen encoder `E` (h = LN(E(o))): a store's rows
(`encode_source`) and every paired episode of a pairs store, with the held-out split of the pairs
(`pair_latents`). Training (stages 0-2) and evaluation read latents through here."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from demojepa.config import DemoJepaConfig
from demojepa.data import DataError, PairWindows, PolicyWindows, StoreFrames, split_episodes, split_seed
from demojepa.encoder import VisionTransformer, encode_in_batches
from pipelines.pairs import open_pairs


def pool_grid(z: torch.Tensor, pool: int) -> torch.Tensor:
    """Patch latents (..., g*g, D) on the encoder's g x g grid, averaged to (..., pool*pool, D)
    (`pool` must divide g): the few tokens per frame XSkill's and VPP's models see."""
    *lead, n, d = z.shape
    g = int(round(n ** 0.5))
    if g * g != n or g % pool:
        raise ValueError(f"cannot pool {n} patch tokens (a {g}x{g} grid?) to {pool}x{pool}")
    x = z.reshape(-1, g, g, d).permute(0, 3, 1, 2)
    x = torch.nn.functional.avg_pool2d(x, g // pool)
    return x.permute(0, 2, 3, 1).reshape(*lead, pool * pool, d)


def encode_source(encoder: VisionTransformer, source: StoreFrames, device, progress=None) -> torch.Tensor:
    """Latents h = LN(E(o)) of every row of `source`, in order, on the CPU."""
    return encode_in_batches(encoder.to(device), source.all_rows(source.key), device=device, progress=progress)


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
    frames: torch.Tensor | None = None     # target rows' frames (uint8), when asked for (a pixels policy)

    def source_length(self, i: int) -> int:
        """Rows of pair i's source episode (the source rows are stacked pair after pair)."""
        end = self.pairs[i + 1][1] if i + 1 < len(self.pairs) else len(self.h_s)
        return end - self.pairs[i][1]

    def task_ids(self, tasks, field: str) -> tuple[list[int], list[int]]:
        """(training, held-out) pairs whose task is in `tasks` (every task when empty); an error
        naming the config `field` when no training pair is left."""
        def select(ids):
            return [i for i in ids if not tasks or self.tasks[i] in tasks]

        train, val = select(self.train), select(self.val)
        if not train:
            raise DataError(f"no training pairs: none of the pairs' tasks ({sorted(set(self.tasks))}) is in "
                            f"{field} {list(tasks)}")
        return train, val

    def windows(self, ids: list[int], n: int, r: int, with_actions: bool = False) -> PairWindows:
        """Stage-1 (or, `with_actions`, stage-2) samples of the pairs `ids`."""
        if with_actions and self.actions is None:
            raise DataError("the pairs' target store has no actions; stage 2 needs the target arm's actions")
        return PairWindows(self.h_t, self.h_s, [self.pairs[i] for i in ids], n, r,
                           self.states if with_actions else None, self.actions if with_actions else None)


def pair_latents(pairs_path: str, encoder: VisionTransformer, cfg: DemoJepaConfig, device,
                 progress: Callable[[int, int], None] | None = None, keep_frames: bool = False) -> PairLatents:
    """Latents of both sides of every pair; a pair is held out iff its target episode is in the
    validation split of the target store (the same scenes as stage 0 holds out). `keep_frames`: the
    target rows' frames too."""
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
    held_out = set(split_episodes(pairs.target, cfg.data.val_fraction, split_seed(cfg)).val)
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
    frames = torch.from_numpy(np.ascontiguousarray(t_src.all_rows(key))) if keep_frames else None
    return PairLatents(h_t, h_s, rows, [str(t) for t in meta["task"]], train, val, states, actions, frames)


NO_ACTIONS = "the pairs' target store has no actions; an action policy learns the target arm's actions"


def check_policy_pairs(pairs_path: str, cfg: DemoJepaConfig) -> None:
    """Refuse, before encoding anything, pairs that cannot train a policy: no target actions, or no
    pair of `split.stage2_tasks`."""
    pairs = open_pairs(pairs_path)
    if "action" not in pairs.target.keys:
        raise DataError(NO_ACTIONS)
    tasks = sorted({str(t) for t in pairs.store.meta_table()["task"]})
    if cfg.split.stage2_tasks and not set(tasks) & set(cfg.split.stage2_tasks):
        raise DataError(f"no training pairs: none of the pairs' tasks ({tasks}) is in split.stage2_tasks "
                        f"{list(cfg.split.stage2_tasks)}")


def policy_windows(latents: PairLatents, cfg: DemoJepaConfig, n: int) -> tuple[PolicyWindows, PolicyWindows | None]:
    """Training (perturbed) and validation samples of the pairs of `split.stage2_tasks`."""
    if latents.actions is None:
        raise DataError(NO_ACTIONS)
    train, val = latents.task_ids(cfg.split.stage2_tasks, "split.stage2_tasks")
    p = cfg.policy

    def windows(ids, r):
        if p.vision == "pixels" and latents.frames is None:
            raise DataError("a pixels policy needs the target frames (pair_latents(..., keep_frames=True))")
        return PolicyWindows(latents.h_t, latents.h_s, [latents.pairs[i] for i in ids], latents.states,
                             latents.actions, p.horizon, p.obs_frames, n, r, with_goal=p.goal,
                             frames=latents.frames if p.vision == "pixels" else None,
                             tasks=[latents.tasks[i] for i in ids])

    return windows(train, cfg.stage1.r), (windows(val, 0) if val else None)
