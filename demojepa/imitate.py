"""One-shot imitation in closed loop: Algorithm 3 (inference with adaptive goal updating).

A source-arm video `tau^s = (o^s_0 .. o^s_{N-1})` of a scene and the target arm at home in the same
scene. With `i = 0` and `z^t = LN(E(o^t))`:

    while i + Delta <= N - 1 and steps < limit:
        goal = goal source at (i, z^t)   -- recomputed only when i advanced (else the predictor is bypassed)
        a* = actor(z^t, s^t, goal)       -- CEM(F_wm, z^t, s^t, goal): `cem.CEMPlanner`, or a policy
        execute a*_0 for one recorded-frame period, observe o^t_next, s^t_next
        D = d(z^t_next, goal);  advance i when D < epsilon
        stop early when the task's own success check holds
    (with `hold_last`, at the demo's end the loop keeps planning to the last goal until the task
    succeeds or the step limit: the paper's deploy code; with `lookahead` L > 0 the goal planned toward
    is the one at source index q = min(i + L, N - 1 - Delta), and i passes every goal j in [i, q] that
    z^t_next is within epsilon of: i = 1 + the furthest such j -- the goal stays L frames ahead of the
    arm's progress instead of one; measured at L 2 and 4, no gain over the paper's loop: README
    "Ablation: lookahead")

Methods (the registry `METHODS`; `register_method` adds one) pair a goal source with an actor.
Goal sources: `demojepa` = the Dreamer Predictor `P(z^t, z^s_i, z^s_{i+Delta})`;
`demojepa-meanpool` = the same with a mean-pool-fusion predictor; `naive` = `z^s_{i+Delta}` (plan
straight to the source arm's latent); `oracle` = the paired *target* recording's latent of the
frame matched to source frame `i + Delta` (privileged: for reference only); `random` = no goal,
actions drawn from the planner's initial distribution (a floor); `replay` = no goal, the paired
target recording's own actions (privileged: the executor's ceiling). Actors: the CEM planner on the
world model (every method above but `random`), or an action policy (`demojepa.policy.PolicyActor`:
`dp`, a Diffusion Policy with no goal; `demo-dp`, one conditioned on the Dreamer Predictor's
goal, which advances as the planner's does; `xskill`, one conditioned on the skill its aligner
infers from the source video's skill snapshot; `vpp`, one conditioned on a video model's predictive
features under the task's token). The loop does not care which: an actor maps `(z^t, s^t, goal)`
to the next action.

The target arm that executes the actions is `demojepa.target_arm.TargetArm`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from demojepa.config import ImitateConfig
from demojepa.cem import CEMPlanner, PlanResult
from demojepa.world_model import disagreement, energy


class ImitationError(ValueError):
    """The inputs cannot make a rollout (wrong task, step limit, missing model); says which."""


# ---------------------------------------------------------------------- goal sources
class GoalSource:
    """`goal(i, z_t)`: the latent goal (N, D) for source index i and the current target latents
    (None: the method has no goal, and its goal index never advances)."""

    def goal(self, i: int, z_t: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError


class DreamerGoals(GoalSource):
    """`P_theta(z^t, z^s_i, z^s_{i+Delta})`."""

    def __init__(self, predictor, z_s: torch.Tensor, delta: int):
        self.predictor, self.z_s, self.delta = predictor, z_s, delta

    @torch.inference_mode()
    def goal(self, i, z_t):
        return self.predictor(z_t[None], self.z_s[i][None], self.z_s[i + self.delta][None])[0]


class NaiveGoals(GoalSource):
    """`z^s_{i+Delta}`: the source arm's own future latent (the paper's naive reference)."""

    def __init__(self, z_s: torch.Tensor, delta: int):
        self.z_s, self.delta = z_s, delta

    def goal(self, i, z_t):
        return self.z_s[i + self.delta]


def matched_target_frame(frame_map: np.ndarray, source_index: int) -> int:
    """The paired target recording's frame matched to source frame `source_index`: the first target
    frame whose source frame (`frame_map`: target frame -> source frame, monotone) is at or past it."""
    j = int(np.searchsorted(np.asarray(frame_map), source_index, side="left"))
    return min(j, len(frame_map) - 1)


class OracleGoals(GoalSource):
    """The paired target recording's latent at the frame matched to source frame `i + Delta`
    (`matched_target_frame`)."""

    def __init__(self, z_target: torch.Tensor, frame_map: np.ndarray, delta: int):
        self.z_target, self.frame_map, self.delta = z_target, np.asarray(frame_map), delta

    def target_index(self, source_index: int) -> int:
        return matched_target_frame(self.frame_map, source_index)   # frame_map has one entry per target frame

    def goal(self, i, z_t):
        return self.z_target[self.target_index(i + self.delta)]


class RandomGoals(GoalSource):
    """The random-action floor's goal: the current latent (its index advances when the frame barely
    changes; the actor ignores it)."""

    def goal(self, i, z_t):
        return z_t


class NoGoal(GoalSource):
    """No goal at all: a policy that acts on what it sees (`dp`) runs until success or the step limit."""

    def goal(self, i, z_t):
        return None


# ---------------------------------------------------------------------- actors
class RandomActor:
    """Actions drawn from the planner's initial distribution, no world model."""

    def __init__(self, planner: CEMPlanner):
        self.planner, self.distance, self.view_weights = planner, planner.cfg.distance, planner.cfg.view_weights

    def reset(self) -> None:
        pass

    def act(self, z_t, s_t, goal, generator=None, rgb=None):
        return self.planner.random(generator)


