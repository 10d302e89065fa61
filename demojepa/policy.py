"""Action policies for the paper's baselines (issue 19): Diffusion Policy (DP) and Demo-DP.

Both map what the target arm sees to its actions, with no world model and no planner: the frozen
encoder's latents `z_{t-F+1..t}` (F = `obs_frames`, each (N, D), layer-normed as every stage's) --
or, with `vision: pixels`, the RGB frames through a CNN of the policy's own, trained end to end as
diffusion_policy trains its ResNet -- and the arm's state `s_t` (7,) condition a diffusion model
over a chunk `a_{t:t+H-1}` (H, 7) of the
V-JEPA 2-AC action deltas (m, rad, closing fraction; world frame). Demo-DP adds the Dreamer
Predictor's latent goal `P(z^t, z^s_i, z^s_{i+Delta})` (N, D) from the source demo to the condition
(paper, "Demo-DP"): the goal the planner steers toward becomes a conditioning signal instead.

The denoiser is diffusion_policy's transformer variant (the paper's Demo-DP table: causal attention
over the action tokens, condition layers, time conditioning): the condition tokens -- F x N latent
tokens, one state token, with Demo-DP N goal tokens -- pass `cond_depth` self-attention layers once
per chunk (`condition`); the noisy action tokens pass `depth` causal decoder layers that
cross-attend to them and to the diffusion step's token (`forward`). Actions are scaled to [-1, 1]
per dimension by the training actions' range (buffers saved with the weights), states standardised.

Training adds DDPM noise (diffusers' `DDPMScheduler`: `diffusion_steps`, `beta_schedule`,
`prediction` = epsilon, the paper's settings) and regresses it; inference runs diffusers'
`DDIMScheduler` for `inference_steps` steps, as diffusion_policy does. `PolicyActor` executes the
first `execute` actions of each chunk and predicts again (receding horizon): the actor of the
closed-loop harness (`demojepa.imitate`), in place of the CEM planner.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import nn

from demojepa.cem import PlanResult
from demojepa.config import EncoderConfig, PolicyConfig

ACTION_DIM = 7


def tokens_per_frame(enc: EncoderConfig) -> int:
    return (enc.img_size // enc.patch_size) ** 2


def _schedulers(cfg: PolicyConfig):
    """(DDPM for training, DDIM for inference), on one noise schedule; diffusers is imported here only."""
    from diffusers import DDIMScheduler, DDPMScheduler

    kw = dict(num_train_timesteps=cfg.diffusion_steps, beta_schedule=cfg.beta_schedule,
              prediction_type=cfg.prediction, clip_sample=True)
    ddim = DDIMScheduler(**kw, set_alpha_to_one=True)
    ddim.set_timesteps(cfg.inference_steps)
    return DDPMScheduler(**kw), ddim


def _time_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of diffusion steps t (B,) -> (B, dim)."""
    half = dim // 2
    freq = torch.exp(-math.log(10_000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / max(half - 1, 1))
    x = t.float()[:, None] * freq[None]
    return torch.cat([x.sin(), x.cos()], dim=-1)


class PixelEncoder(nn.Module):
    """The policy's own vision for `vision: pixels`: uint8 frames (B, H, W, 3) -> tokens (B, g*g, dim)
    on the encoder's patch grid g = H / patch (four stride-2 conv blocks, GroupNorm, Mish; an
    adaptive pool to the grid), with a random shift of up to `shift` px per frame while training."""

    def __init__(self, dim: int, grid: int, shift: int):
        super().__init__()
        chans = (32, 64, 128, dim)
        layers, c_in = [], 3
        for c in chans:
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GroupNorm(8 if c % 8 == 0 else 1, c), nn.Mish()]
            c_in = c
        self.net, self.pool, self.shift = nn.Sequential(*layers), nn.AdaptiveAvgPool2d(grid), shift

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        x = rgb.permute(0, 3, 1, 2).float().div(255.0).sub(0.5).mul(2.0)
        if self.training and self.shift > 0:          # DrQ-style random shift: pad by replication, crop back
            B, _, H, W = x.shape
            p = self.shift
            x = nn.functional.pad(x, (p, p, p, p), mode="replicate")
            dx, dy = torch.randint(0, 2 * p + 1, (2, B))
            x = torch.stack([x[b, :, dy[b]:dy[b] + H, dx[b]:dx[b] + W] for b in range(B)])
        return self.pool(self.net(x)).flatten(2).transpose(1, 2)


