"""Typed training configs: YAML under `configs/model/`, validated on load.

A config file is one `DemoJepaConfig`; every section is a strict model, so an unknown field or a
value of the wrong type is an error that names the field (`encoder.depth: ...`). Presets:

- `tiny`  — CPU, a few minutes; used by the tests and the quick start. `base` — one GPU. `paper` — the paper's
  tables (crop 256, patch 16, tubelet 2, 8 context frames at 5 fps, predictor depth 24 / width 1024 / 16 heads).

`load_config("tiny")` reads a preset, `load_config("my.yaml")` a file; both take dotted overrides.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import ConfigDict, model_validator

from pipelines.config import Config, ConfigError, load_config as _load

__all__ = ["ConfigError", "DemoJepaConfig", "load_config", "with_new_defaults"]

PRESET_DIR = Path(__file__).resolve().parents[1] / "configs" / "model"
PRESETS = ("tiny", "base", "paper")


def _check_view_weights(w: tuple[float, ...] | None) -> None:
    if w is not None and (min(w) < 0 or sum(w) <= 0):
        raise ValueError(f"view_weights must be >= 0 with a positive sum, got {list(w)}")


class _Strict(Config):
    """Training configs are strict (no "32" for 32: a YAML typo is an error) and frozen."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class EncoderConfig(_Strict):
    """ViT video encoder `E` (V-JEPA 2 layout, 3-D RoPE). A frame: `views` `img_size`-px squares stacked
    top to bottom, each encoded alone; its latent tokens hold the views' patch tokens side by side."""
    img_size: int = 128
    views: int = 1
    patch_size: int = 16
    tubelet: int = 2
    embed_dim: int = 96
    depth: int = 4
    heads: int = 4
    mlp_ratio: float = 4.0

    @model_validator(mode="after")
    def _check(self):
        if self.img_size % self.patch_size or self.embed_dim % self.heads:
            raise ValueError(f"img_size ({self.img_size}) must be a multiple of patch_size ({self.patch_size}), "
                             f"embed_dim ({self.embed_dim}) of heads ({self.heads})")
        if (self.embed_dim // self.heads) < 6 or self.views < 1:
            raise ValueError("need embed_dim / heads >= 6 (3-D RoPE: two channels per axis) and views >= 1")
        return self

    @property
    def grid(self) -> int:          # patches per side of a view; a frame has grid ** 2 tokens
        return self.img_size // self.patch_size

    @property
    def latent_dim(self) -> int:    # channels of a frame's latent token: embed_dim per view
        return self.embed_dim * self.views


class OptimConfig(_Strict):
    """AdamW with linear warm-up then cosine decay to `min_lr`; lengths in `unit` (steps or epochs)."""

    batch_size: int = 8
    lr: float = 1e-3
    min_lr: float = 1e-5
    weight_decay: float = 0.04
    betas: tuple[float, float] = (0.9, 0.999)
    grad_clip: float = 1.0
    unit: Literal["steps", "epochs"] = "steps"
    total: float = 300
    warmup: float = 20

    @model_validator(mode="after")
    def _check(self):
        if self.batch_size < 1 or self.lr <= 0 or self.min_lr < 0:
            raise ValueError("need batch_size >= 1, lr > 0 and min_lr >= 0")
        if self.total <= 0 or not 0 <= self.warmup < self.total:
            raise ValueError(f"need total > 0 and 0 <= warmup < total, got total={self.total}, warmup={self.warmup}")
        return self


class PretrainConfig(_Strict):
    """V-JEPA self-supervised pretraining of `E`: masked spatio-temporal blocks, EMA target, L1."""

    frames: int = 4                 # frames per clip (a multiple of encoder.tubelet)
    image_prob: float = 0.25        # fraction of clips that are one frame repeated (as the world model sees)
    predictor_dim: int = 64
    predictor_depth: int = 2
    predictor_heads: int = 4
    mask_blocks: int = 4            # spatial blocks masked through all time steps (tube masking)
    mask_scale: tuple[float, float] = (0.1, 0.2)   # each block's area as a fraction of the frame
    mask_aspect: tuple[float, float] = (0.75, 1.5)
    ema: tuple[float, float] = (0.996, 1.0)        # EMA momentum, linearly from first to second
    optim: OptimConfig = OptimConfig()

    @model_validator(mode="after")
    def _check(self):
        if not 0 <= self.image_prob <= 1 or self.predictor_dim % self.predictor_heads:
            raise ValueError("image_prob must be in [0, 1] and predictor_dim divisible by predictor_heads")
        if not 0 < self.mask_scale[0] <= self.mask_scale[1] < 1:
            raise ValueError("mask_scale must satisfy 0 < lo <= hi < 1")
        return self


class WorldModelConfig(_Strict):
    """Action-conditioned predictor `F_wm` (V-JEPA 2-AC): frames of `[action, state, patches]` tokens."""

    dim: int = 128
    depth: int = 4
    heads: int = 4
    mlp_ratio: float = 4.0
    frame_causal: bool = True
    residual: bool = True           # predict z_{t+1} - z_t (starts at copy-last); paper preset: false
    residual_init_std: float = 0.0  # under residual: the output projection's initial std (0: exactly copy-last)
    state_probe: bool = False       # a head reading tool xyz + gripper off a frame's latents (plan.state_weight)
    action_dim: int = 7
    state_dim: int = 7

    @model_validator(mode="after")
    def _check(self):
        if not self.frame_causal:
            raise ValueError("frame_causal must be true: the planner rolls the model out frame by frame")
        if self.dim % self.heads or (self.dim // self.heads) < 6 or self.residual_init_std < 0:
            raise ValueError("world_model.dim must be divisible by heads with dim / heads >= 6, residual_init_std >= 0")
        return self


class Stage0Config(_Strict):
    """Stage-0 training of `F_wm` on windows of `frames` consecutive recorded frames."""

    frames: int = 4                 # context frames per window (the paper: 8 at 5 fps)
    rollout_steps: int = 2          # steps of the rollout loss (1 = teacher forcing only)
    rollout_weight: float = 1.0
    loss: Literal["l1", "smooth_l1"] = "l1"   # V-JEPA 2-AC: l1
    smooth_l1_beta: float = 0.05
    probe_weight: float = 1.0       # weight of the state probe's loss (world_model.state_probe)
    clip_probe_apart: bool = False  # clip the probe's gradient apart from F_wm's (global clip: probe ~30x F_wm's)
    cache_latents: bool = True      # encode the store once (frozen E, no augmentation); off for big stores
    view_weights: tuple[float, ...] | None = None   # per view of stacked views in the latent losses (None: equal)
    optim: OptimConfig = OptimConfig()

    @model_validator(mode="after")
    def _check(self):
        if self.frames < 2 or self.probe_weight < 0:
            raise ValueError("need frames >= 2 (a window predicts frames 1.. from 0..) and probe_weight >= 0")
        if not 1 <= self.rollout_steps < self.frames:
            raise ValueError(f"rollout_steps must be in [1, frames - 1], got {self.rollout_steps}")
        _check_view_weights(self.view_weights)
        return self


class DreamerConfig(_Strict):
    """Dreamer Predictor `P_theta` (paper Method, Table "latent goal predictor"): two multi-head
    cross-attentions on the frozen encoder's patch latents, a Conv3D fusion (or mean pooling, the
    "w/o Conv3D" ablation) and `depth` self-attention blocks decoding the latent goal."""

    dim: int = 128                  # width of the attentions and of the decoder T
    heads: int = 4
    depth: int = 4                  # self-attention blocks of T (paper: 4)
    mlp_ratio: float = 4.0          # paper: 4.0
    up_dim: int = 64                # Conv3D fusion channels (paper: 64)
    init_std: float = 0.02          # paper: 0.02
    fusion: Literal["conv3d", "meanpool"] = "conv3d"

    @model_validator(mode="after")
    def _check(self):
        if self.dim % self.heads or (self.dim // self.heads) < 6:
            raise ValueError("dreamer.dim must be divisible by heads with dim / heads >= 6")
        return self


class Stage1Config(_Strict):
    """Stage-1 training of `P_theta` on pairs: goal offset `n` frames, temporal perturbation radius `r`,
    goal loss `loss`: "l2" (mean squared error, the paper) or "l1" (mean absolute error, the distance
    the planner's energy and goal test use with `plan.distance: l1`)."""

    n: int = 2
    r: int = 1
    loss: Literal["l2", "l1"] = "l2"
    optim: OptimConfig = OptimConfig()

    @model_validator(mode="after")
    def _check(self):
        if self.n < 1 or self.r < 0:
            raise ValueError(f"need n >= 1 and r >= 0, got n={self.n}, r={self.r}")
        return self


class Stage2Config(_Strict):
    """Stage-2 action co-training: `P_theta` frozen, `F_wm` fine-tuned toward its goals
    (`L_plan`), plus `stage0_weight` x the stage-0 loss on the same target windows."""

    stage0_weight: float = 0.5
    optim: OptimConfig = OptimConfig(lr=3e-4, total=200, warmup=10)

    @model_validator(mode="after")
    def _check(self):
        if self.stage0_weight < 0:
            raise ValueError("stage0_weight must be >= 0")
        return self


class PlanConfig(_Strict):
    """CEM over action sequences `a_{t:t+H-1}` (Algorithm 1). Actions are the 7-D V-JEPA 2-AC deltas of
    one recorded frame (m, rad, gripper fraction). Every iteration samples `samples` sequences from
    N(M, diag(S^2)), projects them into the bounds, rolls all of them out in one batched world-model
    call, keeps the `elites` of lowest energy `distance(z_{t+H}, goal)` and moves M, S toward the
    elites' mean and std with momentum `momentum` (M <- beta M + (1 - beta) M_elite)."""

    horizon: int = 2                # H, recorded frames planned ahead (= stage1.n: the goal is n frames ahead)
    samples: int = 64               # N
    elites: int = 8                 # K
    iterations: int = 3             # L
    momentum: float = 0.1           # beta
    distance: Literal["l1", "l2"] = "l1"   # d(z_pred, goal): mean |.| (paper, V-JEPA 2-AC) or mean (.)^2
    init_std: tuple[float, float, float, float, float, float, float] = (0.02, 0.02, 0.02, 0.05, 0.05, 0.05, 0.3)
    min_std: float = 1e-4           # floor on S so that the search never collapses to a point
    max_translation: float = 0.05   # m per frame, bound on |dxyz| (99 % of recorded Panda steps: 0.053)
    max_rotation: float = 0.2       # rad per frame, bound on each |drpy| component
    gripper_range: tuple[float, float] = (-1.0, 1.0)   # bounds on dgripper
    freeze_rotation: bool = True    # plan translation and gripper only (V-JEPA 2-AC)
    warm_start: bool = False        # start M from the previous plan shifted by one step (MPC), not from 0
    state_weight: float = 0.0       # + w x state_distance(s_{t+H}, probe(goal)): the proprioceptive term (0: the paper)
    view_weights: tuple[float, ...] | None = None   # per view of stacked views (encoder.views), in the energy and goal test (None: equal)
    # the gripper (cem.py): "search": dgripper sampled with the rest; "branches": keep / toggle at the first
    # step (+-gripper_toggle), lower energy wins; "absolute": a closing target in [0, 1] (the paper's code)
    gripper: Literal["search", "branches", "absolute"] = "search"
    gripper_toggle: float = 0.5     # |dgripper| of the toggling branch (recorded closes: 0.5-0.8 in one frame)
    gripper_std: float = 1.0        # "absolute": initial std of the closing target
    bf16: bool = False              # rollouts under bfloat16 autocast (CPU; pays where matmuls have bf16: README, CEM latency)
    disagreement: float = 0.0       # + lambda x the ensemble members' spread (--ensemble): the pessimism of cem.py (0: none)

    @model_validator(mode="after")
    def _check(self):
        if min(self.horizon, self.samples, self.elites, self.iterations) < 1:
            raise ValueError("horizon, samples, elites and iterations must be >= 1")
        if self.elites > self.samples:
            raise ValueError(f"elites ({self.elites}) must be <= samples ({self.samples})")
        if not 0 <= self.momentum < 1:
            raise ValueError("momentum must be in [0, 1)")
        if min(self.init_std) < 0 or self.min_std < 0 or self.max_translation <= 0 or self.max_rotation < 0:
            raise ValueError("init_std, min_std, max_rotation must be >= 0 and max_translation > 0")
        if not self.gripper_range[0] <= 0 <= self.gripper_range[1]:
            raise ValueError("gripper_range must contain 0")
        if min(self.state_weight, self.disagreement) < 0 or self.gripper_std <= 0:
            raise ValueError("state_weight and disagreement must be >= 0 and gripper_std > 0")
        _check_view_weights(self.view_weights)
        if self.gripper == "branches" and not 0 < self.gripper_toggle <= self.gripper_range[1]:
            raise ValueError(f"gripper_toggle must be in (0, gripper_range[1] = {self.gripper_range[1]}]")
        return self


class ImitateConfig(_Strict):
    """The closed loop of Algorithm 3: plan toward the goal of the source pair (o^s_i, o^s_{i+Delta}) (Delta: the
    predictor's `stage1.n`; with `lookahead` L, of source index min(i + L, N - 1 - Delta)), execute the first action for
    one recorded-frame period, and pass every goal up to the planned one with d(z^t_next, goal) < epsilon (advance i)."""

    epsilon: float = 0.06           # on the planner's distance `plan.distance` (README: calibration)
    epsilon_scale: float = 0.0      # > 0: epsilon = this x the source demo's median latent motion per frame
    patience: int = 0               # advance anyway after this many steps on one goal (0 = never: the paper)
    lookahead: int = 0              # plan to the goal L source frames past i, pass any goal up to it within epsilon (0: the paper)
    max_steps_factor: float = 2.0   # step limit = factor x source demo length
    max_steps: int = 0              # absolute step limit (0 = use the factor)
    grip_threshold: float = 0.3     # a planned dgripper above +t closes the gripper, below -t opens it
    lead: int = 1                   # control ticks the IK target runs ahead of the servos (their lag)
    hold_last: bool = False         # at the demo's end plan to the last goal until success / the step limit (paper's code)
    command: Literal["commanded", "measured", "measured_lead"] = "measured"   # see demojepa/target_arm.py
    max_lead: float = 0.03          # m, "commanded" / "measured_lead": the largest lead over the measured position

    @model_validator(mode="after")
    def _check(self):
        if (min(self.epsilon, self.max_steps_factor, self.max_lead) <= 0 or not 0 < self.grip_threshold < 1
                or min(self.patience, self.max_steps, self.lookahead, self.epsilon_scale) < 0):
            raise ValueError("need epsilon, max_steps_factor, max_lead > 0; patience, max_steps, lookahead, epsilon_scale >= 0; grip_threshold in (0, 1)")
        return self


class PolicyConfig(_Strict):
    """An action policy baseline (issue 19): a Diffusion Policy head (Chi et al.) over the frozen
    encoder's patch latents of the last `obs_frames` frames and the arm's state, predicting a chunk
    of `horizon` actions (the 7-D deltas of one recorded frame each) of which the first `execute` are
    run before it predicts again (receding horizon). The head is diffusion_policy's transformer
    variant, as the paper's Demo-DP table: the condition tokens (latents, state; with `goal` the
    Dreamer Predictor's latent goal too) pass `cond_depth` self-attention layers once per chunk, the
    noisy action tokens `depth` causal decoder layers cross-attending to them and to the diffusion
    step's token. Training: DDPM with `diffusion_steps` steps, `beta_schedule`, `prediction`
    (epsilon: the noise); inference: DDIM with `inference_steps` steps (diffusers' schedulers); the
    saved weights are the exponential moving average of training's (`ema_decay`)."""

    dim: int = 128
    depth: int = 4                  # decoder layers over the action tokens (paper: 12)
    cond_depth: int = 2             # self-attention layers over the condition tokens (paper: 8)
    heads: int = 4                  # paper: 4
    dropout_attn: float = 0.1       # paper: 0.3
    horizon: int = 8                # actions predicted per chunk (paper: 1)
    execute: int = 4                # actions run per chunk before predicting again
    obs_frames: int = 2             # frames of history conditioned on
    # what the policy sees each frame through: "latents" = the frozen encoder's patch latents (the paper's
    # DP head); "pixels" = its own CNN trained end to end on the RGB frames (diffusion_policy's way), with random shifts of up to `shift` px
    vision: Literal["latents", "pixels"] = "latents"
    shift: int = 4
    diffusion_steps: int = 100      # paper: 100
    inference_steps: int = 10       # DDIM steps at inference
    beta_schedule: Literal["squaredcos_cap_v2", "linear"] = "squaredcos_cap_v2"   # paper: squaredcos_cap_v2
    prediction: Literal["epsilon", "sample"] = "epsilon"                         # paper: epsilon
    goal: bool = False              # Demo-DP: also conditioned on the Dreamer Predictor's goal
    # extra condition tokens from an adapter trained with the policy (XSkill's skill vector, VPP's
    # Video Former tokens): `extra_tokens` tokens of `extra_dim` features; set by those trainers
    extra_tokens: int = 0
    extra_dim: int = 0
    ema_decay: float = 0.999        # the saved policy is this exponential moving average (diffusion_policy's; 0: off)
    optim: OptimConfig = OptimConfig(batch_size=64, lr=3e-4, weight_decay=1e-3, total=2000, warmup=100)

    @model_validator(mode="after")
    def _check(self):
        if self.dim % self.heads:
            raise ValueError("policy.dim must be divisible by policy.heads")
        if min(self.depth, self.horizon, self.execute, self.obs_frames, self.inference_steps) < 1 or self.cond_depth < 0:
            raise ValueError("policy.depth, horizon, execute, obs_frames, inference_steps must be >= 1, cond_depth >= 0")
        if self.execute > self.horizon:
            raise ValueError(f"policy.execute ({self.execute}) must be <= policy.horizon ({self.horizon})")
        if not 1 <= self.inference_steps <= self.diffusion_steps:
            raise ValueError("policy.inference_steps must be in [1, diffusion_steps]")
        if (self.extra_tokens > 0) != (self.extra_dim > 0) or min(self.extra_tokens, self.extra_dim) < 0:
            raise ValueError("policy.extra_tokens and policy.extra_dim must both be 0 or both >= 1")
        if not 0 <= self.dropout_attn < 1 or not 0 <= self.ema_decay < 1:
            raise ValueError("policy.dropout_attn and policy.ema_decay must be in [0, 1)")
        return self


class XSkillConfig(_Strict):
    """XSkill on the encoder's latents (issue 19; the model in `demojepa.xskill`): clips of `window`
    frames (first and last, `pool`^2 tokens each) -> unit `skill_dim` skills, `prototypes`; Sinkhorn
    swapped prediction + time-contrastive (`tcn_*`) losses; the policy of `policy` conditioned on the
    skill an aligner (`align_depth`) infers from a `snapshot` of the demo's skills."""

    pool: int = 2                   # XSkill: one CNN vector per frame; 2x2 tokens here
    window: int = 9
    dim: int = 128
    depth: int = 2                  # XSkill: 8
    heads: int = 4
    skill_dim: int = 64             # XSkill: 256
    prototypes: int = 32            # XSkill: 128
    sinkhorn_eps: float = 0.03
    sinkhorn_iters: int = 3
    temperature: float = 0.1
    swap_weight: float = 0.5
    tcn_weight: float = 1.0
    tcn_positive: int = 4
    tcn_negative: int = 12
    tcn_negatives: int = 16
    noise: float = 0.1
    snapshot: int = 32              # XSkill: 100
    align_depth: int = 2            # XSkill: 16
    align_weight: float = 1.0
    optim: OptimConfig = OptimConfig(batch_size=64, lr=3e-4, weight_decay=1e-4, total=1500, warmup=50)

    @model_validator(mode="after")
    def _check(self):
        if self.dim % self.heads:
            raise ValueError("xskill.dim must be divisible by xskill.heads")
        if min(self.pool, self.depth, self.skill_dim, self.snapshot, self.align_depth, self.sinkhorn_iters) < 1:
            raise ValueError("xskill.pool, depth, skill_dim, snapshot, align_depth, sinkhorn_iters must be >= 1")
        if self.window < 2 or self.prototypes < 2 or self.tcn_negatives < 1 or not 0 < self.tcn_positive < self.tcn_negative:
            raise ValueError("need xskill.window, prototypes >= 2, tcn_negatives >= 1, 0 < tcn_positive < tcn_negative")
        return self


class VPPConfig(_Strict):
    """VPP scaled down and trained here (issue 19; `demojepa.vpp`): a latent video diffusion model of
    `future` frames `stride` apart (`pool`^2 tokens each) from the current frame and a task token; its
    `feature_blocks` hidden states through a Video Former (`former_*`) condition the policy."""

    pool: int = 4
    future: int = 3
    stride: int = 2
    dim: int = 128
    depth: int = 4
    heads: int = 4
    diffusion_steps: int = 100
    prediction: Literal["v_prediction", "epsilon"] = "v_prediction"   # SVD's v; epsilon: the ablation row
    feature_blocks: tuple[int, ...] = (1, 2)
    former_queries: int = 8
    former_depth: int = 2
    optim: OptimConfig = OptimConfig(batch_size=64, lr=3e-4, weight_decay=1e-3, total=1500, warmup=50)

    @model_validator(mode="after")
    def _check(self):
        if self.dim % self.heads or min(self.pool, self.future, self.stride, self.depth, self.former_queries,
                                        self.former_depth) < 1:
            raise ValueError("need vpp.dim divisible by vpp.heads, pool, future, stride, depth, former_* >= 1")
        if not self.feature_blocks or any(not 0 <= b < self.depth for b in self.feature_blocks):
            raise ValueError(f"vpp.feature_blocks must name blocks in [0, {self.depth - 1}]")
        return self


# The paper's simulation split (Table "main results"): grounding = both stages, bridging = stage I only,
# zero-shot = neither (also every task not named here: lift, stack, door).
PAPER_GROUNDING = ("basketball_in_hoop", "change_channel", "close_box")
PAPER_BRIDGING = ("push_button", "pick_and_lift", "slide_block_to_target", "pick_up_cup")


class SplitConfig(_Strict):
    """Which tasks each stage trains on; the evaluation suites follow (DESIGN.md): behaviour
    grounding = in both, cross-embodiment bridging = stage I only, zero-shot = neither. The default is
    the paper's split; an empty list means every task (the `tiny` preset)."""

    stage1_tasks: tuple[str, ...] = PAPER_GROUNDING + PAPER_BRIDGING
    stage2_tasks: tuple[str, ...] = PAPER_GROUNDING

    @model_validator(mode="after")
    def _check(self):
        from pipelines.tasks import all_tasks

        known = set(all_tasks())
        unknown = sorted(set(self.stage1_tasks + self.stage2_tasks) - known)
        if unknown:
            raise ValueError(f"unknown task(s) {unknown}; tasks: {', '.join(sorted(known))}")
        return self

    def suite(self, task: str) -> str:
        in1 = not self.stage1_tasks or task in self.stage1_tasks
        in2 = not self.stage2_tasks or task in self.stage2_tasks
        return "grounding" if in1 and in2 else "bridging" if in1 else "zero_shot" if not in2 else "stage2_only"


class DataConfig(_Strict):
    """Which frames to read and how to split: validation episodes are whole, held-out scenes."""

    key: str = "rgb"
    val_fraction: float = 0.15
    workers: int = 0
    in_memory: bool = True          # load the store's frames into RAM once (small stores)
    split_seed: int | None = None   # draws the held-out demos (None: run.seed): another run.seed, same scenes

    @model_validator(mode="after")
    def _check(self):
        if not 0 <= self.val_fraction < 1:
            raise ValueError("val_fraction must be in [0, 1)")
        return self


class RunConfig(_Strict):
    seed: int = 0
    log_every: int = 10
    ckpt_every: int = 100
    keep_checkpoints: int = 2
    bf16: bool = True               # autocast on CUDA only; CPU runs in fp32


class DemoJepaConfig(_Strict):
    name: str = "custom"
    encoder: EncoderConfig = EncoderConfig()
    pretrain: PretrainConfig = PretrainConfig()
    world_model: WorldModelConfig = WorldModelConfig()
    stage0: Stage0Config = Stage0Config()
    dreamer: DreamerConfig = DreamerConfig()
    stage1: Stage1Config = Stage1Config()
    stage2: Stage2Config = Stage2Config()
    split: SplitConfig = SplitConfig()
    plan: PlanConfig = PlanConfig()
    imitate: ImitateConfig = ImitateConfig()
    policy: PolicyConfig = PolicyConfig()
    xskill: XSkillConfig = XSkillConfig()
    vpp: VPPConfig = VPPConfig()
    data: DataConfig = DataConfig()
    run: RunConfig = RunConfig()

    @model_validator(mode="after")
    def _check(self):
        if self.pretrain.frames % self.encoder.tubelet:
            raise ValueError(f"pretrain.frames ({self.pretrain.frames}) must be a multiple of encoder.tubelet")
        return self


def with_new_defaults(recorded: dict) -> dict:
    """A recorded config (a run's metadata, an evaluation's run.json: sections keyed as in
    `DemoJepaConfig.to_dict()`, other keys kept) with the fields added since it was written filled in
    at their defaults (a new field's default is the behaviour before it existed), so that a run made
    by an older version still matches; a field it recorded is kept as recorded."""
    def fill(rec, default):
        if not isinstance(rec, dict) or not isinstance(default, dict):
            return rec
        return {**{k: v for k, v in default.items() if k not in rec},
                **{k: fill(v, default.get(k)) for k, v in rec.items()}}

    return fill(recorded, DemoJepaConfig().to_dict())


def load_config(name_or_path: str | Path, overrides: dict[str, Any] | None = None) -> DemoJepaConfig:
    """A preset name (`tiny`, `base`, `paper`) or a YAML path, plus dotted overrides."""
    return _load(DemoJepaConfig, name_or_path, overrides, {p: PRESET_DIR / f"{p}.yaml" for p in PRESETS})
