"""Transformer parts shared by the encoder, its pretraining predictor and the world model.

Attention uses 3-D rotary position embeddings as in V-JEPA 2: each head's channels are split into
three equal even-sized parts rotated by the token's (time, row, column) position; leftover channels
are not rotated. Positions are given per token, so masked token subsets and interleaved action /
state tokens carry their true positions. Parameter names follow the V-JEPA 2 layout
(`attn.qkv`, `attn.proj`, `norm1`, `mlp.fc1`, ...), so its checkpoints load by name.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def rope_dims(head_dim: int) -> int:
    """Channels per axis (even) of the 3-D RoPE for a head of `head_dim` channels."""
    return 2 * ((head_dim // 3) // 2)


def rope_table(pos: torch.Tensor, head_dim: int) -> torch.Tensor:
    """Unit complex rotations (N, 3 d / 2) or (B, N, 3 d / 2) for token positions `pos` (..., 3) =
    (t, row, col): for axis i and pair j, exp(1j * pos_i * omega_j), omega_j = 10000^(-j / (d / 2)),
    with d = `rope_dims(head_dim)` channels per axis."""
    d = rope_dims(head_dim)
    omega = 1.0 / 10000 ** (torch.arange(d // 2, dtype=torch.float32, device=pos.device) / (d / 2))
    angles = (pos.to(torch.float32).unsqueeze(-1) * omega).flatten(-2)   # (..., N, 3 * d / 2), axis-major
    return torch.polar(torch.ones_like(angles), angles)


def rope3d(x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """Rotate `x` (B, heads, N, hd) by token positions `pos` (N, 3) or (B, N, 3) = (t, row, col).

    The first 3 d channels are three blocks of d, one per axis; in each, the pair of channels
    (2j, 2j + 1) is rotated by the angle pos_axis * omega_j -- done as one complex multiply of the
    pairs read as complex numbers (x_2j + i x_2j+1) by `rope_table`. The rest are not rotated."""
    d3 = 3 * rope_dims(x.shape[-1])
    table = rope_table(pos, x.shape[-1])
    if table.ndim == 3:                                           # (B, N, .) -> broadcast over heads
        table = table.unsqueeze(1)
    pairs = torch.view_as_complex(x[..., :d3].float().unflatten(-1, (-1, 2)).contiguous())
    rotated = torch.view_as_real(pairs * table).flatten(-2).to(x.dtype)
    return torch.cat([rotated, x[..., d3:]], dim=-1)


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int, qkv_bias: bool = True):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, pos: torch.Tensor, attn_mask: torch.Tensor | None = None,
                cache: dict | None = None) -> torch.Tensor:
        """With `cache` (a dict, empty at first) the tokens `x` are appended to the cached keys and
        values of earlier calls and attend to all of them (incremental decoding of whole frames)."""
        B, N, C = x.shape
        q, k, v = self.qkv(x).view(B, N, 3, self.heads, C // self.heads).permute(2, 0, 3, 1, 4)
        q, k = rope3d(q, pos), rope3d(k, pos)
        if cache is not None:
            if "k" in cache:
                k, v = torch.cat([cache["k"], k], dim=2), torch.cat([cache["v"], v], dim=2)
            cache["k"], cache["v"] = k, v
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask)
        return self.proj(y.transpose(1, 2).reshape(B, N, C))


class MLP(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Block(nn.Module):
    """Pre-norm transformer block (LayerNorm eps 1e-6, as V-JEPA 2)."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float = 4.0):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = MLP(dim, int(dim * mlp_ratio))

    def forward(self, x: torch.Tensor, pos: torch.Tensor, attn_mask: torch.Tensor | None = None,
                cache: dict | None = None) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), pos, attn_mask, cache)
        return x + self.mlp(self.norm2(x))


def init_weights(module: nn.Module, std: float = 0.02) -> None:
    """Truncated-normal linear/conv weights, zero biases, unit LayerNorms; residual projections of
    block `i` scaled by 1/sqrt(2 i) (V-JEPA's initialisation)."""
    for m in module.modules():
        if isinstance(m, (nn.Linear, nn.Conv2d, nn.Conv3d)):
            nn.init.trunc_normal_(m.weight, std=std)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.LayerNorm):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
    blocks = [m for m in module.modules() if isinstance(m, Block)]
    for i, b in enumerate(blocks):
        b.attn.proj.weight.data.div_(math.sqrt(2.0 * (i + 1)))
        b.mlp.fc2.weight.data.div_(math.sqrt(2.0 * (i + 1)))


def grid_positions(T: int, H: int, W: int, device=None) -> torch.Tensor:
    """(T*H*W, 3) positions (t, row, col) of a token grid in time-major order."""
    t, r, c = torch.meshgrid(torch.arange(T, device=device), torch.arange(H, device=device),
                             torch.arange(W, device=device), indexing="ij")
    return torch.stack([t, r, c], dim=-1).reshape(-1, 3)