class ReplayActor:
    """The paired target recording's own actions (T, 7) in order, then zeros: no world model, no goal.
    Through `TargetArm` it is the ceiling of any planner that reproduces the recording (`-m replay`,
    privileged): what the executor can do with the recorded actions in the same scene."""

    distance, view_weights = "l1", None

    def __init__(self, actions: np.ndarray):
        self.actions, self.k = torch.as_tensor(np.asarray(actions), dtype=torch.float32), 0

    def reset(self) -> None:
        self.k = 0

    def act(self, z_t, s_t, goal, generator=None, rgb=None) -> PlanResult:
        a = self.actions[self.k] if self.k < len(self.actions) else torch.zeros(7)
        self.k += 1
        return PlanResult(a[None], [], float("nan"), torch.zeros(1, 7))


# ---------------------------------------------------------------------- the registry
@dataclass
class Prompt:
    """What a goal source (or an actor) may use in one rollout: the source demo's latents `z_s`
    (N, tokens, D), Delta, the pair's frame map (target frame -> source frame), the paired target
    recording's latents and actions, computed on demand (only the privileged `oracle` and `replay`
    read them), and the task's name (VPP's instruction)."""

    z_s: torch.Tensor
    delta: int
    frame_map: np.ndarray
    target_latents: Callable[[], torch.Tensor]
    task: str = ""
    target_actions: Callable[[], np.ndarray] | None = None   # the paired recording's (T, 7) (`replay`)


@dataclass(frozen=True)
class MethodSpec:
    """A registered method of `djepa eval imitate`: `build(models, prompt) -> GoalSource`; `actor(models,
    cfg, prompt) -> actor` (`reset()`, `act(z_t, s_t, goal, generator, rgb=frame) -> PlanResult`, `distance`,
    `view_weights`), None for the
    CEM planner on the world model; `model` names the field of `demojepa.runs.Models` it needs (given
    by the evaluation's flag of that name), if any; `goals`: whether its goal source gives goals (a
    method without, `dp`, walks no demo: no epsilon, no goal index, no tracking of the goal's frame)."""

    name: str
    build: Callable
    model: str | None = None
    actor: Callable | None = None
    goals: bool = True


METHODS: dict[str, MethodSpec] = {}


def register_method(name: str, model: str | None = None, actor: Callable | None = None, goals: bool = True):
    """Decorator: register `build(models, prompt) -> GoalSource` as method `name` of `djepa eval
    imitate`, acted on by `actor(models, cfg, prompt)` (default: the CEM planner)."""
    def deco(build):
        if name in METHODS:
            raise ValueError(f"method {name!r} is registered twice")
        METHODS[name] = MethodSpec(name, build, model, actor, goals)
        return build

    return deco


def make_actor(spec: MethodSpec, models, cfg, prompt: Prompt):
    """The actor of method `spec` for one rollout (the CEM planner on `models.world_model` unless it names one)."""
    return spec.actor(models, cfg, prompt) if spec.actor else CEMPlanner(cfg.plan, models.world_model)


@register_method("demojepa", model="predictor")
def _dreamer(models, prompt: Prompt) -> GoalSource:
    return DreamerGoals(models.predictor, prompt.z_s, prompt.delta)