def _layer(dim: int, heads: int, dropout: float, decoder: bool) -> nn.Module:
    cls = nn.TransformerDecoderLayer if decoder else nn.TransformerEncoderLayer
    return cls(dim, heads, dim_feedforward=4 * dim, dropout=dropout, activation="gelu", batch_first=True,
               norm_first=True)


class DiffusionPolicy(nn.Module):
    """The denoiser `eps_theta(a^k, k | z_{t-F+1..t}, s_t[, goal])` and its sampler (module docstring)."""

    def __init__(self, cfg: PolicyConfig, enc: EncoderConfig):
        super().__init__()
        self.cfg, self.enc = cfg, enc
        d, n = cfg.dim, tokens_per_frame(enc)
        if cfg.vision == "pixels":
            self.obs_in = PixelEncoder(d, enc.img_size // enc.patch_size, cfg.shift)
        else:
            self.obs_in = nn.Linear(enc.latent_dim, d)
        self.obs_pos = nn.Parameter(torch.zeros(cfg.obs_frames * n, d))
        self.state_in = nn.Linear(ACTION_DIM, d)
        if cfg.goal:
            self.goal_in = nn.Linear(enc.latent_dim, d)
            self.goal_pos = nn.Parameter(torch.zeros(n, d))
        if cfg.extra_tokens:
            self.extra_in = nn.Linear(cfg.extra_dim, d)
            self.extra_pos = nn.Parameter(torch.zeros(cfg.extra_tokens, d))
        self.cond = nn.TransformerEncoder(_layer(d, cfg.heads, cfg.dropout_attn, False), cfg.cond_depth,
                                          enable_nested_tensor=False) if cfg.cond_depth else None
        self.time_mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d))
        self.action_in = nn.Linear(ACTION_DIM, d)
        self.action_pos = nn.Parameter(torch.zeros(cfg.horizon, d))
        self.decoder = nn.TransformerDecoder(_layer(d, cfg.heads, cfg.dropout_attn, True), cfg.depth)
        self.head = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, ACTION_DIM))
        self.register_buffer("causal", torch.triu(torch.full((cfg.horizon, cfg.horizon), float("-inf")), 1),
                             persistent=False)
        # normalisation, set from the training data (`fit_normalisation`) and saved with the weights
        self.register_buffer("action_low", -torch.ones(ACTION_DIM))
        self.register_buffer("action_high", torch.ones(ACTION_DIM))
        self.register_buffer("state_mean", torch.zeros(ACTION_DIM))
        self.register_buffer("state_std", torch.ones(ACTION_DIM))
        for p in (self.obs_pos, self.action_pos, *([self.goal_pos] if cfg.goal else []),
                  *([self.extra_pos] if cfg.extra_tokens else [])):
            nn.init.normal_(p, std=0.02)
        self._sched = None

    # ------------------------------------------------------------------ normalisation
    @torch.no_grad()
    def fit_normalisation(self, actions: torch.Tensor, states: torch.Tensor) -> None:
        """Per-dimension action range -> [-1, 1] and state standardisation from training rows (M, 7);
        a dimension that never moves (frozen rotation) keeps a unit range."""
        lo, hi = actions.amin(0), actions.amax(0)
        flat = (hi - lo) < 1e-6
        self.action_low.copy_(torch.where(flat, lo - 1, lo))
        self.action_high.copy_(torch.where(flat, hi + 1, hi))
        self.state_mean.copy_(states.mean(0))
        self.state_std.copy_(states.std(0).clamp_min(1e-3))

    def normalise(self, actions: torch.Tensor) -> torch.Tensor:
        return 2 * (actions - self.action_low) / (self.action_high - self.action_low) - 1

    def denormalise(self, x: torch.Tensor) -> torch.Tensor:
        return (x.clamp(-1, 1) + 1) / 2 * (self.action_high - self.action_low) + self.action_low

    @property
    def schedulers(self):
        if self._sched is None:
            self._sched = _schedulers(self.cfg)
        return self._sched

    # ------------------------------------------------------------------ the network
    def condition(self, obs_hist: torch.Tensor, state: torch.Tensor, goal: torch.Tensor | None = None,
                  extra: torch.Tensor | None = None) -> torch.Tensor:
        """Condition tokens (B, M, dim) from the last F observations -- latents (B, F, N, D), or with
        `vision: pixels` uint8 frames (B, F, H, W, 3) -- states (B, 7), for Demo-DP goals (B, N, D),
        and with `extra_tokens` the adapter's tokens (B, extra_tokens, extra_dim)."""
        B, Fr = obs_hist.shape[:2]
        if Fr != self.cfg.obs_frames:
            raise ValueError(f"the policy conditions on {self.cfg.obs_frames} frames, got {Fr}")
        if self.cfg.vision == "pixels":
            H, W = obs_hist.shape[2:4]
            if (H, W) != (self.enc.img_size, self.enc.img_size) or obs_hist.shape[-1] != 3:
                raise ValueError(f"the policy sees {self.enc.img_size}x{self.enc.img_size} RGB frames, got "
                                 f"{tuple(obs_hist.shape[2:])}")
            tokens = self.obs_in(obs_hist.reshape(B * Fr, H, W, 3)).reshape(B, -1, self.cfg.dim)
        else:
            if obs_hist.shape[2] != tokens_per_frame(self.enc):
                raise ValueError(f"the policy conditions on {tokens_per_frame(self.enc)} tokens per frame, "
                                 f"got {obs_hist.shape[2]}")
            tokens = self.obs_in(obs_hist.reshape(B, Fr * obs_hist.shape[2], -1))
        parts = [tokens + self.obs_pos,
                 self.state_in((state - self.state_mean) / self.state_std)[:, None]]
        if self.cfg.goal:
            if goal is None:
                raise ValueError("a Demo-DP policy needs the Dreamer Predictor's goal")
            parts.append(self.goal_in(goal) + self.goal_pos)
        if self.cfg.extra_tokens:
            want = (self.cfg.extra_tokens, self.cfg.extra_dim)
            if extra is None or tuple(extra.shape[1:]) != want:
                raise ValueError(f"the policy needs its adapter's condition tokens {want}, got "
                                 f"{None if extra is None else tuple(extra.shape[1:])}")
            parts.append(self.extra_in(extra) + self.extra_pos)
        memory = torch.cat(parts, dim=1)
        return self.cond(memory) if self.cond is not None else memory

    def forward(self, noisy: torch.Tensor, k: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        """The denoiser's output (B, H, 7) for normalised noisy actions (B, H, 7) at diffusion steps k (B,)."""
        t_tok = self.time_mlp(_time_embedding(k, self.cfg.dim))[:, None]
        x = self.action_in(noisy) + self.action_pos
        x = self.decoder(x, torch.cat([t_tok, memory], dim=1), tgt_mask=self.causal)
        return self.head(x)

    # ------------------------------------------------------------------ training and sampling
    def loss(self, actions: torch.Tensor, memory: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """The DDPM loss for recorded action chunks (B, H, 7): noise at a random step, regress the
        noise (`epsilon`) or the clean chunk (`sample`)."""
        ddpm, _ = self.schedulers
        a0 = self.normalise(actions)
        noise = torch.randn(a0.shape, generator=generator).to(a0.device)
        k = torch.randint(0, self.cfg.diffusion_steps, (len(a0),), generator=generator).to(a0.device)
        noisy = ddpm.add_noise(a0, noise, k)
        target = noise if self.cfg.prediction == "epsilon" else a0
        return ((self(noisy, k, memory) - target) ** 2).mean()

    @torch.no_grad()
    def sample(self, memory: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Action chunks (B, H, 7), in action units, by `inference_steps` DDIM steps from noise."""
        _, ddim = self.schedulers
        x = torch.randn((len(memory), self.cfg.horizon, ACTION_DIM), generator=generator).to(memory.device)
        for k in ddim.timesteps:
            out = self(x, k.expand(len(x)).to(memory.device), memory)
            x = ddim.step(out, k, x).prev_sample
        return self.denormalise(x)


class Adapter:
    """What a baseline adds to the Diffusion Policy (XSkill, VPP): a `module` trained with it (and
    averaged with it) whose output is the policy's extra condition, `tokens` x `dim`; `attach` puts
    the per-sample inputs it needs on the windows (`PolicyWindows.extras`); `extra` gives the tokens
    of a batch (`training`: the training batch, else validation, as at test); `aux_loss` its own
    loss, if any; `parts` the models the finished run holds; `meta` goes into policy.json;
    `rollout_extra(prompt)` the closed loop's `z_t -> tokens` for one rollout (`PolicyActor`)."""

    method: str
    module: nn.Module
    tokens: int
    dim: int
    meta: dict

    def attach(self, windows) -> None:
        raise NotImplementedError

    def extra(self, module: nn.Module, batch: dict, training: bool) -> torch.Tensor:
        raise NotImplementedError

    def aux_loss(self, module: nn.Module, batch: dict) -> tuple[torch.Tensor | None, dict]:
        return None, {}

    def parts(self, module: nn.Module) -> dict[str, nn.Module]:
        """The models the finished run holds beside the policy, by file name (`module`: the trained
        adapter module, averaged)."""
        raise NotImplementedError

    def rollout_extra(self, prompt) -> Callable[[torch.Tensor], torch.Tensor]:
        raise NotImplementedError


class PolicyActor:
    """The closed loop's actor for a `DiffusionPolicy`: keeps the last `obs_frames` observations
    (latents, or frames with `vision: pixels`), predicts a chunk when the previous one's first
    `execute` actions are spent, returns one action per call.
    `distance` (and `view_weights`) is the latent distance of the loop's goal test (Demo-DP's goal index advances as the
    planner's does). `extra(z_t) -> (extra_tokens, extra_dim)`: the condition tokens of a policy with
    an adapter (XSkill's predicted skill, VPP's predictive features), computed once per chunk."""

    def __init__(self, policy: DiffusionPolicy, distance: str = "l1",
                 extra: Callable[[torch.Tensor], torch.Tensor] | None = None,
                 view_weights: tuple[float, ...] | None = None):
        if bool(policy.cfg.extra_tokens) != (extra is not None):
            raise ValueError("a policy with extra condition tokens needs its adapter (and only such a policy)")
        self.policy, self.distance, self.extra, self.view_weights = policy, distance, extra, view_weights
        self.reset()

    def reset(self) -> None:
        self._history: list[torch.Tensor] = []
        self._queue: list[torch.Tensor] = []

    @torch.inference_mode()
    def act(self, z_t: torch.Tensor, s_t, goal: torch.Tensor | None, generator: torch.Generator | None = None,
            rgb=None) -> PlanResult:
        F_ = self.policy.cfg.obs_frames
        if self.policy.cfg.vision == "pixels":
            if rgb is None:
                raise ValueError("a pixels policy needs the frame (rgb)")
            obs = torch.as_tensor(rgb)
        else:
            obs = z_t
        self._history = self._history[1:] + [obs] if self._history else [obs] * F_   # padded by the first frame
        if not self._queue:
            s = torch.as_tensor(s_t, dtype=torch.float32).reshape(1, ACTION_DIM)
            goal = goal[None] if self.policy.cfg.goal and goal is not None else None
            extra = self.extra(z_t)[None] if self.extra is not None else None
            memory = self.policy.condition(torch.stack(self._history)[None], s, goal, extra)
            chunk = self.policy.sample(memory, generator)[0]
            self._queue = list(chunk[: self.policy.cfg.execute])
        a = self._queue.pop(0)
        return PlanResult(a[None], [], float("nan"), torch.zeros(1, ACTION_DIM))
