"""Planner benchmark: success rate of planned demonstrations per task and arm.

    .venv/bin/python benchmarks/bench_planner.py --robots panda sawyer ur5e --seeds 20 --workers 2

Runs the full episode pipeline (scene, seeded reset, plan, closed-loop execution, success check)
without rendering, and prints one JSON object: per arm and task, successes / seeds and failure
reasons, plus the mean planning+execution wall time per episode.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
import multiprocessing as mp

os.environ.setdefault("MUJOCO_GL", "egl")

from pipelines.episode import EpisodeSpec, SceneCache, record_episode  # noqa: E402
from pipelines.tasks import all_tasks, get_task  # noqa: E402

_CACHE = None


def _run(args):
    global _CACHE
    robot, task, variation, seed = args
    _CACHE = _CACHE or SceneCache()
    t0 = time.perf_counter()
    try:
        r = record_episode(EpisodeSpec(robot, task, variation, seed), _CACHE, render=False)
        ok, reason = r.success, r.reason
    except Exception as e:  # a crash is a failure with a reason, not a crashed benchmark
        ok, reason = False, f"crash:{type(e).__name__}"
    return robot, task, ok, reason.split(":")[0], time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", nargs="+", default=["panda"])
    p.add_argument("--tasks", nargs="+", default=None, help="default: every task")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args()
    tasks = a.tasks or list(all_tasks())
    # Sorted by scene model so that each worker's scene cache is reused across seeds.
    jobs = sorted((r, t, s % get_task(t).n_variations, s) for r in a.robots for t in tasks for s in range(a.seeds))
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.workers, mp_context=mp.get_context("spawn")) as pool:
        results = list(pool.map(_run, jobs, chunksize=1))
    out = {"seeds": a.seeds, "wall_s": time.perf_counter() - t0, "robots": {}}
    for r in a.robots:
        per_task = {}
        for t in tasks:
            rows = [x for x in results if x[0] == r and x[1] == t]
            per_task[t] = {
                "success_rate": sum(x[2] for x in rows) / len(rows),
                "successes": sum(x[2] for x in rows),
                "failures": dict(Counter(x[3] for x in rows if not x[2])),
                "mean_episode_s": sum(x[4] for x in rows) / len(rows),
            }
        rates = [v["success_rate"] for v in per_task.values()]
        out["robots"][r] = {"tasks": per_task, "mean_success_rate": sum(rates) / len(rates),
                            "min_success_rate": min(rates)}
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
