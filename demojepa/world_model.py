"""The action-conditioned latent world model `F_wm` (V-JEPA 2-AC).

Per recorded frame t the predictor sees the tokens `[a_t, s_t, z_t patches]`: the action and state
embedded by linear layers, the frozen encoder's layer-normed patch latents projected to the
predictor width. A block-causal (frame-causal) mask lets every token of frame t attend to all
tokens of frames <= t and none later; the output at frame t's patches predicts z_{t+1}
(layer-normed, as the targets are). With `residual` (our addition; off in the `paper` preset, which
follows V-JEPA 2-AC) the output is added to frame t's input latents, and the output projection
starts at zero: training starts from the copy-last predictor and learns the change, which makes
small CPU runs useful.

Conventions (DESIGN.md): state s = [x, y, z, roll, pitch, yaw, gripper] (m, rad as extrinsic xyz
Euler angles, closing fraction in [0, 1]); action a_t = s_{t+1} - s_t in the sense of
`pipelines.actions` (world-frame translation, Euler angles of R_{t+1} R_t^T, gripper difference),
one recorded frame per step. The state enters as [xyz, sin rpy, cos rpy, g] so the roll's wrap at
+-pi (a gripper pointing down) is not a jump; states and actions are standardised with statistics of
the training set held as buffers in the model.
"""

from __future__ import annotations

import functools

import torch
import torch.nn.functional as F
from torch import nn

from demojepa.config import EncoderConfig, WorldModelConfig
from demojepa.layers import Block, grid_positions, init_weights

COND_TOKENS = 2  # action, state
PROBE_DIMS = (0, 1, 2, 6)  # the state components the probe reads off a frame: tool xyz (m), gripper


