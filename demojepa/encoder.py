"""The JEPA video encoder `E`: a ViT over tubelets (V-JEPA 2 layout, 3-D RoPE, no position table).

A clip (B, 3, T, H, W) becomes T / tubelet x (H / p) x (W / p) tokens of `embed_dim` channels,
time-major. The world model and the planner encode *single frames*: `encode_frames` repeats each
frame `tubelet` times (as V-JEPA 2-AC does), so `z_t = E(o_t)` has (H / p)^2 tokens per frame.
Pixels are normalised with the ImageNet mean / std, as in V-JEPA.

A frame of `encoder.views` > 1 views (a twin camera at full resolution: the views stacked top to
bottom, each `img_size` px square) is that many images to the ViT (`split_views`), and its latents
put each patch's tokens of all views side by side: (grid^2, views x embed_dim), so every later stage
sees as many tokens per frame as one view gives, `latent_dim` channels each.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from demojepa.config import EncoderConfig
from demojepa.layers import Block, grid_positions, init_weights

MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


def split_views(rgb: torch.Tensor, views: int) -> torch.Tensor:
    """uint8 frames (..., V x S, S, 3), V views stacked top to bottom -> (..., V, S, S, 3)."""
    *lead, H, W, C = rgb.shape
    return rgb.reshape(*lead, views, H // views, W, C)


def to_video(rgb: torch.Tensor) -> torch.Tensor:
    """uint8 frames (B, T, H, W, 3) -> normalised float video (B, 3, T, H, W)."""
    x = rgb.permute(0, 4, 1, 2, 3).float().div_(255.0)
    mean = torch.tensor(MEAN, device=x.device).view(1, 3, 1, 1, 1)
    std = torch.tensor(STD, device=x.device).view(1, 3, 1, 1, 1)
    return (x - mean) / std


class PatchEmbed3D(nn.Module):
    def __init__(self, patch_size: int, tubelet: int, embed_dim: int, in_chans: int = 3):
        super().__init__()
        self.proj = nn.Conv3d(in_chans, embed_dim, kernel_size=(tubelet, patch_size, patch_size),
                              stride=(tubelet, patch_size, patch_size))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)            # (B, T' * H' * W', D)


class VisionTransformer(nn.Module):
    def __init__(self, cfg: EncoderConfig):
        super().__init__()
        self.cfg = cfg
        self.patch_embed = PatchEmbed3D(cfg.patch_size, cfg.tubelet, cfg.embed_dim)
        self.blocks = nn.ModuleList(Block(cfg.embed_dim, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.depth))
        self.norm = nn.LayerNorm(cfg.embed_dim, eps=1e-6)
        init_weights(self)

    @property
    def embed_dim(self) -> int:
        return self.cfg.embed_dim

    def check_frames(self, H: int, W: int) -> None:
        S, V = self.cfg.img_size, self.cfg.views
        if (H, W) == (V * S, S):
            return
        hint = (f"; frames of {H // W} stacked {W}-px views need encoder.views={H // W}"
                if H % W == 0 and H // W > 1 and W == S else "")
        expected = f"{S}x{S}" if V == 1 else f"{V * S}x{S} ({V} views of {S}x{S} stacked)"
        raise ValueError(f"frames are {H}x{W} px but the encoder expects {expected}{hint}; re-render the store "
                         f"(`djepa data render --size {S}`) and use that key, or set encoder.img_size / encoder.views")

    def forward(self, video: torch.Tensor, keep: torch.Tensor | None = None) -> torch.Tensor:
        """video (B, 3, T, H, W) -> tokens (B, N, D). `keep` (B, K) indices: encode only those tokens
        (the context of a masked clip), each at its own position."""
        B, _, T, H, W = video.shape
        p, tt = self.cfg.patch_size, self.cfg.tubelet
        if T % tt:
            raise ValueError(f"clip of {T} frames is not a multiple of the tubelet ({tt})")
        x = self.patch_embed(video)
        pos = grid_positions(T // tt, H // p, W // p, device=x.device)
        if keep is not None:
            x = torch.gather(x, 1, keep.unsqueeze(-1).expand(-1, -1, x.shape[-1]))
            pos = pos[keep]                                          # (B, K, 3)
        for blk in self.blocks:
            x = blk(x, pos)
        return self.norm(x)

    def latents(self, rgb: torch.Tensor) -> torch.Tensor:
        """z_t = LN(E(o_t)): the layer-normed per-frame latents every later stage works in (world-model
        inputs and targets, Dreamer goals, planning). (B, T, H, W, 3) uint8 -> (B, T, N, D)."""
        z = self.encode_frames(rgb)
        return F.layer_norm(z, (z.shape[-1],))

    def encode_frames(self, rgb: torch.Tensor) -> torch.Tensor:
        """uint8 frames (B, T, H, W, 3) -> per-frame latents z (B, T, grid^2, latent_dim), each frame
        (and each of its views) encoded alone."""
        B, T, H, W, _ = rgb.shape
        self.check_frames(H, W)
        V, S = self.cfg.views, self.cfg.img_size
        video = to_video(split_views(rgb, V).reshape(B * T * V, 1, S, S, 3)).repeat(1, 1, self.cfg.tubelet, 1, 1)
        z = self(video)                                                  # (B T V, N, D)
        return z.view(B, T, V, -1, z.shape[-1]).permute(0, 1, 3, 2, 4).flatten(3)


def encode_in_batches(encoder: VisionTransformer, rgb, batch: int = 64, device="cpu",
                      progress=None) -> torch.Tensor:
    """`encoder.latents` of many frames (N, H, W, 3) uint8 (numpy or tensor) -> (N, tokens, D) float32
    on the CPU."""
    out = []
    encoder.eval()
    with torch.inference_mode():
        for i in range(0, len(rgb), batch):
            x = torch.as_tensor(rgb[i:i + batch]).to(device)
            out.append(encoder.latents(x.unsqueeze(1))[:, 0].float().cpu())
            if progress:
                progress(min(i + batch, len(rgb)), len(rgb))
    return torch.cat(out) if out else torch.empty(0)
