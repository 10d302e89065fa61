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
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn


@dataclass
class AlignerConfig:
    """Model and loss settings (saved with the checkpoint)."""

    size: int = 48  # input frames are size x size
    dim: int = 32  # embedding dimension
    width: int = 32  # channels of the first conv block (doubling, capped at 4x)
    temperature: float = 0.1  # softmax temperature of the soft nearest neighbours
    mixture: int = 2  # GTCC: Gaussian components of the matching distribution (1 = TCC)
    window: int = 5  # frames seen by the drop head
    variance_weight: float = 0.001  # lambda of TCC's log-variance term
    drop_weight: float = 0.1  # penalty on the mean drop probability (dropping is not free)
    progress_weight: float = 10.0  # auxiliary regression of normalised time from each frame (0 = off)
    same_arm: float = 0.5  # fraction of training pairs drawn from one arm (the rest cross arms)
    per_task: bool = True  # one aligner per task (a shared one over 14 tasks aligned 4x worse)
    progress_cost: float = 3.0  # alignment cost per squared progress difference, next to embedding distance

    def to_dict(self) -> dict:
        return asdict(self)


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
        """Embeddings, drop probabilities and progress of a whole episode (evaluation mode, batched)."""
        self.eval()
        frames = self.centre(frames)
        z = torch.cat([self.encoder(frames[i:i + batch]) for i in range(0, len(frames), batch)])
        return Embedded(z.numpy(), torch.sigmoid(self.drop(z)).numpy(),
                        torch.sigmoid(self.progress(z)).reshape(-1).numpy())


@dataclass
class Embedded:
    """An embedded episode: `z` (T, dim), `drop` (T,) probabilities, `progress` (T,) in [0, 1]."""

    z: np.ndarray
    drop: np.ndarray
    progress: np.ndarray

    def __getitem__(self, idx) -> "Embedded":
        return Embedded(self.z[idx], self.drop[idx], self.progress[idx])