def euler_to_matrix(rpy: torch.Tensor) -> torch.Tensor:
    """Extrinsic xyz Euler angles (..., 3) -> rotation matrices (..., 3, 3): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy.unbind(-1)
    cr, sr, cp, sp, cy, sy = r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin()
    row0 = torch.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1)
    row1 = torch.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1)
    row2 = torch.stack([-sp, cp * sr, cp * cr], -1)
    return torch.stack([row0, row1, row2], -2)


def matrix_to_euler(R: torch.Tensor) -> torch.Tensor:
    """Inverse of `euler_to_matrix` (pitch in [-pi/2, pi/2])."""
    pitch = torch.asin((-R[..., 2, 0]).clamp(-1.0, 1.0))
    roll = torch.atan2(R[..., 2, 1], R[..., 2, 2])
    yaw = torch.atan2(R[..., 1, 0], R[..., 0, 0])
    return torch.stack([roll, pitch, yaw], -1)


def integrate_states(s0: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """States after each action: s0 (B, 7), actions (B, H, 7) -> (B, H, 7) = s_1 .. s_H
    (`pipelines.actions.apply_action`, batched; the gripper clipped to [0, 1])."""
    out = []
    pos, R, g = s0[:, :3], euler_to_matrix(s0[:, 3:6]), s0[:, 6]
    for h in range(actions.shape[1]):
        a = actions[:, h]
        pos = pos + a[:, :3]
        R = euler_to_matrix(a[:, 3:6]) @ R
        g = (g + a[:, 6]).clamp(0.0, 1.0)
        out.append(torch.cat([pos, matrix_to_euler(R), g[:, None]], dim=-1))
    return torch.stack(out, dim=1) if out else s0.new_zeros(s0.shape[0], 0, s0.shape[1])


def state_features(s: torch.Tensor) -> torch.Tensor:
    """(..., 7) state -> (..., 10) [xyz, sin rpy, cos rpy, gripper]."""
    return torch.cat([s[..., :3], s[..., 3:6].sin(), s[..., 3:6].cos(), s[..., 6:7]], dim=-1)


def frame_causal_mask(T: int, tokens_per_frame: int, device=None) -> torch.Tensor:
    """(L, L) boolean mask, True = may attend: token i of frame t_i sees token j iff t_j <= t_i."""
    frame = torch.arange(T, device=device).repeat_interleave(tokens_per_frame)
    return frame[None, :] <= frame[:, None]


class StateProbe(nn.Module):
    """Reads the tool position and gripper `s[PROBE_DIMS]` = [x, y, z (m, world), gripper (0..1)] off
    one frame's layer-normed patch latents (..., N, D): a per-token projection to `width` channels
    keeps *where* each feature is, the flattened grid goes through a two-layer MLP. It predicts the
    standardised state (the world model's statistics); `WorldModel.probe_state` returns metres.

    Why: a goal is a latent, but the planner integrates the state of every candidate exactly from
    its actions (`integrate_states`); reading the goal's tool state off the goal latent lets the
    energy compare the two directly (`plan.state_weight`), the proprioceptive term of DINO-WM for
    goals that are only latents (the Dreamer Predictor's). Trained in stage 0 on the frozen
    encoder's latents of recorded frames (`stage0.probe_weight`); it never changes `F_wm`."""

    def __init__(self, tokens: int, embed_dim: int, width: int = 8, hidden: int = 128):
        super().__init__()
        self.reduce = nn.Linear(embed_dim, width)
        self.mlp = nn.Sequential(nn.Linear(tokens * width, hidden), nn.GELU(), nn.Linear(hidden, len(PROBE_DIMS)))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.reduce(z).flatten(-2))


class WorldModel(nn.Module):
    """`F_wm(z, s, a)`: next-frame patch latents from the frames so far (and, with
    `state_probe`, the tool state of a frame read off its latents: `probe_state`)."""

    def __init__(self, cfg: WorldModelConfig, enc: EncoderConfig):
        super().__init__()
        self.cfg, self.enc_cfg = cfg, enc
        self.grid = enc.grid
        self.predictor_embed = nn.Linear(enc.latent_dim, cfg.dim)
        self.action_encoder = nn.Linear(cfg.action_dim, cfg.dim)
        self.state_encoder = nn.Linear(cfg.state_dim + 3, cfg.dim)
        self.predictor_blocks = nn.ModuleList(Block(cfg.dim, cfg.heads, cfg.mlp_ratio) for _ in range(cfg.depth))
        self.predictor_norm = nn.LayerNorm(cfg.dim, eps=1e-6)
        self.predictor_proj = nn.Linear(cfg.dim, enc.latent_dim)
        self.register_buffer("action_mean", torch.zeros(cfg.action_dim))
        self.register_buffer("action_std", torch.ones(cfg.action_dim))
        self.register_buffer("state_mean", torch.zeros(cfg.state_dim + 3))
        self.register_buffer("state_std", torch.ones(cfg.state_dim + 3))
        # raw-state statistics of the probed components (m, gripper fraction)
        self.register_buffer("probe_mean", torch.zeros(len(PROBE_DIMS)))
        self.register_buffer("probe_std", torch.ones(len(PROBE_DIMS)))
        self.state_probe = StateProbe(self.grid ** 2, enc.latent_dim) if cfg.state_probe else None
        init_weights(self)
        if cfg.residual and cfg.residual_init_std > 0:  # start near the copy-last predictor
            nn.init.trunc_normal_(self.predictor_proj.weight, std=cfg.residual_init_std)
        elif cfg.residual:  # start as the copy-last predictor; learn the change
            nn.init.zeros_(self.predictor_proj.weight)

    @torch.no_grad()
    def set_normalisation(self, states: torch.Tensor, actions: torch.Tensor) -> None:
        """Standardise with the training set's statistics (states (N, 7), actions (N, 7))."""
        f = state_features(states.float())
        self.state_mean.copy_(f.mean(0))
        self.state_std.copy_(f.std(0).clamp_min(1e-3))
        self.action_mean.copy_(actions.float().mean(0))
        self.action_std.copy_(actions.float().std(0).clamp_min(1e-4))
        raw = states.float()[:, list(PROBE_DIMS)]
        self.probe_mean.copy_(raw.mean(0))
        self.probe_std.copy_(raw.std(0).clamp_min(1e-3))

    def probe_state(self, z: torch.Tensor) -> torch.Tensor:
        """Tool state [x, y, z (m), gripper] read off layer-normed latents (..., N, D) -> (..., 4)."""
        if self.state_probe is None:
            raise ValueError("this world model has no state probe (world_model.state_probe: false when trained)")
        return self.state_probe(z) * self.probe_std + self.probe_mean

    def state_distance(self, s: torch.Tensor, probed: torch.Tensor) -> torch.Tensor:
        """Mean |s[PROBE_DIMS] - probed| over the probed components, each in units of its
        training-set std (so metres and gripper fractions weigh alike); s (..., 7), probed (..., 4)."""
        return ((s[..., list(PROBE_DIMS)] - probed).abs() / self.probe_std).mean(-1)

    def _positions(self, T: int, device, t0: int = 0) -> torch.Tensor:
        """(T * (2 + N), 3) positions of frames t0..t0+T-1: action at (t, -1, -1), state at
        (t, -2, -2), patches at (t, row, col)."""
        G = self.grid
        patches = grid_positions(T, G, G, device=device).view(T, G * G, 3)
        patches[..., 0] += t0
        t = torch.arange(t0, t0 + T, device=device)
        cond = torch.stack([torch.stack([t, -torch.ones_like(t), -torch.ones_like(t)], -1),
                            torch.stack([t, -2 * torch.ones_like(t), -2 * torch.ones_like(t)], -1)], dim=1)
        return torch.cat([cond, patches], dim=1).reshape(-1, 3)

    def _tokens(self, z: torch.Tensor, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """(B, T, 2 + N, dim): per frame the embedded [action, state, patch latents]."""
        N = z.shape[2]
        if N != self.grid ** 2:
            raise ValueError(f"latents have {N} tokens per frame, the world model expects {self.grid ** 2}")
        a_tok = self.action_encoder((a - self.action_mean) / self.action_std).unsqueeze(2)
        s_tok = self.state_encoder((state_features(s) - self.state_mean) / self.state_std).unsqueeze(2)
        return torch.cat([a_tok, s_tok, self.predictor_embed(z)], dim=2)

    def _readout(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Patch outputs (B, T, N, dim) -> layer-normed next-frame latents (B, T, N, D)."""
        x = self.predictor_proj(self.predictor_norm(x))
        if self.cfg.residual:
            x = z + x
        return F.layer_norm(x, (x.shape[-1],))

    def forward(self, z: torch.Tensor, s: torch.Tensor, a: torch.Tensor,
                caches: list[dict] | None = None) -> torch.Tensor:
        """z (B, T, N, D) layer-normed latents of frames 0..T-1, s (B, T, 7), a (B, T, 7)
        -> (B, T, N, D): the prediction of frames 1..T, layer-normed. `caches` (one empty dict per
        block) are filled with the keys and values of all T frames, for `step` to continue from."""
        B, T, N, _ = z.shape
        x = self._tokens(z, s, a).flatten(1, 2)
        per = COND_TOKENS + N
        pos = self._positions(T, z.device)
        mask = frame_causal_mask(T, per, device=z.device)
        for blk, cache in zip(self.predictor_blocks, caches or [None] * len(self.predictor_blocks)):
            x = blk(x, pos, mask, cache)
        return self._readout(x.view(B, T, per, -1)[:, :, COND_TOKENS:], z)

    def step(self, z: torch.Tensor, s: torch.Tensor, a: torch.Tensor, t: int, caches: list[dict]) -> torch.Tensor:
        """One frame of incremental prediction: frame t's latents z (B, N, D), state and action (B, 7)
        -> prediction of frame t+1 (B, N, D). `caches` (one dict per block, empty at t = 0) hold the
        keys and values of frames < t; frame-causality makes this equal to `forward` on the whole
        sequence, at the cost of one frame's tokens per step."""
        x = self._tokens(z[:, None], s[:, None], a[:, None])[:, 0]
        pos = self._positions(1, z.device, t0=t)
        for blk, cache in zip(self.predictor_blocks, caches):
            x = blk(x, pos, None, cache)
        return self._readout(x[:, None, COND_TOKENS:], z[:, None])[:, 0]

    def losses(self, h: torch.Tensor, s: torch.Tensor, a: torch.Tensor, rollout_steps: int,
               kind: str = "l1", beta: float = 0.05,
               view_weights: tuple[float, ...] | None = None) -> dict[str, torch.Tensor]:
        """Teacher-forcing and rollout losses on a window. h (B, T, N, D) layer-normed target
        latents, s, a (B, T, 7). Teacher forcing predicts frames 1..T-1 from the true frames
        0..T-2; the rollout starts at frame 0 and feeds its own predictions for `rollout_steps` steps
        (recorded states and actions, as V-JEPA 2-AC). `kind`, `view_weights`: see `latent_loss`.

        The rollout shares the teacher-forced pass's frame 0 (the same true frame, and frame-causal
        attention makes its keys and values the same) and then runs one frame per step (`step`, key /
        value caches): `rollout_steps` R costs R - 1 frames of tokens on top of teacher forcing,
        not R (R + 1) / 2 - 1; loss and gradients are those of re-running `forward` on the growing
        sequence (test_world_model)."""
        T = h.shape[1]
        caches = [{} for _ in self.predictor_blocks] if rollout_steps > 1 else None
        z_tf = self(h[:, :T - 1], s[:, :T - 1], a[:, :T - 1], caches)
        out = {"tf": latent_loss(z_tf, h[:, 1:], kind, beta, view_weights)}
        if rollout_steps > 1:
            per = COND_TOKENS + h.shape[2]
            for cache in caches:                  # keep frame 0's keys and values only
                cache["k"], cache["v"] = cache["k"][:, :, :per], cache["v"][:, :, :per]
            preds = [z_tf[:, 0]]
            for n in range(1, rollout_steps):
                preds.append(self.step(preds[-1], s[:, n], a[:, n], n, caches))
            out["rollout"] = latent_loss(torch.stack(preds, 1), h[:, 1:rollout_steps + 1], kind, beta, view_weights)
        return out

    def probe_loss(self, h: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """MSE of the state probe on frames h (..., N, D) against their states s (..., 7), in the
        standardised units it predicts. On the frozen targets: no gradient reaches the predictor."""
        if self.state_probe is None:
            raise ValueError("this world model has no state probe (world_model.state_probe: false when trained)")
        return F.mse_loss(self.state_probe(h), (s[..., list(PROBE_DIMS)] - self.probe_mean) / self.probe_std)

    def rollout(self, z_t: torch.Tensor, s_t: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Predict H frames ahead for many action sequences at once (the planner's call).

        z_t: layer-normed latents of the current frame, (N, D) shared by all sequences or (B, N, D);
        s_t: its state (7,) or (B, 7); actions (B, H, 7). States after each action are integrated
        from the actions. Returns (B, H, N, D): predicted latents of frames t+1 .. t+H. Incremental
        (`step` with key/value caches): horizon H costs H frames of tokens, not H (H + 1) / 2."""
        B, H, _ = actions.shape
        if z_t.ndim == 2:
            z_t = z_t.unsqueeze(0)
        if s_t.ndim == 1:
            s_t = s_t.unsqueeze(0)
        z_t, s_t = z_t.expand(B, -1, -1), s_t.expand(B, -1)
        states = torch.cat([s_t[:, None], integrate_states(s_t, actions[:, :-1])], dim=1)
        caches: list[dict] = [{} for _ in self.predictor_blocks]
        z, out = z_t, []
        for h in range(H):
            z = self.step(z, states[:, h], actions[:, h], h, caches)
            out.append(z)
        return torch.stack(out, dim=1)


class MeanWorldModel(nn.Module):
    """An ensemble of world models over one encoder's latents, planned on as one: `rollout` is the mean of
    the members' predictions, so an action that only one member is wrong about moves the prediction half
    as far (the planner exploits a single model's errors: README, "the world model on the states the loop
    visits"). `member_rollouts` keeps them apart, for the planner's disagreement penalty
    (`plan.disagreement`). The state probe is the first member's."""

    def __init__(self, members: list[nn.Module]):
        super().__init__()
        if not members:
            raise ValueError("an ensemble needs at least one world model")
        self.members = nn.ModuleList(members)
        self.state_probe = members[0].state_probe

    def member_rollouts(self, z_t: torch.Tensor, s_t: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Each member's rollout, stacked: (M, B, H, N, D)."""
        return torch.stack([m.rollout(z_t, s_t, actions) for m in self.members])

    def rollout(self, z_t: torch.Tensor, s_t: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.member_rollouts(z_t, s_t, actions).mean(0)

    def probe_state(self, z: torch.Tensor) -> torch.Tensor:
        return self.members[0].probe_state(z)

    def state_distance(self, s: torch.Tensor, probed: torch.Tensor) -> torch.Tensor:
        return self.members[0].state_distance(s, probed)


def latent_loss(pred: torch.Tensor, target: torch.Tensor, kind: str = "l1", beta: float = 0.05,
                view_weights: tuple[float, ...] | None = None) -> torch.Tensor:
    """Mean L1 (V-JEPA 2-AC) or smooth L1: quadratic below `beta`, L1 above. Most patch latents do
    not change between frames; under plain L1 their sign-noise gradients drown the few moving
    tokens' signal in small runs, the quadratic core silences them. `view_weights` (stacked views,
    `stage0.view_weights`) weighs each view's channels as `energy` does: None or equal = the mean."""
    if kind == "l1":
        d = (pred - target).abs()
    elif kind == "smooth_l1":   # reduction "none" then mean: the same value and gradient as "mean"
        d = F.smooth_l1_loss(pred, target, beta=beta, reduction="none")
    else:
        raise ValueError(f"unknown latent loss {kind!r} (l1, smooth_l1)")
    return weigh_views(d, view_weights).mean()


def energy(z_pred: torch.Tensor, goal: torch.Tensor, kind: str = "l1",
           view_weights: tuple[float, ...] | None = None) -> torch.Tensor:
    """Energy (latent distance) per sequence over tokens and channels: mean |z_pred - goal| (`l1`,
    V-JEPA 2-AC and the paper) or mean (z_pred - goal)^2 (`l2`); (..., N, D) against (N, D) -> (...).
    `view_weights` (one per view of a frame of stacked views, `encoder.views`, whose latents lie side
    by side in the channels) weighs each view's channels, normalised to mean 1: None or equal weights
    are the plain mean."""
    diff = z_pred - goal
    if kind == "l1":
        d = diff.abs()
    elif kind == "l2":
        d = diff.square()
    else:
        raise ValueError(f"unknown energy {kind!r} (l1, l2)")
    return weigh_views(d, view_weights).mean(dim=(-2, -1))


def disagreement(members: torch.Tensor, kind: str = "l1", view_weights: tuple[float, ...] | None = None) -> torch.Tensor:
    """The spread of an ensemble's predictions (M, ..., N, D) -> (...): the mean over members of each one's
    `energy` distance to the members' mean (0 for one member)."""
    return energy(members, members.mean(0), kind, view_weights).mean(0)


def check_view_weights(view_weights: tuple[float, ...] | None, views: int, name: str = "plan.view_weights") -> None:
    """`plan.view_weights` (or `stage0.view_weights`, `name`) must give one weight per view the encoder
    encodes (`encoder.views`)."""
    if view_weights is not None and len(view_weights) != views:
        raise ValueError(f"{name} has {len(view_weights)} weight(s), but the encoder encodes {views} "
                         f"view(s) per frame (encoder.views)")


def weigh_views(d: torch.Tensor, view_weights: tuple[float, ...] | None) -> torch.Tensor:
    """Per-channel distances d (..., D) of stacked views' latents with each view's channels times its
    weight (`view_channel_weights`, mean 1); None or equal weights: d itself, so its mean is the plain
    mean bit for bit (the energy's and the latent losses' shared weighting)."""
    if view_weights is None or len(set(view_weights)) == 1:
        return d
    return d * view_channel_weights(tuple(view_weights), d.shape[-1]).to(d)


@functools.lru_cache(maxsize=16)
def view_channel_weights(view_weights: tuple[float, ...], dim: int) -> torch.Tensor:
    """(dim,) channel weights of `energy`: each view's weight over its dim / views channels, mean 1.
    Cached: the planner's energy and the training loss ask for the same few on every call (read only)."""
    v = len(view_weights)
    if dim % v:
        raise ValueError(f"plan.view_weights has {v} weights, but the latents' {dim} channels are not {v} views")
    w = torch.tensor(view_weights, dtype=torch.float32)
    return (w * v / w.sum()).repeat_interleave(dim // v)
