"""`djepa eval imitate`: closed-loop one-shot imitation on held-out scenes, per suite and method.

Scenes. The held-out scenes of the world model's run: the pairs whose target episode is in that
run's validation split (whole scenes never trained on); with a pairs store of another target store,
every pair. For each scene the prompt is the source arm's recording of it, the target arm starts at
home in the same scene (same seed, same camera), success is the task's own check (`Task.success`).

Suites follow the predictor's task split (`SplitConfig.suite`): grounding (stage I and II tasks),
bridging (stage I only), zero-shot (neither). Suite averages are means of the per-task success rates
(the shape of the paper's Tables 2 and 4).

Outputs in `out/`: `rollouts.jsonl` (one line per finished rollout, written as each finishes; a rerun
skips the rollouts it holds, so an interrupted run resumes without duplicates), `results.{md,csv,json}` (every rollout
the directory holds, also those of earlier invocations with other tasks or methods), `success.png`
(bar plot), `videos/<method>/<task>_pair<k>.mp4` (source goal frame | target execution) and
`run.json` (what the results depend on; a rerun with other settings is refused, naming them).
"""

from __future__ import annotations

import json
import os
from collections import defaultdict
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from demojepa.config import DemoJepaConfig, SplitConfig, with_new_defaults
from demojepa.data import DataError
from demojepa.evaluate.report import SUITES, summarise, write_reports
from demojepa.imitate import METHODS, ImitationError, check_epsilon, demo_motion, step_limit
from demojepa.runs import POLICY_METHODS, Models
from demojepa.world_model import check_view_weights

SUITE_ALIASES = {"grounding": ("grounding",), "bridging": ("bridging",), "zeroshot": ("zero_shot",),
                 "zero_shot": ("zero_shot",), "all": SUITES}


@dataclass(frozen=True)
class Job:
    """One rollout: `method` on the scene of pair `pair`."""

    method: str
    pair: int
    task: str
    suite: str
    variation: int
    seed: int
    source_episode: int
    target_episode: int
    video: bool

    @property
    def key(self) -> str:
        return f"{self.method}/{self.pair}"


@dataclass(frozen=True)
class Context:
    """What every worker needs to run a job (paths and plain data only: it is pickled)."""

    world_model: str
    predictor: str | None
    meanpool: str | None
    pairs: str
    config: dict
    out: str
    seed: int
    threads: int = 0                 # torch threads per worker (0: leave torch's default)
    policies: tuple[tuple[str, str], ...] = ()   # the action policies' runs: (flag of POLICY_METHODS, path)
    ensemble: tuple[str, ...] = ()   # more world-model runs: CEM plans on the members' mean prediction


# ---------------------------------------------------------------------- inputs
def suites_of(name: str) -> tuple[str, ...]:
    if name not in SUITE_ALIASES:
        raise ImitationError(f"unknown suite {name!r}; suites: grounding, bridging, zeroshot, all")
    return SUITE_ALIASES[name]


MODEL_FLAGS = {"predictor": "a stage-1 or stage-2 run with a conv3d Dreamer Predictor",
               "meanpool": "a stage-1 run with a meanpool Dreamer Predictor",
               **{flag: f"a `djepa train {m}` run" for flag, m in POLICY_METHODS.items()}}


def check_methods(methods: list[str], **runs: str | None) -> None:
    """Every method is registered and has the run its `model` flag names (`runs`: flag -> path)."""
    for m in methods:
        if m not in METHODS:
            raise ImitationError(f"unknown method {m!r}; methods: {', '.join(METHODS)}")
        flag = METHODS[m].model
        if flag and not runs.get(flag):
            raise ImitationError(f"method {m!r} needs --{flag.replace('_', '-')} "
                                 f"({MODEL_FLAGS.get(flag, 'the run that flag names')})")


def check_policies(models: Models, jobs: list[Job], split: SplitConfig) -> None:
    """An action policy must not have trained on a scene it is evaluated on (scenes by identity:
    task, variation, seed), nor on another task split than the suites are reported by (its actions
    would come from tasks the report calls bridging or zero-shot)."""
    for loaded in models.policies.values():
        method = loaded.meta.get("method")
        theirs = loaded.meta.get("config", {}).get("split")
        if theirs is not None and theirs != split.model_dump(mode="json"):
            raise ImitationError(f"the {method} policy was trained on split {theirs}, but the suites are reported by "
                                 f"{split.model_dump(mode='json')}: set the same split.* (or train it again)")
        trained = {tuple(s) for s in loaded.meta.get("train_scenes", [])}
        seen = sorted({(j.task, j.variation, j.seed) for j in jobs} & trained)
        if seen:
            shown = ", ".join(f"{t} v{v} seed {s}" for t, v, s in seen[:3]) + (" ..." if len(seen) > 3 else "")
            raise ImitationError(f"the {method} policy trained on {len(seen)} of the evaluation's scenes ({shown}): "
                                 f"train it with the world model's data.val_fraction and run.seed, so that both "
                                 f"hold out the same scenes")


