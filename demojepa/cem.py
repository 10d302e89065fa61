"""The Cross-Entropy Method over action sequences in the world model (Algorithm 1).

Given the current latents `z_t` (N, D) (layer-normed, `VisionTransformer.latents`), the arm's state
`s_t` (7,) and a goal latent `goal` (N, D), CEM searches action sequences `a_{t:t+H-1}` (H, 7) --
the V-JEPA 2-AC deltas of one recorded frame each: `[dxyz (m, world), drpy (rad), dgripper]` --
that minimise the energy `d(F_wm(z_t, s_t, a)_{t+H}, goal)` of the *final* predicted frame:

    M = 0, S = init_std
    repeat L times:
        a_1..a_N ~ N(M, diag(S^2)), projected into the bounds
        E_i = d(rollout(z_t, s_t, a_i)[H], goal)          one batched rollout of all N sequences
        elites = the K lowest E_i
        M <- beta M + (1 - beta) mean(elites);  S <- beta S + (1 - beta) std(elites)
    return M (projected)

With `state_weight` w > 0 the energy gains the proprioceptive term of DINO-WM, for goals that are
only latents: `E_i += w * state_distance(s^i_{t+H}, probe(goal))`, where s^i_{t+H} is the state
integrated from candidate i's actions (exact, as V-JEPA 2-AC advances the pose) and `probe(goal)` the
tool position and gripper the world model's state probe reads off the goal latent. w = 0 is the
paper's energy.

With `disagreement` lambda > 0 (an ensemble of world models, `MeanWorldModel`: members trained apart)
the energy is pessimistic where the members disagree, as in model-based offline RL (PETS, MOPO): the
planner otherwise picks the actions one model is wrong about (README, realised / promised progress),

    E_i = d(mean_m z^m_{t+H}, goal) + lambda * mean_m d(z^m_{t+H}, mean_m z^m_{t+H}),

the second term on the same distance as the first; lambda = 0 plans on the members' mean alone.

With `gripper: branches` the gripper is not searched: CEM runs twice over the arm's motion, with
dgripper 0 throughout (keep) and with dgripper +-`gripper_toggle` at the first step (toggle: close
when the measured closing fraction is below `pipelines.actions.SHUT`, else open), and the branch of
lower final energy is returned -- a binary choice for the target arm's latched gripper, which averaging elites' dgripper
rarely pushes past the latch threshold.

With `gripper: absolute` (the paper's deploy code) CEM searches the gripper as an absolute closing
target g_h in [0, 1] per step instead of a delta: its mean starts at the measured fraction s_t[6]
("keep") with std `gripper_std` (1 in the paper), and each candidate's targets become the world
model's deltas g_0 - s_t[6], g_1 - g_0, ... -- a close is one target near 1, which the elites'
mean reaches without the deltas of a horizon cancelling. The returned plan is in deltas, as in
the other modes (the loop's latch reads its first step).

Bounds (`PlanConfig`): |dxyz| <= max_translation (the sequence is scaled down, direction kept),
|drpy_j| <= max_rotation (or drpy = 0 with `freeze_rotation`), dgripper in `gripper_range`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from demojepa.config import PlanConfig
from demojepa.world_model import disagreement, energy, integrate_states
from pipelines.actions import SHUT


def bf16_pays(device: torch.device | str = "cpu") -> bool:
    """Whether `plan.bf16` can speed the rollouts on `device`: a CUDA GPU with bfloat16, or a CPU whose oneDNN
    has bfloat16 kernels (AVX-512 / AMX). Elsewhere (an AVX2-only CPU, e.g. AMD Zen 2) autocast emulates
    bfloat16 and a plan costs ~7x its float32 time (README, a pessimistic planner), so the planner stays in float32."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    if device.type != "cpu":
        return False
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):   # a torch build without oneDNN
        return False


def project(actions: torch.Tensor, cfg: PlanConfig) -> torch.Tensor:
    """Actions (..., 7) moved into the planner's bounds (a new tensor)."""
    out = actions.clone()
    xyz = out[..., :3]
    norm = xyz.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    out[..., :3] = xyz * (cfg.max_translation / norm).clamp(max=1.0)
    if cfg.freeze_rotation:
        out[..., 3:6] = 0.0
    else:
        out[..., 3:6] = out[..., 3:6].clamp(-cfg.max_rotation, cfg.max_rotation)
    out[..., 6] = out[..., 6].clamp(*cfg.gripper_range)
    return out


@dataclass
class PlanResult:
    """`actions` (H, 7): the final mean M; `energies`: the mean elite energy after each iteration;
    `energy`: the energy of `actions` itself (one more rollout); `std`: the final S."""

    actions: torch.Tensor
    energies: list[float]
    energy: float
    std: torch.Tensor = field(repr=False)


