"""`djepa data onpolicy`: a world model's own closed-loop episodes, for training it on the states its
planner visits (episodes of `kind` "onpolicy").

A world model trained on recordings alone is exploited by the planner that searches it: measured on
the states the closed loop visits, the goal progress F_wm promises for the chosen action is realised at
0.34-1.00 (README, "the world model on the states the loop visits"). The remedy of DAgger, for a world
model: let its planner act, record what really happened, and train on that.

Each episode here is one closed-loop rollout (`demojepa.imitate.imitate`, the CEM planner on F_wm) in the
scene of an episode `E` the world model *trained* on, toward `E`'s own latents as goals (the frame
`i + Delta` of `E`, advancing when reached, as the `oracle` method walks a paired recording). `E` is a
play episode or a demo of a task whose demos train stage 0 (the stage-II tasks): its scene was never
held out, and a bridging or zero-shot task, whose demos stage 0 never sees, is followed only through its
play episodes, so it still gets no task-specific supervision. The rollout is recorded exactly as a demo
is (`pipelines.episode.Recorder`: the same arrays, action = the measured state delta; its frames are the
ones the planner saw) and appended to the store with `kind` "onpolicy", which always trains and is never
held out (`demojepa.data.split_episodes`). Its `success` is the task's own check at the end.

Resumable: an episode's scene that already holds an on-policy episode is done (each followed episode has
a scene of its own), so a rerun appends only what is missing, in the same order.
"""

from __future__ import annotations

import time
from collections import Counter, defaultdict
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from demojepa.config import DemoJepaConfig
from demojepa.imitate import ImitationError

ONPOLICY = "onpolicy"          # the episodes' `kind` (`pipelines.episode.KINDS`)
FOLLOWED_KINDS = ("demo", "play")


@dataclass(frozen=True)
class Job:
    """One rollout: follow store episode `episode` (of `kind`) in its scene."""

    episode: int
    kind: str
    task: str
    variation: int
    seed: int
    scene_id: str


@dataclass(frozen=True)
class Context:
    """What a worker needs (plain data: it is pickled)."""

    world_model: str
    store: str
    config: dict
    seed: int
    threads: int = 0


def followed_episodes(store, wm_meta: dict, per_task: int, tasks: list[str] | None = None,
                      kinds: tuple[str, ...] = FOLLOWED_KINDS, seed: int = 0) -> list[Job]:
    """Up to `per_task` episodes per task to follow: the world model's training episodes of `kinds`
    (never an on-policy one), in a seeded order per task (the same on every call, so a resumed run
    follows the same ones), tasks interleaved."""
    bad = sorted(set(kinds) - set(FOLLOWED_KINDS))
    if bad:
        raise ImitationError(f"cannot follow episodes of kind {bad}: kinds {', '.join(FOLLOWED_KINDS)}")
    meta, stored = store.meta_table(), store.kinds()
    train = [int(e) for e in wm_meta["split"]["train"]]
    known = sorted({str(meta["task"][e]) for e in train})
    for t in tasks or []:
        if t not in known:
            raise ImitationError(f"the world model trained on no episode of task {t!r} in {store.path}; "
                                 f"its tasks: {', '.join(known)}")
    rng = np.random.default_rng(seed)
    queues = {}
    for t in tasks or known:
        eps = np.array([e for e in train if str(meta["task"][e]) == t and str(stored[e]) in kinds], dtype=int)
        queues[t] = eps[rng.permutation(len(eps))][:per_task].tolist()
    jobs = []
    for k in range(per_task):
        for t, eps in queues.items():
            if k < len(eps):
                e = eps[k]
                jobs.append(Job(e, str(stored[e]), t, int(meta["variation"][e]), int(meta["seed"][e]),
                                str(meta["scene_id"][e])))
    return jobs


# ---------------------------------------------------------------------- a rollout (worker side)
def _worker_state(ctx: Context) -> dict:
    from demojepa.runs import load_models
    from pipelines.episode import SceneCache
    from pipelines.store import EpisodeStore
    from pipelines.workers import keyed_worker_cache

    return keyed_worker_cache("onpolicy", (ctx.world_model, ctx.store), lambda: dict(
        models=load_models(ctx.world_model), store=EpisodeStore.open(ctx.store), scenes=SceneCache()))


