"""VPP (Video Prediction Policy, Hu et al., ICML 2025), scaled down: the paper's predictive-feature baseline.

VPP fine-tunes a video diffusion model (Stable Video Diffusion) on manipulation videos and conditions
its policy on the model's *predictive visual representations*: the hidden states of one denoising
pass from pure noise, which already carry where the scene is going. No video model is downloaded
here; the analogue is trained on our stores (say so when reporting it):

- `LatentVideoModel`: a diffusion transformer over the frozen encoder's latents. It denoises the
  latents of the next `future` frames, `stride` recorded frames apart, each pooled to P = `pool`^2
  tokens (`latents.pool_grid`), conditioned on the current frame's pooled latents and a task token
  (VPP's language instruction: one learned embedding per task it trained on, one more for a task it
  never saw). DDPM, squaredcos_cap_v2 (diffusers' scheduler), `prediction` v (Stable Video
  Diffusion's parameterisation: at the noisiest step it is the clean future itself; with epsilon the
  last step's x0 estimate divides by sqrt(alpha_bar) ~ 0 and the samples are noise, measured in the
  README); trained on both arms' videos. Latents are divided by their training std (`scale`) so that noise and signal match.
- `features`: one pass at the noisiest step from a fixed noise (a buffer, so the features are a
  function of the frame and the task): the hidden states of blocks `feature_blocks` over the
  future tokens, concatenated, (B, future * P, len(feature_blocks) * dim).
- `VideoFormer`: VPP's Video Former, learned queries cross-attending to those features, trained with
  the policy; its tokens condition the Diffusion Policy (`policy.extra_*`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.utils.data import Dataset

from demojepa.config import EncoderConfig, VPPConfig
from demojepa.latents import pool_grid
from demojepa.policy import Adapter, _layer, _time_embedding


class LatentVideoModel(nn.Module):
    def __init__(self, cfg: VPPConfig, enc: EncoderConfig, tasks: list[str]):
        super().__init__()
        self.cfg, self.tasks = cfg, list(tasks)
        d, p, D = cfg.dim, cfg.pool * cfg.pool, enc.latent_dim
        self.future_tokens = cfg.future * p
        self.task_emb = nn.Embedding(len(self.tasks) + 1, d)          # the last: a task it never trained on
        self.obs_in, self.fut_in = nn.Linear(D, d), nn.Linear(D, d)
        self.obs_pos = nn.Parameter(torch.randn(p, d) * 0.02)
        self.fut_pos = nn.Parameter(torch.randn(self.future_tokens, d) * 0.02)
        self.time_mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d))
        self.blocks = nn.ModuleList(_layer(d, cfg.heads, 0.0, False) for _ in range(cfg.depth))
        self.out = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, D))
        self.register_buffer("scale", torch.ones(()))
        self.register_buffer("noise", torch.randn(self.future_tokens, D, generator=torch.Generator().manual_seed(0)))
        self._sched = None

    @property
    def scheduler(self):
        if self._sched is None:
            from diffusers import DDPMScheduler

            self._sched = DDPMScheduler(num_train_timesteps=self.cfg.diffusion_steps,
                                        beta_schedule="squaredcos_cap_v2", prediction_type=self.cfg.prediction,
                                        clip_sample=False)
        return self._sched

    def task_ids(self, names: list[str]) -> torch.Tensor:
        """Task tokens of `names`; a task it did not train on gets the shared unseen-task token."""
        unseen = len(self.tasks)
        return torch.tensor([self.tasks.index(n) if n in self.tasks else unseen for n in names])

    def forward(self, noisy: torch.Tensor, k: torch.Tensor, obs: torch.Tensor, task: torch.Tensor):
        """(the prediction -- noise or velocity -- (B, future*P, D), hidden states of every block over the future tokens)
        for scaled noisy future latents (B, future*P, D) at steps k (B,), the current frame's pooled
        latents obs (B, P, D) and task ids (B,)."""
        d = self.cfg.dim
        x = torch.cat([self.task_emb(task)[:, None], self.time_mlp(_time_embedding(k, d))[:, None],
                       self.obs_in(obs) + self.obs_pos, self.fut_in(noisy) + self.fut_pos], dim=1)
        hidden = []
        for block in self.blocks:
            x = block(x)
            hidden.append(x[:, -self.future_tokens:])
        return self.out(x[:, -self.future_tokens:]), hidden

    def loss(self, future: torch.Tensor, obs: torch.Tensor, task: torch.Tensor, g=None) -> torch.Tensor:
        x0 = future.flatten(1, 2) / self.scale
        noise = torch.randn(x0.shape, generator=g).to(x0.device)
        k = torch.randint(0, self.cfg.diffusion_steps, (len(x0),), generator=g).to(x0.device)
        out, _ = self(self.scheduler.add_noise(x0, noise, k), k, obs, task)
        target = noise if self.cfg.prediction == "epsilon" else self.scheduler.get_velocity(x0, noise, k)
        return ((out - target) ** 2).mean()

    @torch.no_grad()
    def predict(self, obs: torch.Tensor, task: torch.Tensor, steps: int = 10, g=None) -> torch.Tensor:
        """Sampled future latents (B, future, P, D) by `steps` DDIM steps (a diagnostic)."""
        from diffusers import DDIMScheduler

        ddim = DDIMScheduler.from_config(self.scheduler.config)
        ddim.set_timesteps(steps)
        x = torch.randn((len(obs), self.future_tokens, self.noise.shape[1]), generator=g).to(obs.device)
        for k in ddim.timesteps:
            out, _ = self(x, k.expand(len(x)).to(obs.device), obs, task)
            x = ddim.step(out, k, x).prev_sample
        return (x * self.scale).reshape(len(obs), self.cfg.future, -1, x.shape[-1])

    @torch.no_grad()
    def features(self, obs: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
        """VPP's predictive features (B, future*P, len(feature_blocks)*dim): one pass at the noisiest
        step from the fixed noise."""
        k = torch.full((len(obs),), self.cfg.diffusion_steps - 1, device=obs.device)
        _, hidden = self(self.noise.expand(len(obs), -1, -1), k, obs, task)
        return torch.cat([hidden[b] for b in self.cfg.feature_blocks], dim=-1)


class VideoFormer(nn.Module):
    """Features (B, T, in_dim) -> (B, queries, dim): learned queries cross-attending to them."""

    def __init__(self, cfg: VPPConfig, dim: int, heads: int):
        super().__init__()
        tokens = cfg.future * cfg.pool * cfg.pool
        self.inp = nn.Linear(len(cfg.feature_blocks) * cfg.dim, dim)
        self.pos = nn.Parameter(torch.randn(tokens, dim) * 0.02)
        self.queries = nn.Parameter(torch.randn(cfg.former_queries, dim) * 0.02)
        self.layers = nn.TransformerDecoder(_layer(dim, heads, 0.0, True), cfg.former_depth)
        self.norm = nn.LayerNorm(dim)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        mem = self.inp(features) + self.pos
        return self.norm(self.layers(self.queries.expand(len(features), -1, -1), mem))


class VideoClips(Dataset):
    """Video-model samples on pooled latents (rows, P, D): `episodes` = (first row, length, task id).
    Sample (episode, t): the frame t's latents, those of frames t + stride*j, j = 1..future (clamped
    to the episode's last: the scene stays), and the task id."""

    def __init__(self, pooled: torch.Tensor, episodes: list[tuple[int, int, int]], cfg: VPPConfig):
        self.pooled, self.episodes, self.cfg = pooled, episodes, cfg
        self.index = np.array([(e, t) for e, (_, L, _) in enumerate(episodes) for t in range(L)],
                              dtype=np.int64).reshape(-1, 2)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, item) -> dict:
        i = item[0] if isinstance(item, tuple) else item
        e, t = (int(x) for x in self.index[i])
        r0, L, task = self.episodes[e]
        fut = [r0 + min(t + self.cfg.stride * j, L - 1) for j in range(1, self.cfg.future + 1)]
        return {"obs": self.pooled[r0 + t], "future": self.pooled[fut], "task": torch.tensor(task)}


