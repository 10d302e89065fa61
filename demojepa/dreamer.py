"""The Dreamer Predictor `P_theta` (paper, Method "Dreamer Predictor" and Algorithm 2).

Inputs are the frozen encoder's layer-normed patch latents (B, N, D) of the current target frame
`z^t_k`, the source frame `z^s_k` and the source future `z^s_{k+n}`:

    f_emb = Attn(Q = z^t_k,     K = V = z^s_k)      cross-embodiment correspondence
    f_mot = Attn(Q = z^s_{k+n}, K = V = z^s_k)      demonstrated motion
    f_fused = phi([z^t_k (+) f_emb (+) f_mot])        Conv3D over the three stacked token grids
    z_goal  = T(f_fused)                             4 self-attention blocks -> (B, N, D)

Attention carries each token's patch-grid position by 2-D RoPE (time index 0). The `meanpool`
fusion (the paper's "w/o Conv3D" ablation) averages the three stacked grids instead. The output is
layer-normed like the targets `LN(E(o^t_{k+n}))`, the space the world model plans in.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from demojepa.config import DreamerConfig, EncoderConfig
from demojepa.layers import Block, grid_positions, init_weights, rope3d


class CrossAttention(nn.Module):
    """Multi-head attention of queries from one latent grid over another, with 2-D RoPE."""

    def __init__(self, in_dim: int, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.norm_q = nn.LayerNorm(in_dim, eps=1e-6)
        self.norm_kv = nn.LayerNorm(in_dim, eps=1e-6)
        self.q = nn.Linear(in_dim, dim)
        self.kv = nn.Linear(in_dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, query: torch.Tensor, context: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        B, N, _ = query.shape
        dim = self.q.out_features
        q = self.q(self.norm_q(query)).view(B, N, self.heads, -1).transpose(1, 2)
        k, v = self.kv(self.norm_kv(context)).view(B, context.shape[1], 2, self.heads, -1).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(rope3d(q, pos), rope3d(k, pos), v)
        return self.proj(y.transpose(1, 2).reshape(B, N, dim))


class DreamerPredictor(nn.Module):
    def __init__(self, cfg: DreamerConfig, enc: EncoderConfig):
        super().__init__()
        self.cfg, self.enc_cfg, self.grid = cfg, enc, enc.grid
        D = enc.latent_dim
        self.embodiment_attn = CrossAttention(D, cfg.dim, cfg.heads)      # f_emb
        self.motion_attn = CrossAttention(D, cfg.dim, cfg.heads)          # f_mot
        self.target_embed = nn.Linear(D, cfg.dim)                         # z^t_k onto the same width
        if cfg.fusion == "conv3d":
            # the three grids as a depth-3 volume; the kernel spans all three and 3x3 neighbours
            self.fusion = nn.Conv3d(cfg.dim, cfg.up_dim, kernel_size=(3, 3, 3), padding=(0, 1, 1))
            self.fusion_norm = nn.LayerNorm(cfg.up_dim, eps=1e-6)
            self.fusion_proj = nn.Linear(cfg.up_dim, cfg.dim)
        self.blocks = nn.ModuleList(Block(cfg.dim, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.depth))
        self.norm = nn.LayerNorm(cfg.dim, eps=1e-6)
        self.goal_proj = nn.Linear(cfg.dim, D)
        init_weights(self, std=cfg.init_std)

    def fuse(self, z_t: torch.Tensor, f_emb: torch.Tensor, f_mot: torch.Tensor) -> torch.Tensor:
        """phi([z_t (+) f_emb (+) f_mot]): (B, N, dim) x 3 -> (B, N, dim)."""
        stack = torch.stack([z_t, f_emb, f_mot], dim=1)                   # (B, 3, N, dim)
        if self.cfg.fusion == "meanpool":
            return stack.mean(dim=1)
        B, _, N, C = stack.shape
        vol = stack.permute(0, 3, 1, 2).reshape(B, C, 3, self.grid, self.grid)
        x = self.fusion(vol).flatten(2).transpose(1, 2)                  # (B, N, up_dim)
        return self.fusion_proj(self.fusion_norm(x))

    def forward(self, z_t_k: torch.Tensor, z_s_k: torch.Tensor, z_s_kn: torch.Tensor) -> torch.Tensor:
        """Latent goal z_goal (B, N, D) from z^t_k, z^s_k, z^s_{k+n} (each (B, N, D), layer-normed)."""
        N = z_t_k.shape[1]
        if N != self.grid ** 2:
            raise ValueError(f"latents have {N} tokens per frame, the predictor expects {self.grid ** 2}")
        pos = grid_positions(1, self.grid, self.grid, device=z_t_k.device)
        f_emb = self.embodiment_attn(z_t_k, z_s_k, pos)
        f_mot = self.motion_attn(z_s_kn, z_s_k, pos)
        x = self.fuse(self.target_embed(z_t_k), f_emb, f_mot)
        for blk in self.blocks:
            x = blk(x, pos)
        z_goal = self.goal_proj(self.norm(x))
        return F.layer_norm(z_goal, (z_goal.shape[-1],))
