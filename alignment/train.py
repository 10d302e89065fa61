"""Training the aligner: GTCC over pairs of episodes of the same task, across the two arms.

Each step draws `pairs` pairs of episodes of one task — a fraction `same_arm` from one arm, the rest
one from each arm — keeps a random ~75 % of each episode's frames (sorted: a random re-timing),
applies mild photometric and +-2 px shift augmentation, and minimises `gtcc_loss` plus the progress
regression. Cycle consistency alone is satisfied by any bijection between two episodes; across arms
that look different, nothing in it prefers the right one (measured: cross-arm alignment at ~18
frames of error with cycle loss alone, same-arm at 0.3), so the progress head anchors the order and
the tool-state head (`state_weight`: xyz + gripper, standardised with the pooled statistics of the
training episodes of both stores, which share the scene's world frame) ties the two arms' frames of
one moment together. Adam, fixed seed. A checkpoint is a `torch.save`d dict of
the config and the state dict, loaded with `weights_only=True`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F

from alignment.frames import Episode, to_tensor
from alignment.losses import gtcc_loss
from alignment.model import ALIGNMENT_FIELDS, Aligner, AlignerConfig


def _augment(x: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    b = 1.0 + 0.2 * (torch.rand(1, generator=g) - 0.5)
    c = 0.05 * (torch.rand(1, 3, 1, 1, generator=g) - 0.5)
    dx, dy = (torch.randint(-2, 3, (2,), generator=g)).tolist()
    return torch.roll(x * b + c, shifts=(dy, dx), dims=(2, 3)).clamp(0, 1)


def _subsample(n: int, rng: np.random.Generator, keep: float = 0.75) -> np.ndarray:
    m = max(4, int(round(n * keep)))
    return np.sort(rng.choice(n, size=min(m, n), replace=False))


def _standardised_states(episodes: list[Episode]) -> dict[int, torch.Tensor]:
    """Tool states (T, 4) of every episode, standardised with their pooled mean and std."""
    missing = sorted({e.store for e in episodes if e.state is None})
    if missing:
        raise ValueError(f"{', '.join(missing)} records no `state`; the aligner's tool-state head needs it "
                         "(`--set state_weight=0` trains without it)")
    pooled = np.concatenate([e.state for e in episodes])
    mean, std = pooled.mean(0), np.maximum(pooled.std(0), 1e-3)
    return {id(e): torch.as_tensor((e.state - mean) / std, dtype=torch.float32) for e in episodes}


def train_aligner(source: list[Episode], target: list[Episode], cfg: AlignerConfig, *, steps: int = 1000,
                  pairs: int = 2, seed: int = 0,
                  progress: Callable | None = None) -> tuple[Aligner, dict[str, list[float]]]:
    """Train on every task present in both lists; returns the model and the losses per step:
    {"total": [...], "cycle": [...]} (the GTCC term alone in "cycle")."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    g = torch.Generator().manual_seed(seed)
    tasks = sorted({e.task for e in source} & {e.task for e in target})
    if not tasks:
        raise ValueError("the source and target stores share no task")
    by = {t: ([e for e in source if e.task == t], [e for e in target if e.task == t]) for t in tasks}
    tensors = {id(e): to_tensor(e.frames) for e in source + target}
    states = _standardised_states(source + target) if cfg.state_weight > 0 else {}
    model = Aligner(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    losses: dict[str, list[float]] = {"total": [], "cycle": []}
    t0 = time.perf_counter()
    for step in range(steps):
        model.train()
        for group in opt.param_groups:  # cosine from cfg.lr to cfg.lr_final
            group["lr"] = cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1 + math.cos(math.pi * step / max(steps, 1)))
        total, cycle = 0.0, 0.0
        for _ in range(pairs):
            t = tasks[rng.integers(len(tasks))]
            s_eps, t_eps = by[t]
            if rng.random() < cfg.same_arm:
                side = s_eps if rng.random() < 0.5 else t_eps
                a, b = side[rng.integers(len(side))], side[rng.integers(len(side))]
            else:
                a, b = s_eps[rng.integers(len(s_eps))], t_eps[rng.integers(len(t_eps))]
            xa, xb = tensors[id(a)], tensors[id(b)]
            ia, ib = _subsample(len(xa), rng), _subsample(len(xb), rng)
            za, da = model(_augment(xa[ia], g))
            zb, db = model(_augment(xb[ib], g))
            loss = gtcc_loss(za, zb, da, db, cfg)
            cycle += float(loss.detach()) / pairs
            for ep, z, idx, n in ((a, za, ia, len(xa)), (b, zb, ib, len(xb))):
                if cfg.progress_weight > 0:
                    target = torch.as_tensor(idx / max(n - 1, 1), dtype=z.dtype)
                    pred = torch.sigmoid(model.progress(z)).reshape(-1)
                    loss = loss + cfg.progress_weight * 0.5 * F.mse_loss(pred, target)
                if cfg.state_weight > 0:
                    loss = loss + cfg.state_weight * 0.5 * F.mse_loss(model.state(z), states[id(ep)][idx])
            total = total + loss / pairs
        opt.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        losses["total"].append(float(total.detach()))
        losses["cycle"].append(cycle)
        if progress:
            progress({"step": step + 1, "steps": steps, "loss": losses["total"][-1], "elapsed": time.perf_counter() - t0})
    model.eval()
    return model, losses