@register_method("demojepa-meanpool", model="meanpool")
def _dreamer_meanpool(models, prompt: Prompt) -> GoalSource:
    return DreamerGoals(models.meanpool, prompt.z_s, prompt.delta)


@register_method("naive")
def _naive(models, prompt: Prompt) -> GoalSource:
    return NaiveGoals(prompt.z_s, prompt.delta)


@register_method("oracle")
def _oracle(models, prompt: Prompt) -> GoalSource:
    return OracleGoals(prompt.target_latents(), prompt.frame_map, prompt.delta)


@register_method("random", actor=lambda models, cfg, prompt: RandomActor(CEMPlanner(cfg.plan, models.world_model)))
def _random(models, prompt: Prompt) -> GoalSource:
    return RandomGoals()


def _replay_actor(models, cfg, prompt: Prompt) -> ReplayActor:
    if prompt.target_actions is None:
        raise ImitationError("replay needs the paired target recording's actions")
    return ReplayActor(prompt.target_actions())


@register_method("replay", actor=_replay_actor, goals=False)
def _replay(models, prompt: Prompt) -> GoalSource:
    return NoGoal()


def _policy_actor(flag: str):
    """The actor of the policy run `models.policies[flag]`, with its adapter's condition for this
    rollout (XSkill: the source video's skill snapshot; VPP: the task's token) when it has one."""
    def build(models, cfg, prompt):
        from demojepa.policy import PolicyActor

        loaded = models.policies[flag]
        extra = loaded.adapter.rollout_extra(prompt) if loaded.adapter is not None else None
        return PolicyActor(loaded.policy, cfg.plan.distance, extra, view_weights=cfg.plan.view_weights)

    return build


@register_method("dp", model="dp", actor=_policy_actor("dp"), goals=False)
def _dp(models, prompt: Prompt) -> GoalSource:
    return NoGoal()


@register_method("demo-dp", model="demo_dp", actor=_policy_actor("demo_dp"))
def _demo_dp(models, prompt: Prompt) -> GoalSource:
    return DreamerGoals(models.policies["demo_dp"].predictor, prompt.z_s, prompt.delta)


@register_method("xskill", model="xskill", actor=_policy_actor("xskill"), goals=False)
def _xskill(models, prompt: Prompt) -> GoalSource:
    return NoGoal()


@register_method("vpp", model="vpp", actor=_policy_actor("vpp"), goals=False)
def _vpp(models, prompt: Prompt) -> GoalSource:
    return NoGoal()


# ---------------------------------------------------------------------- the loop
@dataclass
class StepLog:
    """One executed step k: source index `i` of the active goal after the step, distance
    `D = d(z_next, goal)` to the goal planned toward, CEM energies per iteration, the executed
    action, whether `i` advanced, and the arm's measured state after the step (7,). With a world-model
    actor, on the planner's distance: `predicted`, d(F_wm(z, s, a), goal), the distance F_wm promised for
    the executed action; `model_error`, d(F_wm(z, s, a), z_next), how far the frame the arm then showed
    is from F_wm's prediction; `copy_error`, d(z, z_next), the same for copying the current frame; with an
    ensemble, `disagreement`, its members' spread about that prediction (`world_model.disagreement`)."""

    k: int
    i: int
    distance: float | None          # None: the method has no goal
    energies: list[float]
    action: list[float]
    advanced: bool
    state: list[float] = field(default_factory=list)
    predicted: float | None = None
    model_error: float | None = None
    copy_error: float | None = None
    disagreement: float | None = None


@dataclass
class Rollout:
    success: bool
    reason: str                      # success | demo_end | step_limit | error:<type>:<message>
    steps: int = 0
    final_index: int = 0             # source index i reached
    source_length: int = 0
    delta: int = 0
    seconds: float = 0.0
    log: list[StepLog] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list, repr=False)        # target frames o^t_0 .. o^t_k
    shown: list[int] = field(default_factory=list, repr=False)                # source goal frame per target frame

    def summary(self) -> dict:
        e = [s.energies for s in self.log if s.energies]
        return {"success": self.success, "reason": self.reason, "steps": self.steps,
                "final_index": self.final_index, "source_length": self.source_length, "delta": self.delta,
                "progress": min(1.0, self.final_index / max(1, self.source_length - self.delta)),
                "advances": sum(s.advanced for s in self.log), "seconds": self.seconds,
                "energy_first_iter": float(np.mean([x[0] for x in e])) if e else None,
                "energy_last_iter": float(np.mean([x[-1] for x in e])) if e else None,
                "distance_mean": _mean([s.distance for s in self.log if s.distance is not None]),
                **onpolicy(self.log)}