def run_job(item: tuple[Context, Job]) -> dict:
    """Worker entry point: one recorded rollout; returns {"job", "rollout" (its summary), "data",
    "meta"} (`data` None when the rollout is too short to keep)."""
    from demojepa.cem import CEMPlanner
    from demojepa.imitate import OracleGoals, demo_epsilon, imitate
    from demojepa.runs import start_worker
    from demojepa.target_arm import TargetArm
    from pipelines.actions import actions_from_states
    from pipelines.episode import CONTROL_HZ, EpisodeResult, EpisodeSpec, Recorder, episode_arrays
    from pipelines.generate import episode_meta
    from pipelines.play import MIN_FRAMES

    ctx, job = item
    cfg = start_worker(ctx.threads, ctx.config)
    st = _worker_state(ctx)
    models, store = st["models"], st["store"]
    sl = store.episode_slice(job.episode)
    z_e = models.latents(store.frames("rgb", sl.start, sl.stop))
    attrs, delta = store.attrs, cfg.stage1.n
    fps = int(attrs["fps"])
    arm = TargetArm.of_store(attrs, job.task, job.variation, job.seed, cfg.imitate, st["scenes"])
    recorder = Recorder(arm.sim, None, arm.task.objects, CONTROL_HZ // fps)   # frames: the ones the planner saw
    recorder.record()
    arm.on_control = recorder.on_control

    eps, _ = demo_epsilon(z_e, cfg.imitate, cfg.plan.distance, cfg.plan.view_weights)
    goals = OracleGoals(z_e, np.arange(len(z_e)), delta)     # E's own frame i + Delta
    rollout = imitate(arm, models.encode, goals, CEMPlanner(cfg.plan, models.world_model), len(z_e), delta, cfg.imitate,
                      seed=ctx.seed + job.episode, epsilon=eps)
    summary = rollout.summary()
    n = len(rollout.frames)
    if n < MIN_FRAMES:
        return {"job": asdict(job), "rollout": summary, "data": None, "meta": None, "reason": f"too_short:{rollout.reason}"}
    data = {k: v[:n] for k, v in episode_arrays(recorder, arm.camera).items()}   # a step that failed part-way has no frame
    data["action"] = actions_from_states(data["state"]).astype(np.float32)
    data["rgb"] = np.stack(rollout.frames)
    spec = EpisodeSpec(attrs["robot"], job.task, job.variation, job.seed, fps=fps, kind=ONPOLICY)
    result = EpisodeResult(spec, True, rollout.reason, data, n / fps, n, task_success=bool(rollout.success))
    return {"job": asdict(job), "rollout": summary, "data": data, "meta": episode_meta(result), "reason": rollout.reason}


def _failed(item: tuple[Context, Job], reason: str) -> dict:
    return {"job": asdict(item[1]), "rollout": None, "data": None, "meta": None, "reason": reason}


# ---------------------------------------------------------------------- the run
def collect_onpolicy(world_model: str | Path, store: str | Path, cfg: DemoJepaConfig, *, per_task: int,
                     tasks: list[str] | None = None, kinds: tuple[str, ...] = FOLLOWED_KINDS, workers: int = 1,
                     seed: int = 0, progress: Callable[[dict], None] | None = None) -> dict:
    """Record (or resume recording) up to `per_task` on-policy episodes per task of the world model
    `world_model` into `store`, the store it trained on; returns the run's summary."""
    from demojepa.evaluate.world_model import is_training_store
    from pipelines.store import EpisodeStore
    from pipelines.workers import OrderedPool

    if per_task < 1:
        raise ImitationError(f"episodes per task must be >= 1, got {per_task}")
    ctx = Context(str(world_model), str(store), cfg.to_dict(), seed, threads=1 if workers > 1 else 0)
    wm_meta = _worker_state(ctx)["models"].wm_meta    # loaded (and checked) here once; workers = 1 reuses it
    if not is_training_store(store, wm_meta):
        raise ImitationError(f"{store} is not the store {world_model} trained on ({wm_meta['store']}): on-policy "
                             f"episodes follow its training episodes, in their scenes")
    with EpisodeStore.open(str(store)) as s:
        if s.attrs.get("robot") != wm_meta.get("robot"):
            raise ImitationError(f"the world model drives a {wm_meta.get('robot')}; {store} holds a {s.attrs.get('robot')}")
        jobs = followed_episodes(s, wm_meta, per_task, tasks, kinds, seed)
    t0 = time.perf_counter()
    counts: dict[str, Counter] = defaultdict(Counter)
    progress_rows: dict[str, list] = defaultdict(list)
    with EpisodeStore.open(str(store), "a") as s:      # the writer lock: one run per store at a time
        done = {str(i) for i, k in zip(s.meta_table()["scene_id"], s.kinds()) if k == ONPOLICY}
        todo = [j for j in jobs if j.scene_id not in done]
        for j in jobs:
            if j.scene_id in done:
                counts[j.task]["existing"] += 1
        pool = OrderedPool(run_job, _failed, workers=min(workers, max(1, len(todo))))
        state = {"done": 0, "total": len(todo), "recorded": 0}
        try:
            queue = list(todo)
            while queue or pool.pending:
                while queue and pool.in_flight < pool.capacity:
                    pool.submit((ctx, queue.pop(0)))
                for _, (_, job), r in pool.ready():
                    c = counts[job.task]
                    if r["data"] is not None:
                        s.append_episode(r["data"], r["meta"])
                        c["recorded"] += 1
                        c["frames"] += len(r["data"]["state"])
                        c["task_success"] += bool(r["meta"]["success"])
                        state["recorded"] += 1
                    else:
                        c[f"failed:{r['reason'].split(':')[0]}"] += 1
                    if r["rollout"]:
                        progress_rows[job.task].append(r["rollout"])
                    state["done"] += 1
                    if progress:
                        progress({**state, "task": job.task, "reason": r["reason"]})
        finally:
            pool.close()
    return {"store": str(store), "world_model": str(world_model), "per_task": per_task, "kinds": list(kinds),
            "wall_s": time.perf_counter() - t0, "workers": workers,
            "tasks": {t: {**dict(counts[t]), **_progress(progress_rows[t])} for t in sorted(counts)}}


def _progress(rows: list[dict]) -> dict:
    """How far the rollouts of a task walked the followed episodes, their steps and seconds per step,
    and F_wm's realised / promised goal progress pooled over them (`demojepa.imitate.onpolicy`)."""
    from demojepa.evaluate.report import realised_over_promised

    if not rows:
        return {}
    steps = sum(r["steps"] for r in rows)
    return {"progress_mean": float(np.mean([r["progress"] for r in rows])), "steps": int(steps),
            "seconds_per_step": sum(r["seconds"] for r in rows) / max(1, steps),
            "realised_over_promised": realised_over_promised(rows)}
