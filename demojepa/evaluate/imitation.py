"""`djepa eval imitate`: closed-loop one-shot imitation on held-out scenes, per suite and method.

Scenes. The held-out scenes of the world model's run: the pairs whose target episode is in that
run's validation split (whole scenes never trained on); with a pairs store of another target store,
every pair. For each scene the prompt is the source arm's recording of it, the target arm starts at
home in the same scene (same seed, same camera), success is the task's own check (`Task.success`).

Suites follow the predictor's task split (`SplitConfig.suite`): grounding (stage I and II tasks),
bridging (stage I only), zero-shot (neither). Suite averages are means of the per-task success rates
(the shape of the paper's Tables 2 and 4).

Outputs in `out/`: `rollouts.jsonl` (one line per finished rollout; a rerun skips the rollouts it
holds, so an interrupted run resumes without duplicates), `results.{md,csv,json}`, `success.png`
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

from demojepa.config import DemoJepaConfig, SplitConfig, config_from_dict, with_new_defaults
from demojepa.imitate import GOALS, ImitationError, check_epsilon, demo_motion, step_limit

SUITES = ("grounding", "bridging", "zero_shot")
SUITE_ALIASES = {"grounding": ("grounding",), "bridging": ("bridging",), "zeroshot": ("zero_shot",),
                 "zero_shot": ("zero_shot",), "all": SUITES}
PREDICTOR_FLAG = {"demojepa": "predictor", "demojepa-meanpool": "meanpool"}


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


# ---------------------------------------------------------------------- inputs
def suites_of(name: str) -> tuple[str, ...]:
    if name not in SUITE_ALIASES:
        raise ImitationError(f"unknown suite {name!r}; suites: grounding, bridging, zeroshot, all")
    return SUITE_ALIASES[name]


def check_methods(methods: list[str], predictor: str | None, meanpool: str | None) -> None:
    for m in methods:
        if m not in GOALS:
            raise ImitationError(f"unknown method {m!r}; methods: {', '.join(GOALS)}")
        flag = PREDICTOR_FLAG.get(m)
        if flag and not {"predictor": predictor, "meanpool": meanpool}[flag]:
            raise ImitationError(f"method {m!r} needs --{flag} (a stage-1 or stage-2 run with a "
                                 f"{'conv3d' if flag == 'predictor' else 'meanpool'} Dreamer Predictor)")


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


def load_models(ctx: Context, device=None) -> dict:
    """Encoder, world model and predictors of the context; all must share one encoder (the goals
    and the world model's latents must live in the same space)."""
    import torch

    from demojepa.checkpoint import CheckpointError
    from demojepa.encoder_io import same_weights
    from demojepa.train.stage0 import load_stage0
    from demojepa.train.stage1 import load_stage1

    device = device or torch.device("cpu")
    encoder, wm, wm_meta = load_stage0(ctx.world_model, device)
    out = {"encoder": encoder, "world_model": wm, "wm_meta": wm_meta}
    for name in ("predictor", "meanpool"):
        path = getattr(ctx, name)
        if path:
            enc_p, pred, meta = load_stage1(path, device)
            if not same_weights(encoder, enc_p):
                raise CheckpointError(f"the {name} run {path} was trained on another encoder than the world "
                                      f"model {ctx.world_model}; use the stage-0 run it was trained on (or a "
                                      f"stage-2 run, which holds both)")
            out[name], out[f"{name}_meta"] = pred, meta
    return out


def predictor_delta_and_split(models: dict, cfg: DemoJepaConfig) -> tuple[int, SplitConfig]:
    """Delta = the predictors' `stage1.n` and the task split of their runs (the config's without
    a predictor); predictors trained with different n are refused."""
    metas = [models[k] for k in ("predictor_meta", "meanpool_meta") if k in models]
    if not metas:
        return cfg.stage1.n, cfg.split
    ns = sorted({int(m["stage1"]["n"]) for m in metas})
    if len(ns) > 1:
        raise ImitationError(f"the predictors were trained with different n ({ns[0]} and {ns[1]})")
    return ns[0], config_from_dict(metas[0]["config"]).split


def held_out_jobs(pairs, wm_meta: dict, split: SplitConfig, suites: tuple[str, ...], methods: list[str],
                  episodes: int, tasks: list[str] | None, videos: int) -> list[Job]:
    """Up to `episodes` held-out scenes per task of the chosen suites, every method on each."""
    from demojepa.evaluate.world_model import same_path

    if pairs.target.attrs.get("robot") != wm_meta.get("robot"):
        raise ImitationError(f"the world model drives a {wm_meta.get('robot')}; the pairs' target arm is "
                             f"{pairs.target.attrs.get('robot')}")
    meta = pairs.store.meta_table()
    own_store = same_path(pairs.target.path, wm_meta["store"])
    held = set(wm_meta["split"]["val"]) if own_store else set(range(pairs.target.n_episodes))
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
    from pipelines.episode import SceneCache
    from pipelines.pairs import open_pairs
    from pipelines.workers import worker_cache

    cache = worker_cache("imitation", dict)
    key = (ctx.world_model, ctx.predictor, ctx.meanpool, ctx.pairs)
    if cache.get("key") != key:
        cache.clear()
        cache.update(key=key, models=load_models(ctx), pairs=open_pairs(ctx.pairs), scenes=SceneCache())
    return cache


def run_job(item: tuple[Context, Job]) -> dict:
    """Worker entry point: one closed-loop rollout; returns its JSON record."""
    import torch

    from demojepa.imitate import (DreamerGoals, NaiveGoals, OracleGoals, RandomGoals, TargetArm, demo_epsilon, imitate,
                                  tracking)
    from demojepa.planning import CEMPlanner
    from pipelines.camera import CameraSpec

    ctx, job = item
    if ctx.threads:
        torch.set_num_threads(ctx.threads)
    st = _worker_state(ctx)
    cfg = config_from_dict(ctx.config)
    models, pairs = st["models"], st["pairs"]
    delta, _ = predictor_delta_and_split(models, cfg)
    encoder, wm = models["encoder"], models["world_model"]
    pair = pairs.pair(job.pair)
    ss = pairs.source.episode_slice(job.source_episode)
    src = pairs.source.frames("rgb", ss.start, ss.stop)
    ts = pairs.target.episode_slice(job.target_episode)
    with torch.inference_mode():
        z_s = encoder.latents(torch.from_numpy(src)[None])[0]
    if job.method == "demojepa":
        goals = DreamerGoals(models["predictor"], z_s, delta)
    elif job.method == "demojepa-meanpool":
        goals = DreamerGoals(models["meanpool"], z_s, delta)
    elif job.method == "naive":
        goals = NaiveGoals(z_s, delta)
    elif job.method == "oracle":
        with torch.inference_mode():
            z_o = encoder.latents(torch.from_numpy(pairs.target.frames("rgb", ts.start, ts.stop))[None])[0]
        goals = OracleGoals(z_o, pair["frame_map"], delta)
    else:
        goals = RandomGoals()
    t_attrs = pairs.target.attrs
    arm = TargetArm(t_attrs["robot"], job.task, job.variation, job.seed, fps=int(t_attrs["fps"]),
                    camera=CameraSpec.from_attrs(t_attrs["camera"]),
                    camera_jitter=float(t_attrs.get("config", {}).get("camera_jitter", 0.0)),
                    cfg=cfg.imitate, cache=st["scenes"])

    def encode(rgb):
        with torch.inference_mode():
            return encoder.latents(torch.from_numpy(rgb)[None, None])[0, 0]

    planner = CEMPlanner(cfg.plan, wm)
    eps, motion = demo_epsilon(z_s, cfg.imitate, cfg.plan.distance)
    rollout = imitate(arm, encode, goals, planner, len(src), delta, cfg.imitate, seed=ctx.seed + job.pair,
                      epsilon=eps)
    record = {**asdict(job), **rollout.summary(), "epsilon": eps, "demo_motion": motion,
              **tracking(rollout.log, pairs.target.frames("state", ts.start, ts.stop), pair["frame_map"], delta),
              "log": [asdict(s) for s in rollout.log]}
    if job.video and rollout.frames:
        from pipelines.video import side_by_side, write_mp4

        path = Path(ctx.out) / "videos" / job.method / f"{job.task}_pair{job.pair:04d}.mp4"
        frames = side_by_side(src[np.asarray(rollout.shown)], np.stack(rollout.frames))
        record["video"] = str(write_mp4(path, frames, fps=float(t_attrs["fps"])))
    return record


def _failed(item: tuple[Context, Job], reason: str) -> dict:
    return {**asdict(item[1]), "success": False, "reason": reason, "steps": 0, "log": []}


# ---------------------------------------------------------------------- the run
def _identity(ctx: Context, delta: int) -> dict:
    return {"world_model": ctx.world_model, "predictor": ctx.predictor, "meanpool": ctx.meanpool,
            "pairs": ctx.pairs, "plan": ctx.config["plan"], "imitate": ctx.config["imitate"],
            "delta": delta, "seed": ctx.seed}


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
                   predictor: str | None = None, meanpool: str | None = None, tasks: list[str] | None = None,
                   videos: int = 1, seed: int = 0, progress: Callable[[dict], None] | None = None) -> dict:
    """Run (or resume) the evaluation; returns the summary written to `out/results.json`."""
    from pipelines.locking import locked_directory
    from pipelines.workers import OrderedPool

    suites = suites_of(suite)
    predictor = predictor or default_predictor(world_model, methods)
    check_methods(methods, predictor, meanpool)
    if episodes < 1:
        raise ImitationError(f"episodes must be >= 1, got {episodes}")
    ctx = Context(str(world_model), predictor and str(predictor), meanpool and str(meanpool), str(pairs),
                  cfg.to_dict(), str(out), seed, threads=1 if workers > 1 else 0)
    # load (and check) the models here, once: mismatched stages fail before any rollout, and the
    # in-process pool of `workers = 1` reuses them
    st = _worker_state(ctx)
    delta, split = predictor_delta_and_split(st["models"], cfg)
    jobs = held_out_jobs(st["pairs"], st["models"]["wm_meta"], split, suites, methods, episodes, tasks, videos)
    source = st["pairs"].source
    for j in {j.pair: j for j in jobs}.values():  # the step limit must let every demo finish
        ss = source.episode_slice(j.source_episode)
        step_limit(ss.stop - ss.start, delta, cfg.imitate)
    if not cfg.imitate.epsilon_scale:   # refuse a fixed epsilon off the demos' scale (the first demo's) up front
        import torch

        ss = source.episode_slice(jobs[0].source_episode)
        with torch.inference_mode():
            z_s = st["models"]["encoder"].latents(torch.from_numpy(source.frames("rgb", ss.start, ss.stop))[None])[0]
        check_epsilon(cfg.imitate.epsilon, demo_motion(z_s, cfg.plan.distance), cfg.plan.distance)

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
        done = _read_done(log_path)
        todo = [j for j in jobs if j.key not in done]
        results = {j.key: done[j.key] for j in jobs if j.key in done}
        pool = OrderedPool(run_job, _failed, workers=min(workers, max(1, len(todo))))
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
        summary = summarise([results[j.key] for j in jobs], methods, split)
        summary.update({"world_model": str(world_model), "predictor": predictor, "meanpool": meanpool,
                        "pairs": str(pairs), "delta": delta, "episodes_per_task": episodes,
                        "plan": cfg.plan.model_dump(mode="json"), "imitate": cfg.imitate.model_dump(mode="json"),
                        "out": str(out)})
        write_reports(out, summary, methods)
    return summary