def onpolicy(log: list[StepLog]) -> dict:
    """A rollout's on-policy world-model figures (`StepLog`; None without a world-model actor):
    `onpolicy_copy_last_ratio`, mean model error over mean copy error on the states the loop visited
    with the actions it chose (`eval world-model`'s held-out copy-last ratio, off the recordings);
    `predicted_mean`, the mean goal distance F_wm promised, beside `distance_mean`, the one realised;
    and on the steps planned toward the goal of the step before (it did not advance), the goal
    distance gained per step as F_wm promised it (`progress_promised`, d before - `predicted`) and as
    the arm realised it (`progress_realised`, d before - `distance`), over `progress_steps` steps."""
    m = [s for s in log if s.model_error is not None]
    copy = sum(s.copy_error for s in m)
    held = [(a, b) for a, b in zip(log, log[1:]) if not a.advanced and b.predicted is not None]
    return {"onpolicy_copy_last_ratio": sum(s.model_error for s in m) / copy if copy > 0 else None,
            "predicted_mean": _mean([s.predicted for s in m if s.predicted is not None]),
            "progress_promised": _mean([a.distance - b.predicted for a, b in held]),
            "progress_realised": _mean([a.distance - b.distance for a, b in held]), "progress_steps": len(held)}


def _mean(xs: list[float]) -> float | None:
    return float(np.mean(xs)) if xs else None


def step_limit(source_length: int, delta: int, cfg: ImitateConfig, walk: bool = True) -> int:
    """The rollout's step limit; an error when it cannot even walk through the demo once (every
    step advances i at most by one, and i must go from 0 to N - 1 - Delta), unless the method walks
    no demo (`walk` False: a policy without goals)."""
    limit = cfg.max_steps or int(math.ceil(cfg.max_steps_factor * source_length))
    need = source_length - 1 - delta
    if need < 1:
        raise ImitationError(f"the source demo has {source_length} frames: nothing to imitate with Delta = {delta}")
    if walk and limit < need:
        raise ImitationError(f"step limit {limit} is unreachable: the demo needs at least {need} steps "
                             f"({source_length} frames, Delta = {delta}); raise imitate.max_steps(_factor)")
    return limit


def demo_motion(z_s: torch.Tensor, distance: str, view_weights: tuple[float, ...] | None = None) -> float:
    """The demo's typical latent motion per recorded frame: the median of d(z_k, z_{k+1}) over the
    source video's latents (T, N, D), on the planner's distance (and view weights): the scale epsilon lives on."""
    if len(z_s) < 2:
        raise ImitationError("the source demo has fewer than 2 frames")
    return float(energy(z_s[1:], z_s[:-1], distance, view_weights).median())


def check_epsilon(epsilon: float, motion: float, distance: str) -> None:
    """An epsilon far off the demo's scale makes every goal reached at once (the loop walks the demo
    standing still) or never; refuse one more than 20x above or below the per-frame motion."""
    if not motion / 20 <= epsilon <= 20 * motion:
        hint = " (with plan.distance l2 epsilon is on the squared scale)" if distance == "l2" else ""
        raise ImitationError(f"imitate.epsilon {epsilon:g} is {epsilon / max(motion, 1e-12):.3g}x the source "
                             f"demo's latent motion per frame ({motion:.3g}, {distance}): set it on that scale"
                             f"{hint}, or calibrate it per demo with imitate.epsilon_scale")


def demo_epsilon(z_s: torch.Tensor, cfg: ImitateConfig, distance: str,
                 view_weights: tuple[float, ...] | None = None) -> tuple[float, float]:
    """(epsilon, motion) for a source demo's latents: `epsilon_scale` x its latent motion per frame
    when calibrated per demo, else the fixed `epsilon`."""
    motion = demo_motion(z_s, distance, view_weights)
    return (cfg.epsilon_scale * motion if cfg.epsilon_scale > 0 else cfg.epsilon), motion