class CEMPlanner:
    """CEM on a world model exposing `rollout(z_t, s_t, actions (B, H, 7)) -> (B, H, N, D)`.
    (an ensemble also `member_rollouts`, (M, B, H, N, D)). `member_latents` is the one place that calls the
    world model, `energies` the one place that scores candidates (a subclass may change how).

    `plan` is deterministic given `generator`. With `warm_start`, the next call starts its mean from
    this call's plan shifted by one step (receding horizon); `reset()` forgets it."""

    def __init__(self, cfg: PlanConfig, world_model, device: torch.device | str = "cpu"):
        if cfg.state_weight > 0 and getattr(world_model, "state_probe", None) is None:
            raise ValueError("plan.state_weight > 0 needs a world model with a state probe "
                             "(trained with world_model.state_probe: true); set plan.state_weight=0")
        if cfg.disagreement > 0 and len(getattr(world_model, "members", ())) < 2:
            raise ValueError("plan.disagreement > 0 needs an ensemble of world models (djepa eval imitate "
                             "--ensemble RUN); set plan.disagreement=0")
        self.cfg = cfg
        self.world_model = world_model
        self.device = torch.device(device)
        self.bf16 = cfg.bf16 and bf16_pays(self.device)   # plan.bf16 where it pays, else float32 (`bf16_pays`)
        self._previous: torch.Tensor | None = None
        std = torch.tensor(cfg.init_std, dtype=torch.float32)
        if cfg.freeze_rotation:
            std[3:6] = 0.0
        self._init_std = std

    def reset(self) -> None:
        self._previous = None

    @property
    def distance(self) -> str:
        """The latent distance of the energy (the closed loop's goal test uses the same)."""
        return self.cfg.distance

    @property
    def view_weights(self) -> tuple[float, ...] | None:
        """The energy's weight per view (`plan.view_weights`; the goal test uses the same)."""
        return self.cfg.view_weights

    def act(self, z_t: torch.Tensor, s_t: torch.Tensor, goal: torch.Tensor,
            generator: torch.Generator | None = None, rgb=None) -> PlanResult:
        """The closed loop's actor interface (`demojepa.imitate`): `plan` (the frame `rgb` is not used)."""
        return self.plan(z_t, s_t, goal, generator)

    def initial_mean(self) -> torch.Tensor:
        H = self.cfg.horizon
        if self.cfg.warm_start and self._previous is not None:
            return torch.cat([self._previous[1:], torch.zeros(1, 7)])
        return torch.zeros(H, 7)

    def sample(self, M: torch.Tensor, S: torch.Tensor, n: int, generator: torch.Generator | None) -> torch.Tensor:
        """n sequences (n, H, 7) from N(M, diag(S^2)), projected into the bounds (with `gripper:
        absolute`, column 6 is the closing target, clipped to [0, 1])."""
        out = project(M + S * torch.randn(n, *M.shape, generator=generator), self.cfg)
        if self.cfg.gripper == "absolute":
            out[..., 6] = out[..., 6].clamp(0.0, 1.0)
        return out

    def to_actions(self, params: torch.Tensor, s_t: torch.Tensor) -> torch.Tensor:
        """CEM's search variables (..., H, 7) -> the world model's actions: with `gripper: absolute`
        the closing targets g_h become deltas from the measured fraction s_t[6] (then from g_{h-1});
        otherwise unchanged."""
        if self.cfg.gripper != "absolute":
            return params
        g = params[..., 6].clamp(0.0, 1.0)
        prev = torch.cat([s_t[6].reshape(1).to(g).expand(*g.shape[:-1], 1), g[..., :-1]], dim=-1)
        actions = params.clone()
        actions[..., 6] = (g - prev).clamp(*self.cfg.gripper_range)
        return actions

    def random(self, generator: torch.Generator | None = None) -> PlanResult:
        """One sequence from the initial distribution, no world model: the random-action floor (deltas
        with std init_std, whatever the gripper mode)."""
        S = self._init_std.expand(self.cfg.horizon, 7)
        return PlanResult(project(S * torch.randn(1, *S.shape, generator=generator), self.cfg)[0], [], float("nan"), S)

    @torch.inference_mode()
    def energies(self, z_t: torch.Tensor, s_t: torch.Tensor, goal: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Energy of each action sequence (B, H, 7) -> (B,): one batched rollout, final frame only
        (plus the proprioceptive term when `state_weight` > 0)."""
        actions = actions.to(self.device)
        members = self.member_latents(z_t, s_t, actions)
        e = energy(members.mean(0), goal, self.cfg.distance, self.cfg.view_weights)
        if self.cfg.disagreement > 0:
            e = e + self.cfg.disagreement * disagreement(members, self.cfg.distance, self.cfg.view_weights)
        if self.cfg.state_weight > 0:
            s_t = torch.as_tensor(s_t, dtype=torch.float32, device=self.device).reshape(1, 7)
            s_final = integrate_states(s_t.expand(len(actions), 7), actions)[:, -1]
            e = e + self.cfg.state_weight * self.world_model.state_distance(
                s_final, self.world_model.probe_state(goal.to(self.device)))
        return e.float().cpu()

    def member_latents(self, z_t: torch.Tensor, s_t: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """F_wm's latents (M, B, N, D) of the frame after each whole action sequence (B, H, 7), per member of an
        ensemble (M = 1 for one world model): one batched rollout each (under bfloat16 autocast with
        `plan.bf16` where it pays, `bf16_pays`; returned in float32)."""
        wm = self.world_model
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            if hasattr(wm, "member_rollouts"):
                return wm.member_rollouts(z_t, s_t, actions)[:, :, -1].float()
            return wm.rollout(z_t, s_t, actions)[None, :, -1].float()

    def final_latents(self, z_t: torch.Tensor, s_t: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """F_wm's latents (B, N, D) after each action sequence: the members' mean (`member_latents`)."""
        return self.member_latents(z_t, s_t, actions).mean(0)

    @torch.inference_mode()
    def predict_members(self, z_t: torch.Tensor, s_t: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Each member's latents (M, N, D) of the next frame after one world-model action (7,) from (z_t, s_t):
        the closed loop compares their mean with the frame the arm then shows (on-policy model error) and
        logs their spread (`disagreement`)."""
        s_t = torch.as_tensor(s_t, dtype=torch.float32).to(self.device)
        a = torch.as_tensor(action, dtype=torch.float32).reshape(1, 1, 7).to(self.device)
        return self.member_latents(z_t.to(self.device), s_t, a)[:, 0].cpu()

    def predict(self, z_t: torch.Tensor, s_t: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The members' mean (N, D) of `predict_members`: F_wm's next frame."""
        return self.predict_members(z_t, s_t, action).mean(0)

    @torch.inference_mode()
    def plan(self, z_t: torch.Tensor, s_t: torch.Tensor, goal: torch.Tensor,
             generator: torch.Generator | None = None) -> PlanResult:
        """z_t, goal: (N, D) latents; s_t: (7,) state. Returns the planned sequence (H, 7)."""
        cfg = self.cfg
        z_t, goal = z_t.to(self.device), goal.to(self.device)
        s_t = torch.as_tensor(s_t, dtype=torch.float32).to(self.device)
        M0, S0 = self.initial_mean(), self._init_std.expand(cfg.horizon, 7).clone()
        if cfg.gripper == "absolute":   # the targets start at "keep", the measured fraction (warm start or not)
            M0[:, 6], S0[:, 6] = float(s_t[6]), cfg.gripper_std
        if cfg.gripper in ("search", "absolute"):
            result = self._cem(z_t, s_t, goal, M0, S0, generator)
        else:
            toggle = cfg.gripper_toggle if float(s_t[6]) < SHUT else -cfg.gripper_toggle
            results = []
            for first in (0.0, toggle):                    # keep, toggle
                fixed = torch.zeros(cfg.horizon)
                fixed[0] = first
                results.append(self._cem(z_t, s_t, goal, M0, S0, generator, fixed_gripper=fixed))
            result = min(results, key=lambda r: r.energy)
        self._previous = result.actions
        return result

    def _cem(self, z_t, s_t, goal, M, S, generator, fixed_gripper: torch.Tensor | None = None) -> PlanResult:
        """L iterations of CEM from N(M, diag(S^2)); with `fixed_gripper` (H,) dgripper is held there."""
        cfg = self.cfg
        if fixed_gripper is not None:
            M, S = M.clone(), S.clone()
            M[:, 6], S[:, 6] = fixed_gripper, 0.0
        floor = torch.full_like(S, cfg.min_std) * (S > 0)
        history = []
        for _ in range(cfg.iterations):
            candidates = self.sample(M, S, cfg.samples, generator)
            e = self.energies(z_t, s_t, goal, self.to_actions(candidates, s_t))
            elite_idx = torch.topk(e, cfg.elites, largest=False).indices
            elites = candidates[elite_idx]
            M = cfg.momentum * M + (1 - cfg.momentum) * elites.mean(dim=0)
            S = cfg.momentum * S + (1 - cfg.momentum) * elites.std(dim=0, unbiased=False)
            S = torch.maximum(S, floor)
            if fixed_gripper is not None:
                M[:, 6], S[:, 6] = fixed_gripper, 0.0
            history.append(float(e[elite_idx].mean()))
        M = self.to_actions(project(M, cfg), s_t)
        final = float(self.energies(z_t, s_t, goal, M[None])[0])
        return PlanResult(M, history, final, S)
