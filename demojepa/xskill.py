"""XSkill (Xu et al., CoRL 2023) on the frozen encoder's latents: the paper's skill-prototype baseline.

Skill discovery learns skills shared by both arms from their videos alone (no frame map, no
actions): a clip of `window` frames starting at frame t is represented by its first and last frame,
each pooled to P = `pool`^2 tokens of the encoder's latents (`latents.pool_grid`); a small
transformer's CLS token gives the unit skill vector `z_t` (`skill_dim`), scored against K unit
prototypes. Two noisy, jittered views of each clip predict each other's prototype codes, the codes
balanced over the batch by Sinkhorn-Knopp (each embodiment on its own, so that one arm cannot own a
prototype), and a time-contrastive term keeps clips close in time close in z (XSkill's losses).

Skill transfer: the target arm's Diffusion Policy (`demojepa.policy`) is conditioned on `z_t` of
its own demo (teacher forcing), and an alignment transformer (`SkillAligner`) learns to predict
`z_t` from the current frame and a time-ordered *snapshot* of the demo's skill vectors -- at test
the snapshot is the source arm's video's, so the policy executes the skills the video shows.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from torch.utils.data import Dataset

from demojepa.config import EncoderConfig, XSkillConfig
from demojepa.latents import pool_grid
from demojepa.policy import Adapter, _layer


@torch.no_grad()
def sinkhorn(scores: torch.Tensor, eps: float, iters: int) -> torch.Tensor:
    """SwAV's Sinkhorn-Knopp (in the log domain, so a sharp `eps` cannot underflow): soft codes
    (B, K) for prototype scores (B, K), each prototype given an equal share of the batch and each
    sample a unit mass (the last normalisation)."""
    b, k = scores.shape
    log_q = scores.double() / eps
    for _ in range(iters):
        log_q = log_q - torch.logsumexp(log_q, dim=0, keepdim=True) - math.log(k)   # prototypes: 1/K each
        log_q = log_q - torch.logsumexp(log_q, dim=1, keepdim=True) - math.log(b)   # samples: 1/B each
    return (log_q.exp() * b).to(scores.dtype)


class SkillModel(nn.Module):
    """Clip (B, 2, P, D) -- the pooled latents of a clip's first and last frame -- -> unit skill
    vector z (B, skill_dim), and its prototype scores (B, K)."""

    def __init__(self, cfg: XSkillConfig, enc: EncoderConfig):
        super().__init__()
        self.cfg, d, p = cfg, cfg.dim, cfg.pool * cfg.pool
        self.inp = nn.Linear(enc.latent_dim, d)
        self.pos = nn.Parameter(torch.randn(2 * p, d) * 0.02)
        self.cls = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.blocks = nn.TransformerEncoder(_layer(d, cfg.heads, 0.0, False), cfg.depth, enable_nested_tensor=False)
        self.out = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, cfg.skill_dim))
        self.prototypes = nn.Linear(cfg.skill_dim, cfg.prototypes, bias=False)
        self.normalise_prototypes()

    @torch.no_grad()
    def normalise_prototypes(self) -> None:
        self.prototypes.weight.copy_(F.normalize(self.prototypes.weight, dim=1))

    def forward(self, clip: torch.Tensor) -> torch.Tensor:
        B = len(clip)
        x = self.inp(clip.reshape(B, -1, clip.shape[-1])) + self.pos
        x = self.blocks(torch.cat([self.cls.expand(B, -1, -1), x], dim=1))
        return F.normalize(self.out(x[:, 0]), dim=-1)

    def clip_skills(self, pooled: torch.Tensor, batch: int = 512) -> torch.Tensor:
        """z of the clip starting at every frame of one episode's pooled latents (T, P, D) -> (T, S)
        (the clip's last frame clamped to the episode's end)."""
        T = len(pooled)
        last = torch.clamp(torch.arange(T) + self.cfg.window - 1, max=T - 1)
        clips = torch.stack([pooled, pooled[last]], dim=1)
        return torch.cat([self(clips[s:s + batch]) for s in range(0, T, batch)])

    def snapshot(self, skills: torch.Tensor) -> torch.Tensor:
        """The time-ordered snapshot (M, S) of an episode's skill vectors (T, S): M evenly spaced."""
        idx = torch.linspace(0, len(skills) - 1, self.cfg.snapshot).round().long()
        return skills[idx]