def default_predictor(world_model: str | Path, methods: list[str]) -> str | None:
    """The `demojepa` predictor when none is given: the world model's run when it holds one (a
    stage-2 run does), else None (and `check_methods` names the missing flag)."""
    from demojepa.checkpoint import CheckpointError, resolve_model

    if "demojepa" not in methods:
        return None
    try:
        resolve_model(world_model, "dreamer")
    except (CheckpointError, OSError, ValueError):
        return None
    return str(world_model)


def predictor_delta_and_split(models: Models, cfg: DemoJepaConfig) -> tuple[int, SplitConfig]:
    """Delta = the predictors' `stage1.n` and the task split of their runs (the config's without
    a predictor); predictors trained with different n are refused."""
    metas = models.predictor_metas()
    if not metas:
        return cfg.stage1.n, cfg.split
    ns = sorted({int(m["stage1"]["n"]) for m in metas})
    if len(ns) > 1:
        raise ImitationError(f"the predictors were trained with different n ({ns[0]} and {ns[1]})")
    return ns[0], DemoJepaConfig.from_dict(metas[0]["config"]).split


def held_out_jobs(pairs, wm_meta: dict, split: SplitConfig, suites: tuple[str, ...], methods: list[str],
                  episodes: int, tasks: list[str] | None, videos: int) -> list[Job]:
    """Up to `episodes` held-out scenes per task of the chosen suites, every method on each."""
    from demojepa.evaluate.world_model import held_out_episodes

    if pairs.target.attrs.get("robot") != wm_meta.get("robot"):
        raise ImitationError(f"the world model drives a {wm_meta.get('robot')}; the pairs' target arm is "
                             f"{pairs.target.attrs.get('robot')}")
    meta = pairs.store.meta_table()
    try:
        held = set(held_out_episodes(pairs.target.path, wm_meta)[0])   # never a scene the world model trained on
    except DataError as e:
        raise ImitationError(str(e)) from None
    s_tasks = pairs.source.meta_table()["task"]
    known = sorted(set(str(t) for t in meta["task"]))
    for t in tasks or []:
        if t not in known:
            raise ImitationError(f"task {t!r} has no pairs in {pairs.store.path}; its tasks: {', '.join(known)}")
    per_task: dict[str, list[int]] = defaultdict(list)
    for p in range(pairs.n_pairs):
        task = str(meta["task"][p])
        if int(meta["target_episode"][p]) not in held or (tasks and task not in tasks):
            continue
        if split.suite(task) not in suites:
            continue
        if str(s_tasks[int(meta["source_episode"][p])]) != task:
            raise ImitationError(f"pair {p}: its source demo is of task {s_tasks[int(meta['source_episode'][p])]!r} "
                                 f"but the scene is {task!r}")
        per_task[task].append(p)
    if not per_task:
        raise ImitationError(f"no held-out scene of suite(s) {list(suites)} in {pairs.store.path} "
                             f"(tasks there: {', '.join(known)}; suites by the predictor's split)")
    jobs = []
    for task in sorted(per_task):
        for n, p in enumerate(per_task[task][:episodes]):
            for m in methods:
                jobs.append(Job(m, p, task, split.suite(task), int(meta["variation"][p]), int(meta["seed"][p]),
                                int(meta["source_episode"][p]), int(meta["target_episode"][p]), n < videos))
    return jobs


# ---------------------------------------------------------------------- a rollout (worker side)
def _worker_state(ctx: Context) -> dict:
    from demojepa.runs import load_models
    from pipelines.episode import SceneCache
    from pipelines.pairs import open_pairs
    from pipelines.workers import keyed_worker_cache

    key = (ctx.world_model, ctx.predictor, ctx.meanpool, ctx.policies, ctx.pairs, ctx.ensemble)
    return keyed_worker_cache("imitation", key, lambda: dict(
        models=load_models(ctx.world_model, ctx.predictor, ctx.meanpool, policies=dict(ctx.policies),
                           ensemble=ctx.ensemble),
        pairs=open_pairs(ctx.pairs), scenes=SceneCache()))