def _furthest_reached(goals: GoalSource, z_next: torch.Tensor, i: int, q: int, D: float, epsilon: float, d) -> int:
    """The walk index after a step: 1 + the furthest source index j in [i, q] whose goal z_next is within
    `epsilon` of (q: the goal planned toward, at distance D), or i when none is."""
    for j in range(q, i - 1, -1):
        if (D if j == q else d(z_next, goals.goal(j, z_next))) < epsilon:
            return j + 1
    return i


def imitate(arm, encode: Callable[[np.ndarray], torch.Tensor], goals: GoalSource, actor,
            source_length: int, delta: int, cfg: ImitateConfig, seed: int = 0,
            on_step: Callable[[StepLog], None] | None = None, epsilon: float | None = None) -> Rollout:
    """Run Algorithm 3 on `arm` (`observe`, `execute`, `success`); `encode(rgb) -> (N, D)` latents;
    `actor` (a `CEMPlanner`, `RandomActor`, `PolicyActor`) chooses each action.
    The goal counts as reached on the actor's distance (`plan.distance`) below `epsilon` (default
    `cfg.epsilon`; the evaluation passes the per-demo value when `cfg.epsilon_scale` is set). Returns
    the rollout; a failure inside (IK, physics) is a failed rollout with its reason."""
    limit = step_limit(source_length, delta, cfg, walk=not isinstance(goals, NoGoal))
    epsilon = cfg.epsilon if epsilon is None else epsilon
    gen = torch.Generator().manual_seed(seed)
    out = Rollout(False, "step_limit", source_length=source_length, delta=delta)
    last = source_length - 1 - delta

    def ahead(i: int) -> int:                # the source index whose goal is planned toward
        return min(i + cfg.lookahead, last)

    t0 = time.perf_counter()
    actor.reset()
    try:
        rgb, s = arm.observe()
        out.frames.append(rgb)
        out.shown.append(ahead(0) + delta)
        if arm.success():
            raise ImitationError("the task is already solved at the start of this scene")
        z = encode(rgb)
        i, waited = 0, 0
        goal = goals.goal(ahead(i), z)
        predict = getattr(actor, "predict_members", None)      # a world-model actor: on-policy model figures

        def d(a: torch.Tensor, b: torch.Tensor) -> float:   # the planner's distance (an actor with goals has one)
            return float(energy(a, b, actor.distance, actor.view_weights))

        for k in range(limit):
            plan = actor.act(z, torch.as_tensor(s, dtype=torch.float32), goal, gen, rgb=rgb)
            action = plan.actions[0].double().numpy()
            members = None if predict is None else predict(z, s, plan.actions[0])
            z_pred = None if members is None else members.mean(0)
            arm.execute(action)
            rgb, s = arm.observe()
            z_next = encode(rgb)
            D = None if goal is None else d(z_next, goal)
            model = {} if z_pred is None else {"model_error": d(z_pred, z_next), "copy_error": d(z, z_next),
                                               "predicted": None if goal is None else d(z_pred, goal),
                                               "disagreement": float(disagreement(members, actor.distance,
                                                                                  actor.view_weights))
                                               if len(members) > 1 else None}
            waited += 1
            passed = i if D is None else _furthest_reached(goals, z_next, i, ahead(i), D, epsilon, d)
            if D is not None and passed == i and cfg.patience > 0 and waited >= cfg.patience:
                passed = i + 1                 # patience: past the goal at i, reached or not
            advanced = passed > i
            if advanced:
                i, waited = passed, 0
            walked = i > last                          # the last goal was reached: the demo is walked through
            if walked and cfg.hold_last:
                i = last                               # keep planning to the last goal
            entry = StepLog(k, i, D, plan.energies, action.tolist(), advanced, np.asarray(s, float).tolist(), **model)
            out.log.append(entry)
            out.frames.append(rgb)
            out.shown.append(ahead(i) + delta)
            out.steps = k + 1
            out.final_index = max(out.final_index, source_length - delta if walked else i)
            if on_step:
                on_step(entry)
            if arm.success():
                out.success, out.reason = True, "success"
                break
            if walked and not cfg.hold_last:
                out.reason = "demo_end"
                break
            if advanced:
                goal = goals.goal(ahead(i), z_next)
            z = z_next
    except ImitationError:
        raise
    except Exception as e:  # noqa: BLE001 - IK / physics failures are failed rollouts, the run goes on
        out.reason = f"error:{type(e).__name__}:{e}"
    out.seconds = time.perf_counter() - t0
    return out