def fit_aligners(source: list[Episode], target: list[Episode], cfg: AlignerConfig, *, steps: int = 1000,
                 seed: int = 0, progress: Callable | None = None) -> dict[str, Aligner]:
    """One aligner per task shared by both lists (`cfg.per_task`), or one for all under the key "*"."""
    if not cfg.per_task:
        return {"*": train_aligner(source, target, cfg, steps=steps, seed=seed, progress=progress)[0]}
    tasks = sorted({e.task for e in source} & {e.task for e in target})
    models = {}
    for k, task in enumerate(tasks):
        tick = (lambda ev, k=k, task=task: progress({**ev, "task": task, "step": k * steps + ev["step"],
                                                     "steps": len(tasks) * steps})) if progress else None
        models[task] = train_aligner([e for e in source if e.task == task], [e for e in target if e.task == task],
                                     cfg, steps=steps, seed=seed, progress=tick)[0]
    return models


def model_for(models: dict[str, Aligner], task: str) -> Aligner:
    if task in models:
        return models[task]
    if "*" in models:
        return models["*"]
    raise ValueError(f"the aligner checkpoint has no model for task {task!r} (it has {sorted(models)})")


def save_aligners(models: dict[str, Aligner], path: str) -> None:
    """One file: the config and a state dict per task ("*" = shared), written atomically."""
    import os

    cfg = next(iter(models.values())).cfg
    tmp = f"{path}.partial"
    torch.save({"format": "djepa-aligner", "config": cfg.to_dict(),
                "models": {t: m.state_dict() for t, m in models.items()}}, tmp)
    os.replace(tmp, path)


def load_aligners(path: str, alignment: dict | None = None) -> dict[str, Aligner]:
    """The aligners saved at `path`; `alignment` {field: value} replaces settings that only act when
    episodes are embedded and aligned (`ALIGNMENT_FIELDS`), so a trained model can be re-scored
    under another DTW cost without retraining."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is a clear error
        raise ValueError(f"{path} is not a readable aligner checkpoint ({type(e).__name__})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != "djepa-aligner":
        raise ValueError(f"{path} is not an aligner checkpoint (written by `djepa data align --save-model`)")
    cfg = AlignerConfig(**ckpt["config"])
    if alignment:
        other = sorted(set(alignment) - set(ALIGNMENT_FIELDS))
        if other:
            raise ValueError(f"{', '.join(other)} of a trained aligner cannot change; with a saved model only "
                             f"{', '.join(ALIGNMENT_FIELDS)} can be set")
        cfg = cfg.replace(alignment)
    models = {}
    for task, state in ckpt["models"].items():
        model = Aligner(cfg)
        try:
            model.load_state_dict(state)
        except RuntimeError as e:
            raise ValueError(f"{path}: weights of {task!r} do not match the aligner of its config ({e})") from None
        models[task] = model.eval()
    return models