def run_job(item: tuple[Context, Job]) -> dict:
    """Worker entry point: one closed-loop rollout; returns its JSON record."""
    from demojepa.evaluate.tracking import closest_approach, first_shut, tracking
    from demojepa.imitate import Prompt, demo_epsilon, imitate, make_actor
    from demojepa.runs import start_worker
    from demojepa.target_arm import TargetArm
    from pipelines.camera import CameraSpec
    from pipelines.tasks import get_task

    ctx, job = item
    cfg = start_worker(ctx.threads, ctx.config)
    st = _worker_state(ctx)
    models, pairs = st["models"], st["pairs"]
    delta, _ = predictor_delta_and_split(models, cfg)
    pair = pairs.pair(job.pair)
    ss = pairs.source.episode_slice(job.source_episode)
    src = pairs.source.frames("rgb", ss.start, ss.stop)
    ts = pairs.target.episode_slice(job.target_episode)
    z_s = models.latents(src)

    def target_latents():
        return models.latents(pairs.target.frames("rgb", ts.start, ts.stop))

    spec = METHODS[job.method]
    prompt = Prompt(z_s, delta, pair["frame_map"], target_latents, job.task,
                    target_actions=lambda: pairs.target.frames("action", ts.start, ts.stop))
    goals = spec.build(models, prompt)
    follows = follows_goals(job.method)
    t_attrs = pairs.target.attrs
    camera = CameraSpec.from_attrs(t_attrs["camera"])
    arm = TargetArm.of_store(t_attrs, job.task, job.variation, job.seed, cfg.imitate, st["scenes"])

    eps, motion = demo_epsilon(z_s, cfg.imitate, cfg.plan.distance, cfg.plan.view_weights)
    rollout = imitate(arm, models.encode, goals, make_actor(spec, models, cfg, prompt), len(src), delta, cfg.imitate,
                      seed=ctx.seed + job.pair, epsilon=eps)
    target_states = pairs.target.frames("state", ts.start, ts.stop)           # the paired recording's (T, 7)
    track = tracking(rollout.log, target_states, pair["frame_map"], delta,
                     ray=camera.ray())
    if not spec.goals:
        track["tcp_error_median_mm"] = None     # no goal planned toward: only the end against the recording's
    start = pairs.target.frames("object_pose", ts.start, ts.start + 1)[0]      # (objects, 7) at the scene's start
    track.update(closest_approach(rollout.log, dict(zip(get_task(job.task).objects, start))))
    track.update(first_shut(rollout.log, target_states, pair["frame_map"], delta))
    record = {**asdict(job), **rollout.summary(), "epsilon": eps, "demo_motion": motion, **track,
              "follows_goals": follows, "log": [asdict(s) for s in rollout.log]}
    if job.video and rollout.frames:
        from pipelines.video import side_by_side, write_mp4

        path = Path(ctx.out) / "videos" / job.method / f"{job.task}_pair{job.pair:04d}.mp4"
        frames = side_by_side(src[np.asarray(rollout.shown)], np.stack(rollout.frames))
        record["video"] = str(write_mp4(path, frames, fps=float(t_attrs["fps"])))
    return record


def follows_goals(method: str) -> bool:
    """Whether a rollout of `method` walks the demo by goals (the report's progress figures): not
    `random` (its "goal" is the current frame) nor a method without goals (`dp`)."""
    return METHODS[method].goals and method != "random"


def _failed(item: tuple[Context, Job], reason: str) -> dict:
    job = item[1]
    return {**asdict(job), "success": False, "reason": reason, "steps": 0, "log": [],
            "follows_goals": follows_goals(job.method)}


# ---------------------------------------------------------------------- the run
def _identity(ctx: Context, delta: int) -> dict:
    return {"world_model": ctx.world_model, "predictor": ctx.predictor, "meanpool": ctx.meanpool,
            **dict(ctx.policies),   # absent: older runs match
            **({"ensemble": list(ctx.ensemble)} if ctx.ensemble else {}),
            "pairs": ctx.pairs, "plan": ctx.config["plan"], "imitate": ctx.config["imitate"],
            "delta": delta, "seed": ctx.seed}