# ---------------------------------------------------------------------- tables
def summarise(records: list[dict], methods: list[str], split: SplitConfig) -> dict:
    """Per-task and per-suite success rates, failure reasons, and the sanity checks of the issue."""
    by = defaultdict(list)
    for r in records:
        by[(r["task"], r["method"])].append(r)
    tasks = sorted({r["task"] for r in records})
    per_task = {t: {"suite": split.suite(t), **{m: _rate(by[(t, m)]) for m in methods if by[(t, m)]}} for t in tasks}
    suites = {}
    for s in SUITES + ("all",):
        ts = [t for t in tasks if s == "all" or per_task[t]["suite"] == s]
        if ts:
            suites[s] = {m: float(np.mean([per_task[t][m]["rate"] for t in ts if m in per_task[t]]))
                         for m in methods if any(m in per_task[t] for t in ts)}
    planned = [r for r in records if r.get("energy_first_iter") is not None]
    sanity = {
        "energy_decreases_over_cem_iterations": (
            float(np.mean([r["energy_last_iter"] < r["energy_first_iter"] for r in planned])) if planned else None),
        "mean_energy_first_vs_last_iteration": (
            [float(np.mean([r["energy_first_iter"] for r in planned])),
             float(np.mean([r["energy_last_iter"] for r in planned]))] if planned else None),
        # fraction of the demo walked through (goal index reached); `random` has no goals, so none
        "progress_on_successes": _mean([_progress(r) for r in records if r["success"] and r["method"] != "random"]),
        "progress_on_failures": _mean([_progress(r) for r in records if not r["success"] and r["method"] != "random"]),
    }
    per_method = {m: {"progress": None if m == "random" else _mean([_progress(r) for r in rs]),
                      "distance_mean": _mean([r.get("distance_mean") for r in rs]),
                      "seconds_per_step": _mean([r["seconds"] / r["steps"] for r in rs if r.get("steps")])}
                  for m in methods if (rs := [r for r in records if r["method"] == m])}
    if "oracle" in methods and "random" in methods:
        sanity["oracle_minus_random_per_task"] = {
            t: per_task[t]["oracle"]["rate"] - per_task[t]["random"]["rate"]
            for t in tasks if "oracle" in per_task[t] and "random" in per_task[t]}
    reasons = defaultdict(lambda: defaultdict(int))
    for r in records:
        reasons[r["method"]][str(r["reason"]).split(":")[0]] += 1
    return {"per_task": per_task, "suites": suites, "per_method": per_method, "sanity": sanity,
            "reasons": {m: dict(v) for m, v in reasons.items()}, "rollouts": len(records),
            "videos": sorted(r["video"] for r in records if r.get("video"))}


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial rate (95 % for z = 1.96); (0, 1) when n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def _rate(rs: list[dict]) -> dict:
    k = int(sum(r["success"] for r in rs))
    return {"rate": float(np.mean([r["success"] for r in rs])), "n": len(rs), "successes": k,
            "wilson95": list(wilson(k, len(rs))),
            "steps_mean": float(np.mean([r.get("steps", 0) for r in rs])),
            # the arm against the paired target recording (`imitate.tracking`), median over rollouts
            "tcp_error_median_mm": _median([r.get("tcp_error_median_mm") for r in rs]),
            "tcp_error_final_mm": _median([r.get("tcp_error_final_mm") for r in rs])}


