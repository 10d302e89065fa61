"""V-JEPA self-supervised pretraining of the encoder `E` on the stores' frames.

For a clip, `mask_blocks` random rectangles of the patch grid (area fraction in `mask_scale`,
aspect in `mask_aspect`) are masked *through all time steps* (tube masking: no copying a patch from
the neighbouring frame). The context encoder sees the unmasked tokens only; a narrow predictor gets
them plus a learned mask token at every masked position (3-D RoPE carries the positions) and
regresses the EMA target encoder's layer-normed features of the masked tokens; L1 loss. The target
encoder's momentum rises linearly from `ema[0]` to `ema[1]` over training; it is the encoder that is
kept (`E`), frozen after this stage.
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn.functional as F
from torch import nn

from demojepa.config import EncoderConfig, PretrainConfig
from demojepa.encoder import VisionTransformer, split_views, to_video
from demojepa.layers import Block, grid_positions, init_weights


def tube_masks(B: int, T: int, G: int, cfg: PretrainConfig, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Context and target token indices (B, K_ctx), (B, K_tgt) of a (T, G, G) token grid.

    Every sample gets its own blocks; both index sets are truncated to the batch minimum (random
    subsets, sorted) so they stack. At least one spatial position always stays in the context."""
    masked = torch.zeros(B, G, G, dtype=torch.bool)
    for b in range(B):
        for _ in range(cfg.mask_blocks):
            lo, hi = cfg.mask_scale
            area = (lo + (hi - lo) * torch.rand(1, generator=g).item()) * G * G
            a_lo, a_hi = math.log(cfg.mask_aspect[0]), math.log(cfg.mask_aspect[1])
            aspect = math.exp(a_lo + (a_hi - a_lo) * torch.rand(1, generator=g).item())
            h = max(1, min(G, round(math.sqrt(area * aspect))))
            w = max(1, min(G, round(math.sqrt(area / aspect))))
            r = int(torch.randint(0, G - h + 1, (1,), generator=g))
            c = int(torch.randint(0, G - w + 1, (1,), generator=g))
            masked[b, r:r + h, c:c + w] = True
        if masked[b].all():
            masked[b].view(-1)[int(torch.randint(0, G * G, (1,), generator=g))] = False
    masked = masked.view(B, 1, G * G).expand(B, T, G * G).reshape(B, -1)
    ctx = [torch.nonzero(~m).squeeze(1) for m in masked]
    tgt = [torch.nonzero(m).squeeze(1) for m in masked]
    k_ctx, k_tgt = min(len(i) for i in ctx), min(len(i) for i in tgt)

    def subset(idx, k):
        keep = torch.randperm(len(idx), generator=g)[:k]
        return idx[keep.sort().values]

    return (torch.stack([subset(i, k_ctx) for i in ctx]), torch.stack([subset(i, k_tgt) for i in tgt]))


class MaskedPredictor(nn.Module):
    """Predicts target-encoder features at masked positions from the context tokens."""

    def __init__(self, enc: EncoderConfig, cfg: PretrainConfig):
        super().__init__()
        self.predictor_embed = nn.Linear(enc.embed_dim, cfg.predictor_dim)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, cfg.predictor_dim))
        self.predictor_blocks = nn.ModuleList(Block(cfg.predictor_dim, cfg.predictor_heads, enc.mlp_ratio)
                                              for _ in range(cfg.predictor_depth))
        self.predictor_norm = nn.LayerNorm(cfg.predictor_dim, eps=1e-6)
        self.predictor_proj = nn.Linear(cfg.predictor_dim, enc.embed_dim)
        init_weights(self)
        nn.init.trunc_normal_(self.mask_token, std=0.02)

    def forward(self, ctx: torch.Tensor, pos_ctx: torch.Tensor, pos_tgt: torch.Tensor) -> torch.Tensor:
        x = self.predictor_embed(ctx)
        m = self.mask_token.expand(x.shape[0], pos_tgt.shape[1], -1)
        x = torch.cat([x, m], dim=1)
        pos = torch.cat([pos_ctx, pos_tgt], dim=1)
        for blk in self.predictor_blocks:
            x = blk(x, pos)
        x = self.predictor_norm(x[:, ctx.shape[1]:])
        return self.predictor_proj(x)


class VJEPA(nn.Module):
    """Context encoder + predictor (trained) and the EMA target encoder (the `E` that is kept)."""

    def __init__(self, enc: EncoderConfig, cfg: PretrainConfig):
        super().__init__()
        self.enc_cfg, self.cfg = enc, cfg
        self.encoder = VisionTransformer(enc)
        self.predictor = MaskedPredictor(enc, cfg)
        self.target_encoder = copy.deepcopy(self.encoder)
        self.target_encoder.requires_grad_(False)

    def trainable(self) -> list[nn.Parameter]:
        return list(self.encoder.parameters()) + list(self.predictor.parameters())

    def loss(self, batch: dict, g: torch.Generator) -> tuple[torch.Tensor, dict]:
        """batch["rgb"]: uint8 clips (B, T, H, W, 3). Returns the L1 loss on masked tokens."""
        rgb = batch["rgb"]
        B, T, H, W, _ = rgb.shape
        self.encoder.check_frames(H, W)
        if self.enc_cfg.views > 1:                     # each view its own clip
            rgb = split_views(rgb, self.enc_cfg.views).permute(0, 2, 1, 3, 4, 5).flatten(0, 1)
            B, H = B * self.enc_cfg.views, H // self.enc_cfg.views
        video = to_video(rgb)
        G, tt = H // self.enc_cfg.patch_size, self.enc_cfg.tubelet
        ctx_idx, tgt_idx = tube_masks(B, T // tt, G, self.cfg, g)
        ctx_idx, tgt_idx = ctx_idx.to(rgb.device), tgt_idx.to(rgb.device)
        with torch.no_grad():
            h = self.target_encoder(video)
            h = F.layer_norm(h, (h.shape[-1],))
            h = torch.gather(h, 1, tgt_idx.unsqueeze(-1).expand(-1, -1, h.shape[-1]))
        z = self.encoder(video, keep=ctx_idx)
        pos = grid_positions(T // tt, G, G, device=rgb.device)
        pred = self.predictor(z, pos[ctx_idx], pos[tgt_idx])
        loss = (pred - h).abs().mean()
        return loss, {"masked": float(tgt_idx.shape[1]) / (T // tt * G * G)}

    @torch.no_grad()
    def update_target(self, progress: float) -> None:
        """EMA step with momentum linearly from ema[0] (start) to ema[1] (end); `progress` in [0, 1]."""
        m = self.cfg.ema[0] + (self.cfg.ema[1] - self.cfg.ema[0]) * min(max(progress, 0.0), 1.0)
        for pt, pc in zip(self.target_encoder.parameters(), self.encoder.parameters()):
            pt.mul_(m).add_(pc.detach(), alpha=1.0 - m)