def _drop_torn_tail(path: Path) -> None:
    """Cut a torn last line (a run killed mid-write) off the rollout log, so the next record appended
    starts a line of its own instead of being lost glued to the torn one."""
    if not path.exists() or path.stat().st_size == 0:
        return
    with open(path, "r+b") as f:
        f.seek(-1, os.SEEK_END)
        if f.read(1) != b"\n":                    # torn (rare): only then read the log to find its last line
            f.seek(0)
            f.truncate(f.read().rfind(b"\n") + 1)


def _read_done(path: Path) -> dict[str, dict]:
    """Finished rollouts by key; a torn last line (a killed run) is ignored."""
    done = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            done[f"{r['method']}/{r['pair']}"] = r
    return done


def eval_imitation(world_model: str, pairs: str, out: str | Path, cfg: DemoJepaConfig, *,
                   methods: list[str], suite: str = "all", episodes: int = 5, workers: int = 1,
                   predictor: str | None = None, meanpool: str | None = None,
                   policies: dict[str, str] | None = None, tasks: list[str] | None = None,
                   videos: int = 1, seed: int = 0, progress: Callable[[dict], None] | None = None,
                   ensemble: list[str] | None = None) -> dict:
    """Run (or resume) the evaluation; returns the summary written to `out/results.json`. `ensemble`: more
    world-model runs over the same encoder; CEM plans on the members' mean prediction (`MeanWorldModel`)."""
    from pipelines.locking import locked_directory
    from pipelines.workers import OrderedPool

    suites = suites_of(suite)
    predictor = predictor or default_predictor(world_model, methods)
    policies = {k: str(v) for k, v in (policies or {}).items() if v}
    unknown = sorted(set(policies) - set(POLICY_METHODS))
    if unknown:
        raise ImitationError(f"unknown policy flag(s) {unknown}; flags: {', '.join(POLICY_METHODS)}")
    check_methods(methods, predictor=predictor, meanpool=meanpool, **policies)
    if episodes < 1:
        raise ImitationError(f"episodes must be >= 1, got {episodes}")
    ctx = Context(str(world_model), predictor and str(predictor), meanpool and str(meanpool), str(pairs),
                  cfg.to_dict(), str(out), seed, threads=1 if workers > 1 else 0,
                  policies=tuple(sorted(policies.items())), ensemble=tuple(str(e) for e in ensemble or ()))
    # load (and check) the models here, once: mismatched stages fail before any rollout, and the
    # in-process pool of `workers = 1` reuses them
    st = _worker_state(ctx)
    check_view_weights(cfg.plan.view_weights, st["models"].encoder.cfg.views)
    delta, split = predictor_delta_and_split(st["models"], cfg)
    jobs = held_out_jobs(st["pairs"], st["models"].wm_meta, split, suites, methods, episodes, tasks, videos)
    check_policies(st["models"], jobs, split)
    source = st["pairs"].source
    walk = any(METHODS[m].goals for m in methods)    # some method walks the demo by epsilon
    for j in {j.pair: j for j in jobs}.values():  # the step limit must let every demo finish
        ss = source.episode_slice(j.source_episode)
        step_limit(ss.stop - ss.start, delta, cfg.imitate, walk=walk)
    if walk and not cfg.imitate.epsilon_scale:   # refuse a fixed epsilon off the demos' scale (the first demo's) up front
        ss = source.episode_slice(jobs[0].source_episode)
        z_s = st["models"].latents(source.frames("rgb", ss.start, ss.stop))
        check_epsilon(cfg.imitate.epsilon, demo_motion(z_s, cfg.plan.distance, cfg.plan.view_weights), cfg.plan.distance)

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with locked_directory(out, "evaluation directory"):   # one evaluation per --out at a time
        ident = _identity(ctx, delta)
        run_file = out / "run.json"
        if run_file.exists():
            before, now = with_new_defaults(json.loads(run_file.read_text())), with_new_defaults(ident)
            diff = sorted(k for k in set(before) | set(now) if before.get(k) != now.get(k))
            if diff:
                raise ImitationError(f"{out} holds an evaluation with other settings ({', '.join(diff)}); "
                                     f"use another --out or delete it")
        else:
            run_file.write_text(json.dumps(ident, indent=2))
        log_path = out / "rollouts.jsonl"
        _drop_torn_tail(log_path)
        done = _read_done(log_path)
        todo = [j for j in jobs if j.key not in done]
        results = {j.key: done[j.key] for j in jobs if j.key in done}
        # logged as each rollout finishes (records carry their key): a slow rollout holds none back
        pool = OrderedPool(run_job, _failed, workers=min(workers, max(1, len(todo))), ordered=False)
        state = {"done": len(results), "total": len(jobs), "success": sum(r["success"] for r in results.values())}
        if progress:
            progress(dict(state))
        try:
            queue = list(todo)
            with open(log_path, "a") as log:
                while queue or pool.pending:
                    while queue and pool.in_flight < pool.capacity:
                        pool.submit((ctx, queue.pop(0)))
                    for _, (_, job), record in pool.ready():
                        results[job.key] = record
                        log.write(json.dumps(record, default=float) + "\n")
                        log.flush()
                        os.fsync(log.fileno())
                        state["done"] += 1
                        state["success"] += bool(record["success"])
                        if progress:
                            progress({**state, "last": {k: record.get(k) for k in ("method", "task", "success", "reason")}})
        finally:
            pool.close()
        # the report covers the directory: every finished rollout (same settings, by run.json), also
        # those of earlier invocations with other tasks or methods, which it would otherwise overwrite
        every = sorted({**done, **results}.values(), key=lambda r: (r["method"], r["task"], int(r["pair"])))
        reported = methods + [m for m in dict.fromkeys(r["method"] for r in every) if m not in methods]
        summary = summarise(every, reported, split)
        summary.update({"world_model": str(world_model), "ensemble": list(ctx.ensemble), "predictor": predictor,
                        "meanpool": meanpool,
                        **{flag: policies.get(flag) for flag in POLICY_METHODS},
                        "pairs": str(pairs), "delta": delta,
                        # the scenes the report covers per task (also earlier invocations'), not this one's -n
                        "episodes_per_task": {t: len({r["pair"] for r in every if r["task"] == t})
                                              for t in sorted({r["task"] for r in every})},
                        "plan": cfg.plan.model_dump(mode="json"), "imitate": cfg.imitate.model_dump(mode="json"),
                        "out": str(out)})
        write_reports(out, summary, reported)
    return summary


