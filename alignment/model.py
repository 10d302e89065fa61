"""The per-frame embedding network of the aligner and its context-dependent drop head.

`FrameEncoder`: a small CNN (4 strided 3x3 conv blocks, global average pooling, 2-layer MLP) from a
frame (3, H, W) in [0, 1] to an embedding `dim`-vector. Frames are encoded independently, so an
embedding carries no timing information the aligner could cheat with.

`DropHead`: a temporal 1-D convolution over an episode's embeddings (window `window` frames) that
gives each frame a drop logit: how likely the frame has no counterpart in another episode (a pause,
extra motion). GTCC's drop is context dependent, hence the window.

`progress`: a linear head from a frame's embedding to its progress (0 -> 1). Trained on normalised
time, it makes the embedding progress-aware; frames are still encoded one at a time, so the
estimate comes from what the frame shows (object state, arm pose), which is what lets two arms with
different looks agree on "how far along" a frame is.

`state`: a linear head from a frame's embedding to the tool state it shows (xyz in the world frame
and the gripper opening, standardised with the training episodes' statistics). Both arms' tool
states live in one frame and mean the same thing, so regressing them from pixels pulls the two arms'
embeddings of the same moment together, which the cycle loss alone does not (any bijection is
cycle-consistent). The state is a training target only; alignment sees frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from pydantic import ValidationError, model_validator
from torch import nn

from pipelines.config import Config


STATE_DIM = 4  # tool xyz + gripper
# Settings that act only when episodes are embedded and aligned (not in training): a trained model can
# be used with other values (`load_aligners(path, {field: value})`).
ALIGNMENT_FIELDS = ("context", "progress_cost", "state_cost", "step_penalty")


class AlignerConfig(Config):
    """Model, loss and optimiser settings (saved with the checkpoint)."""

    size: int = 64  # input frames are size x size (64: the small objects of stack / lift stay visible)
    dim: int = 32  # embedding dimension
    width: int = 32  # channels of the first conv block (doubling, capped at 4x)
    temperature: float = 0.1  # softmax temperature of the soft nearest neighbours
    mixture: int = 2  # GTCC: Gaussian components of the matching distribution (1 = TCC)
    window: int = 5  # frames seen by the drop head
    context: int = 1  # embedding of a whole episode: each frame's averaged with `context` frames either side
    variance_weight: float = 0.001  # lambda of TCC's log-variance term
    drop_weight: float = 0.1  # penalty on the mean drop probability (dropping is not free)
    progress_weight: float = 10.0  # auxiliary regression of normalised time from each frame (0 = off)
    same_arm: float = 0.5  # fraction of training pairs drawn from one arm (the rest cross arms)
    per_task: bool = True  # one aligner per task (a shared one over 14 tasks aligned 4x worse)
    progress_cost: float = 3.0  # alignment cost per squared progress difference, next to embedding distance
    state_weight: float = 1.0  # auxiliary regression of the tool state (xyz, gripper) from each frame (0 = off)
    state_cost: float = 1.0  # alignment cost per squared (standardised) predicted tool-state difference
    step_penalty: float = 0.03  # DTW: extra cost of a non-diagonal step, x the mean matching cost
    lr: float = 3e-3  # Adam learning rate at the first step ...
    lr_final: float = 3e-4  # ... falling to this one at the last (cosine)

    @model_validator(mode="after")
    def _check(self):
        """Raise naming the first field out of range."""
        bad = {"size": self.size < 16, "dim": self.dim < 2, "width": self.width < 8, "temperature": self.temperature <= 0,
               "mixture": self.mixture < 1, "window": self.window < 1 or self.window % 2 == 0, "context": self.context < 0,
               "same_arm": not 0 <= self.same_arm <= 1}
        bad.update({k: getattr(self, k) < 0 for k in ("variance_weight", "drop_weight", "progress_weight",
                                                      "progress_cost", "state_weight", "state_cost", "step_penalty")})
        bad.update({k: getattr(self, k) <= 0 for k in ("lr", "lr_final")})
        for name, wrong in bad.items():
            if wrong:
                raise ValueError(f"aligner setting {name}={getattr(self, name)!r} is out of range "
                                 "(size >= 16, dim >= 2, width >= 8, temperature > 0, mixture >= 1, odd window, "
                                 "same_arm in [0, 1], weights and costs >= 0)")
        return self

    def replace(self, overrides: dict, where: str = "aligner settings") -> "AlignerConfig":
        """A copy with `overrides` {field: value} applied ("32", "false" from a command line converted to
        the field's type); a ValueError names the field."""
        fields = list(type(self).model_fields)
        for k in overrides:
            if k not in fields:
                raise ValueError(f"unknown aligner setting {k!r}; settings: {', '.join(fields)}")
        try:
            return type(self).model_validate({**self.model_dump(), **overrides})
        except ValidationError as e:
            err = e.errors()[0]
            k = str(err["loc"][0]) if err["loc"] else ""
            if k in overrides:
                kind = type(self).model_fields[k].annotation
                raise ValueError(f"aligner setting {k} expects a {getattr(kind, '__name__', kind)}, got "
                                 f"{overrides[k]!r}") from None
            raise ValueError(str(err["ctx"]["error"]) if "ctx" in err else err["msg"]) from None


class FrameEncoder(nn.Module):
    def __init__(self, cfg: AlignerConfig):
        super().__init__()
        c = cfg.width
        chans = [3, c, 2 * c, 4 * c, 4 * c]
        layers = []
        for a, b in zip(chans[:-1], chans[1:]):
            layers += [nn.Conv2d(a, b, 3, stride=2, padding=1), nn.GroupNorm(8, b), nn.ReLU(inplace=True)]
        self.conv = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Linear(4 * c, 4 * c), nn.ReLU(inplace=True), nn.Linear(4 * c, cfg.dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(T, 3, H, W) -> (T, dim)."""
        return self.head(self.conv(x).mean(dim=(2, 3)))


class DropHead(nn.Module):
    def __init__(self, cfg: AlignerConfig):
        super().__init__()
        self.net = nn.Sequential(nn.Conv1d(cfg.dim, cfg.dim, cfg.window, padding=cfg.window // 2), nn.ReLU(inplace=True),
                                 nn.Conv1d(cfg.dim, 1, 1))
        nn.init.constant_(self.net[-1].bias, -3.0)  # start by dropping almost nothing

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """(T, dim) embeddings -> (T,) drop logits."""
        return self.net(z.t().unsqueeze(0)).reshape(-1)


class Aligner(nn.Module):
    def __init__(self, cfg: AlignerConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = FrameEncoder(cfg)
        self.drop = DropHead(cfg)
        self.progress = nn.Linear(cfg.dim, 1)  # per-frame progress estimate (0 -> 1)
        self.state = nn.Linear(cfg.dim, STATE_DIM)  # per-frame tool state (standardised xyz, gripper)

    @staticmethod
    def centre(frames: torch.Tensor) -> torch.Tensor:
        """Subtract the episode's mean frame: the static scene cancels, what moves (the arm, the
        objects) stays. The mean is over the whole episode, so it carries no timing."""
        return frames - frames.mean(0, keepdim=True)

    def forward(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.encoder(self.centre(frames))
        return z, self.drop(z)

    @torch.no_grad()
    def embed(self, frames: torch.Tensor, batch: int = 256) -> "Embedded":
        """Embeddings, drop probabilities, progress and tool state of a whole episode (evaluation mode,
        batched). Each frame's embedding is averaged with `cfg.context` frames either side (edges
        repeated): a temporal context, as TCC's embedder stacks context frames, which steadies the
        nearest neighbours of slow motion; the heads read the averaged embedding."""
        self.eval()
        frames = self.centre(frames)
        z = torch.cat([self.encoder(frames[i:i + batch]) for i in range(0, len(frames), batch)])
        if self.cfg.context:
            r = self.cfg.context
            padded = torch.nn.functional.pad(z.t().unsqueeze(0), (r, r), mode="replicate")
            z = torch.nn.functional.avg_pool1d(padded, 2 * r + 1, stride=1).squeeze(0).t()
        return Embedded(z.numpy(), torch.sigmoid(self.drop(z)).numpy(),
                        torch.sigmoid(self.progress(z)).reshape(-1).numpy(), self.state(z).numpy())


@dataclass
class Embedded:
    """An embedded episode: `z` (T, dim), `drop` (T,) probabilities, `progress` (T,) in [0, 1],
    `state` (T, 4) predicted standardised tool state."""

    z: np.ndarray
    drop: np.ndarray
    progress: np.ndarray
    state: np.ndarray

    def __getitem__(self, idx) -> "Embedded":
        return Embedded(self.z[idx], self.drop[idx], self.progress[idx], self.state[idx])