class VideoObjective:
    """The video model's DDPM loss; validation adds the error of a sampled future (L1 per latent)
    against copying the current frame forward (what a model that predicts nothing would say)."""

    def __init__(self, model: LatentVideoModel):
        self.module = model

    def trainable(self):
        return list(self.module.parameters())

    def loss(self, batch, g):
        return self.module.loss(batch["future"], batch["obs"], batch["task"], g), {}

    def validate(self, batch, g):
        m = self.module
        pred = m.predict(batch["obs"], batch["task"], g=g)
        copy = batch["obs"][:, None].expand_as(batch["future"])
        return {"loss": float(m.loss(batch["future"], batch["obs"], batch["task"], g)),
                "future_l1": float((pred - batch["future"]).abs().mean()),
                "copy_l1": float((copy - batch["future"]).abs().mean())}


class VPPAdapter(Adapter):
    """The action phase's adapter: the Video Former (`module`, trained with the policy) over the
    frozen video model's features (precomputed per sample: the video model is frozen and its
    features a function of the frame and the task)."""

    method = "vpp"

    def __init__(self, video: LatentVideoModel, cfg: VPPConfig, dim: int, heads: int, meta: dict,
                 former: VideoFormer | None = None):
        self.video, self.pool = video, cfg.pool
        self.module = former if former is not None else VideoFormer(cfg, dim, heads)
        self.tokens, self.dim = cfg.former_queries, dim
        self.meta = {"vpp": cfg.model_dump(mode="json"), "video": {**meta, "tasks": video.tasks}}

    @torch.no_grad()
    def attach(self, windows, batch: int = 256) -> None:
        """`features` (samples, future*P, F): the video model's features of each sample's frame and task."""
        rows = torch.from_numpy(windows.target_rows())
        task = self.video.task_ids(windows.tasks)[torch.from_numpy(windows.index[:, 0])]
        obs = pool_grid(windows.h_t[rows], self.pool)
        windows.extras["features"] = torch.cat([self.video.features(obs[s:s + batch], task[s:s + batch])
                                                for s in range(0, len(rows), batch)])

    def extra(self, module, batch, training):
        return module(batch["features"])

    def parts(self, module: nn.Module) -> dict[str, nn.Module]:
        return {"video": self.video, "former": module}

    @torch.inference_mode()
    def rollout_extra(self, prompt):
        """Per chunk the features of the current frame under the task's token (`prompt.task`; a task
        the video model never trained on gets the unseen-task token), through the Video Former."""
        task = self.video.task_ids([prompt.task])
        return lambda z_t: self.module(self.video.features(pool_grid(z_t, self.pool)[None], task))[0]
