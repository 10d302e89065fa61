"""The per-frame embedding network of the aligner and its context-dependent drop head.

`FrameEncoder`: a small CNN (4 strided 3x3 conv blocks, global average pooling, 2-layer MLP) from a
frame (3, H, W) in [0, 1] to an embedding `dim`-vector. Frames are encoded independently, so an
embedding carries no timing information the aligner could cheat with.

`DropHead`: a temporal 1-D convolution over an episode's embeddings (window `window` frames) that
gives each frame a drop logit: how likely the frame has no counterpart in another episode (a pause,
extra motion). GTCC's drop is context dependent, hence the window.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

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

    def forward(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.encoder(frames)
        return z, self.drop(z)

    @torch.no_grad()
    def embed(self, frames: torch.Tensor, batch: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
        """Embeddings and drop probabilities of a whole episode (evaluation mode, batched)."""
        self.eval()
        z = torch.cat([self.encoder(frames[i:i + batch]) for i in range(0, len(frames), batch)])
        return z, torch.sigmoid(self.drop(z))