def _progress(r: dict) -> float | None:
    """Fraction of the demo walked through: goal index reached / (N - Delta), 1 at the demo's end."""
    if not r.get("source_length"):
        return None
    return min(1.0, r["final_index"] / max(1, r["source_length"] - r["delta"]))


def _mean(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def _median(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return float(np.median(xs)) if xs else None


def _cell(r: dict) -> str:
    lo, hi = r["wilson95"]
    return f"{r['rate']:.2f} ({r['successes']}/{r['n']}) [{lo:.2f}, {hi:.2f}]"


def markdown_table(summary: dict, methods: list[str]) -> str:
    """Per-task success rates grouped by suite, with suite averages (paper Tables 2 / 4)."""
    lines = ["| suite | task | " + " | ".join(methods) + " |", "|" + " --- |" * (len(methods) + 2)]
    for s in SUITES:
        ts = [t for t, v in summary["per_task"].items() if v["suite"] == s]
        for t in ts:
            row = summary["per_task"][t]
            cells = [_cell(row[m]) if m in row else "-" for m in methods]
            lines.append(f"| {s} | {t} | " + " | ".join(cells) + " |")
        if ts:
            avg = summary["suites"][s]
            lines.append(f"| **{s}** | *average* | " + " | ".join(
                f"**{avg[m]:.2f}**" if m in avg else "-" for m in methods) + " |")
    if "all" in summary["suites"]:
        avg = summary["suites"]["all"]
        lines.append("| **all** | *average* | " + " | ".join(f"**{avg[m]:.2f}**" if m in avg else "-"
                                                               for m in methods) + " |")
    per = summary.get("per_method", {})
    lines.append("| | seconds per planned action | " + " | ".join(
        f"{per[m]['seconds_per_step']:.2f}" if per.get(m, {}).get("seconds_per_step") is not None else "-"
        for m in methods) + " |")
    lines += ["", "Success rate (successes / rollouts) [Wilson 95 % interval]; suite averages are means of "
              "the per-task rates.", "",
              "Tracking of the paired target recording (`imitate.tracking`), median over rollouts: the tool "
              "position after each step against the recording's at the goal's frame (median over steps) / "
              "at the end against the recording's last frame, mm:", "",
              "| task | " + " | ".join(methods) + " |", "|" + " --- |" * (len(methods) + 1)]
    for t, row in summary["per_task"].items():
        lines.append(f"| {t} | " + " | ".join(_mm(row.get(m)) for m in methods) + " |")
    return "\n".join(lines) + "\n"


def _mm(r: dict | None) -> str:
    if not r or r.get("tcp_error_median_mm") is None:
        return "-"
    return f"{r['tcp_error_median_mm']:.0f} / {r['tcp_error_final_mm']:.0f}"


def write_reports(out: Path, summary: dict, methods: list[str]) -> None:
    (out / "results.json").write_text(json.dumps(summary, indent=2, default=float))
    (out / "results.md").write_text(markdown_table(summary, methods))
    rows = ["suite,task,method,success_rate,successes,rollouts,wilson95_low,wilson95_high,steps_mean"]
    for t, v in summary["per_task"].items():
        for m in methods:
            if m in v:
                lo, hi = v[m]["wilson95"]
                rows.append(f"{v['suite']},{t},{m},{v[m]['rate']:.4f},{v[m]['successes']},{v[m]['n']},"
                            f"{lo:.4f},{hi:.4f},{v[m]['steps_mean']:.1f}")
    (out / "results.csv").write_text("\n".join(rows) + "\n")
    bar_plot(out / "success.png", summary["suites"], methods)


COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]


def bar_plot(path: Path, suites: dict[str, dict[str, float]], methods: list[str], size=(720, 360)) -> Path:
    """Grouped bars: success rate per suite (groups) and method (colours), drawn with Pillow."""
    from PIL import Image, ImageDraw

    W, H = size
    img = Image.new("RGB", size, "white")
    d = ImageDraw.Draw(img)
    left, right, top, bottom = 50, W - 150, 20, H - 40
    d.line([(left, top), (left, bottom), (right, bottom)], fill="black")
    for k in range(6):
        y = bottom - (bottom - top) * k / 5
        d.line([(left - 4, y), (left, y)], fill="black")
        d.text((8, y - 6), f"{k / 5:.1f}", fill="black")
        d.line([(left + 1, y), (right, y)], fill=(225, 225, 225))
    groups = list(suites)
    gw = (right - left) / max(1, len(groups))
    bw = gw * 0.8 / max(1, len(methods))
    for g, s in enumerate(groups):
        x0 = left + g * gw + gw * 0.1
        for j, m in enumerate(methods):
            v = suites[s].get(m)
            if v is None:
                continue
            x = x0 + j * bw
            y = bottom - (bottom - top) * v
            d.rectangle([x, y, x + bw - 2, bottom], fill=COLOURS[j % len(COLOURS)])
            d.text((x + bw / 2 - 10, y - 13), f"{v:.2f}", fill="black")
        d.text((left + g * gw + gw / 2 - 3 * len(s), bottom + 8), s, fill="black")
    for j, m in enumerate(methods):
        y = top + 18 * j
        d.rectangle([right + 15, y, right + 27, y + 12], fill=COLOURS[j % len(COLOURS)])
        d.text((right + 32, y), m, fill="black")
    d.text((left, 2), "success rate", fill="black")
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)
    return path