class _RecordedSuites:
    """The suites the rollouts were reported under (each record carries its task's suite)."""

    def __init__(self, suites: dict[str, str]):
        self.suites = suites

    def suite(self, task: str) -> str:
        return self.suites[task]


def merge_evaluations(sources: list[str], out: str | Path) -> dict:
    """One report of several evaluations of the same scenes (the methods of each `djepa eval
    imitate` directory side by side: the shape of the paper's tables), written to `out/results.*`.
    A source is `DIR` (every method in it) or `DIR:m1,m2` (only those). Refused, naming the
    problem: a directory without rollouts, a method in two sources, a task reported under two
    suites, or a task whose scenes differ between methods (rates on other scenes are no comparison)."""
    records: dict[tuple[str, int], dict] = {}
    where: dict[str, Path] = {}
    methods: list[str] = []
    for src in sources:
        d, _, only = str(src).partition(":")
        d, only = Path(d), [m for m in only.split(",") if m]
        done = _read_done(d / "rollouts.jsonl")
        if not done:
            raise ImitationError(f"{d} holds no finished rollout (rollouts.jsonl of `djepa eval imitate`)")
        missing = sorted(set(only) - {r["method"] for r in done.values()})
        if missing:
            raise ImitationError(f"{d} has no rollout of {', '.join(missing)}")
        for r in done.values():
            m = r["method"]
            if only and m not in only:
                continue
            if m in where and where[m] != d:
                raise ImitationError(f"method {m!r} is in both {where[m]} and {d}; merge one evaluation of each method")
            where[m] = d
            if m not in methods:
                methods.append(m)
            records[(m, int(r["pair"]))] = r
    suites: dict[str, str] = {}
    scenes: dict[tuple[str, str], set[int]] = defaultdict(set)
    for (m, p), r in records.items():
        if suites.setdefault(r["task"], r["suite"]) != r["suite"]:
            raise ImitationError(f"task {r['task']!r} is reported as {suites[r['task']]} and as {r['suite']} "
                                 f"(evaluations under other task splits)")
        scenes[(r["task"], m)].add(p)
    for task in suites:
        sets = {m: scenes[(task, m)] for m in methods if (task, m) in scenes}
        first = next(iter(sets.values()))
        for m, s in sets.items():
            if s != first:
                raise ImitationError(f"task {task!r}: {m} ran on other scenes than {next(iter(sets))} "
                                     f"(pairs {sorted(s ^ first)[:5]} differ); evaluate both with the same -n, seed "
                                     f"and world-model split")
    summary = summarise(list(records.values()), methods, _RecordedSuites(suites))
    summary["merged"] = {m: str(where[m]) for m in methods}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_reports(out, summary, methods)
    return summary
