"""Training the aligner: GTCC over pairs of episodes of the same task, across the two arms.

Each step draws `pairs` (source episode, target episode) pairs of one task, keeps a random ~75 % of
each episode's frames (sorted: a random re-timing), applies mild photometric and +-2 px shift
augmentation, and minimises `gtcc_loss`. Adam, fixed seed. A checkpoint is a `torch.save`d dict of
the config and the state dict, loaded with `weights_only=True`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import torch

from alignment.frames import Episode, to_tensor
from alignment.losses import gtcc_loss
from alignment.model import Aligner, AlignerConfig


def _augment(x: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    b = 1.0 + 0.2 * (torch.rand(1, generator=g) - 0.5)
    c = 0.05 * (torch.rand(1, 3, 1, 1, generator=g) - 0.5)
    dx, dy = (torch.randint(-2, 3, (2,), generator=g)).tolist()
    return torch.roll(x * b + c, shifts=(dy, dx), dims=(2, 3)).clamp(0, 1)


def _subsample(n: int, rng: np.random.Generator, keep: float = 0.75) -> np.ndarray:
    m = max(4, int(round(n * keep)))
    return np.sort(rng.choice(n, size=min(m, n), replace=False))


def train_aligner(source: list[Episode], target: list[Episode], cfg: AlignerConfig, *, steps: int = 300,
                  lr: float = 3e-3, pairs: int = 2, seed: int = 0, progress: Callable | None = None) -> tuple[Aligner, list[float]]:
    """Train on every task present in both lists; returns the model and the loss per step."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    g = torch.Generator().manual_seed(seed)
    tasks = sorted({e.task for e in source} & {e.task for e in target})
    if not tasks:
        raise ValueError("the source and target stores share no task")
    by = {t: ([e for e in source if e.task == t], [e for e in target if e.task == t]) for t in tasks}
    tensors = {id(e): to_tensor(e.frames) for e in source + target}
    model = Aligner(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    losses = []
    t0 = time.perf_counter()
    for step in range(steps):
        model.train()
        total = 0.0
        for _ in range(pairs):
            t = tasks[rng.integers(len(tasks))]
            s_eps, t_eps = by[t]
            a, b = s_eps[rng.integers(len(s_eps))], t_eps[rng.integers(len(t_eps))]
            xa, xb = tensors[id(a)], tensors[id(b)]
            xa = _augment(xa[_subsample(len(xa), rng)], g)
            xb = _augment(xb[_subsample(len(xb), rng)], g)
            za, da = model(xa)
            zb, db = model(xb)
            total = total + gtcc_loss(za, zb, da, db, cfg) / pairs
        opt.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        losses.append(float(total.detach()))
        if progress:
            progress({"step": step + 1, "steps": steps, "loss": losses[-1], "elapsed": time.perf_counter() - t0})
    model.eval()
    return model, losses


def save_aligner(model: Aligner, path: str) -> None:
    import os

    tmp = f"{path}.partial"
    torch.save({"format": "djepa-aligner", "config": model.cfg.to_dict(), "state_dict": model.state_dict()}, tmp)
    os.replace(tmp, path)


def load_aligner(path: str) -> Aligner:
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(ckpt, dict) or ckpt.get("format") != "djepa-aligner":
        raise ValueError(f"{path} is not an aligner checkpoint (written by `djepa data align --save-model`)")
    model = Aligner(AlignerConfig(**ckpt["config"]))
    try:
        model.load_state_dict(ckpt["state_dict"])
    except RuntimeError as e:
        raise ValueError(f"{path}: weights do not match the aligner of its config ({e})") from None
    model.eval()
    return model