class SkillAligner(nn.Module):
    """XSkill's skill-alignment transformer: the current frame's pooled latents (B, P, D) and a
    demo's snapshot (B, M, S) -> the skill to execute now, unit (B, S)."""

    def __init__(self, cfg: XSkillConfig, enc: EncoderConfig):
        super().__init__()
        d, p = cfg.dim, cfg.pool * cfg.pool
        self.obs_in = nn.Linear(enc.latent_dim, d)
        self.snap_in = nn.Linear(cfg.skill_dim, d)
        self.pos = nn.Parameter(torch.randn(1 + p + cfg.snapshot, d) * 0.02)
        self.cls = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.blocks = nn.TransformerEncoder(_layer(d, cfg.heads, 0.0, False), cfg.align_depth,
                                            enable_nested_tensor=False)
        self.out = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, cfg.skill_dim))

    def forward(self, obs: torch.Tensor, snapshot: torch.Tensor) -> torch.Tensor:
        B = len(obs)
        x = torch.cat([self.cls.expand(B, -1, -1), self.obs_in(obs), self.snap_in(snapshot)], dim=1) + self.pos
        return F.normalize(self.out(self.blocks(x)[:, 0]), dim=-1)


class SkillClips(Dataset):
    """Skill-discovery samples from episodes of both arms, on pooled latents `pooled` (rows, P, D):
    `episodes` = (first row, length, embodiment 0/1). Sample (episode, t): two views of the clip
    starting at t (each its first and last frame, every frame jittered by up to one frame), a
    positive clip within `tcn_positive` frames, `tcn_negatives` clips more than `tcn_negative`
    frames away (the farthest frames when the episode is too short), and the embodiment."""

    def __init__(self, pooled: torch.Tensor, episodes: list[tuple[int, int, int]], cfg: XSkillConfig):
        self.pooled, self.episodes, self.cfg = pooled, episodes, cfg
        self.index = np.array([(e, t) for e, (_, L, _) in enumerate(episodes) for t in range(L)],
                              dtype=np.int64).reshape(-1, 2)

    def __len__(self) -> int:
        return len(self.index)

    def _clip(self, r0: int, L: int, t: int, rng, jitter: bool) -> torch.Tensor:
        j = rng.integers(-1, 2, 2) if jitter else (0, 0)
        a = int(np.clip(t + j[0], 0, L - 1))
        b = int(np.clip(t + self.cfg.window - 1 + j[1], a, L - 1))
        return self.pooled[[r0 + a, r0 + b]]

    def __getitem__(self, item) -> dict:
        i, seed = item if isinstance(item, tuple) else (item, None)
        rng = np.random.default_rng(i if seed is None else seed)   # validation: a fixed draw per sample
        e, t = (int(x) for x in self.index[i])
        r0, L, emb = self.episodes[e]
        c = self.cfg
        pos = int(np.clip(t + rng.integers(-c.tcn_positive, c.tcn_positive + 1), 0, L - 1))
        far = np.flatnonzero(np.abs(np.arange(L) - t) > c.tcn_negative)
        if not len(far):
            far = np.argsort(-np.abs(np.arange(L) - t))[:max(1, L // 4)]
        neg = rng.choice(far, c.tcn_negatives, replace=len(far) < c.tcn_negatives)
        return {"view1": self._clip(r0, L, t, rng, True), "view2": self._clip(r0, L, t, rng, True),
                "positive": self._clip(r0, L, pos, rng, False),
                "negatives": torch.stack([self._clip(r0, L, int(n), rng, False) for n in neg]),
                "embodiment": torch.tensor(emb)}


class SkillObjective:
    """XSkill's discovery losses: swapped prototype prediction on Sinkhorn codes (per embodiment) +
    time-contrastive; validation adds the time-contrastive accuracy (positive ranked first)."""

    def __init__(self, model: SkillModel):
        self.module, self.cfg = model, model.cfg

    def trainable(self):
        return list(self.module.parameters())

    def after_step(self, frac: float) -> None:
        self.module.normalise_prototypes()

    def _losses(self, batch, g):
        c, m = self.cfg, self.module
        views = []
        for name in ("view1", "view2"):
            v = batch[name]
            views.append(v + c.noise * torch.randn(v.shape, generator=g).to(v.device))
        z1, z2 = m(views[0]), m(views[1])
        s1, s2 = m.prototypes(z1), m.prototypes(z2)
        q1, q2 = torch.zeros_like(s1), torch.zeros_like(s2)
        for emb in batch["embodiment"].unique():
            sel = batch["embodiment"] == emb
            q1[sel] = sinkhorn(s1[sel], c.sinkhorn_eps, c.sinkhorn_iters)
            q2[sel] = sinkhorn(s2[sel], c.sinkhorn_eps, c.sinkhorn_iters)
        swap = -0.5 * ((q1 * F.log_softmax(s2 / c.temperature, -1)).sum(-1).mean()
                       + (q2 * F.log_softmax(s1 / c.temperature, -1)).sum(-1).mean())
        B, Nn = batch["negatives"].shape[:2]
        zp = m(batch["positive"])
        zn = m(batch["negatives"].flatten(0, 1)).reshape(B, Nn, -1)
        logits = torch.cat([(z1 * zp).sum(-1, keepdim=True), torch.einsum("bd,bnd->bn", z1, zn)], -1) / c.temperature
        tcn = F.cross_entropy(logits, torch.zeros(B, dtype=torch.long, device=logits.device))
        return c.swap_weight * swap + c.tcn_weight * tcn, swap, tcn, logits

    def loss(self, batch, g):
        loss, swap, tcn, _ = self._losses(batch, g)
        return loss, {"swap": float(swap.detach()), "tcn": float(tcn.detach())}

    def validate(self, batch, g):
        loss, swap, tcn, logits = self._losses(batch, g)
        return {"loss": float(loss), "swap": float(swap), "tcn": float(tcn),
                "tcn_acc": float((logits.argmax(-1) == 0).float().mean())}


class XSkillAdapter(Adapter):
    """Skill transfer's adapter: the alignment transformer (`module`, trained with the policy) over
    the frozen skill model; at test its snapshot is the source video's."""

    method = "xskill"

    def __init__(self, skills: SkillModel, cfg: XSkillConfig, enc: EncoderConfig, meta: dict,
                 aligner: SkillAligner | None = None):
        self.skills, self.pool, self.weight = skills, cfg.pool, cfg.align_weight
        self.module = aligner if aligner is not None else SkillAligner(cfg, enc)
        self.tokens, self.dim = 1, cfg.skill_dim
        self.meta = {"xskill": cfg.model_dump(mode="json"), "skills": meta}

    @torch.no_grad()
    def attach(self, windows) -> None:
        """`skill` (samples, S): the skill of the clip starting at each sample's frame; `snapshot`
        (samples, M, S): its own demo's snapshot (the target arm's, while training)."""
        skills = torch.zeros(len(windows.h_t), self.dim)
        snaps = []
        for t0, _, fm in windows.pairs:
            z = self.skills.clip_skills(pool_grid(windows.h_t[t0:t0 + len(fm)], self.pool))
            skills[t0:t0 + len(fm)] = z
            snaps.append(self.skills.snapshot(z))
        windows.extras["skill"] = skills[torch.from_numpy(windows.target_rows())]
        windows.extras["snapshot"] = torch.stack(snaps)[torch.from_numpy(windows.index[:, 0])]

    def _predict(self, module: nn.Module, batch: dict) -> torch.Tensor:
        return module(pool_grid(batch["obs_hist"][:, -1], self.pool), batch["snapshot"])

    def extra(self, module, batch, training):
        # teacher forcing while training (XSkill's); validation conditions on the aligner's skill, as at test
        return (batch["skill"] if training else self._predict(module, batch))[:, None]

    def aux_loss(self, module, batch):
        pred = self._predict(module, batch)
        mse = ((pred - batch["skill"]) ** 2).sum(-1).mean()
        return self.weight * mse, {"align_mse": float(mse.detach()),
                                   "align_cos": float((pred * batch["skill"]).sum(-1).mean().detach())}

    def parts(self, module: nn.Module) -> dict[str, nn.Module]:
        return {"skills": self.skills, "aligner": module}

    @torch.inference_mode()
    def rollout_extra(self, prompt):
        """The snapshot of the source video's skills (`prompt.z_s`); per chunk the aligner's skill
        for the current frame, (1, S)."""
        snapshot = self.skills.snapshot(self.skills.clip_skills(pool_grid(prompt.z_s, self.pool)))
        return lambda z_t: self.module(pool_grid(z_t, self.pool)[None], snapshot[None])
