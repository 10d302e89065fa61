"""Retargeting benchmark: replay success, TCP tracking error, IK time and throughput per source arm.

    .venv/bin/python benchmarks/bench_retarget.py --episodes 10 --src sawyer --workers 2
    .venv/bin/python benchmarks/bench_retarget.py --episodes 4 --src ur5e --src iiwa --tasks pick_and_lift,push_button

In one run it
  1. generates a target store (panda by default) of `--episodes` episodes per task;
  2. retargets it to every `--src` arm (`pipelines.retarget.stage.retarget`), and reports per arm
     and task: replay success rate, TCP position error (median / p95 / max, mm) and rotation
     error (deg) over all frames of the paired episodes, IK time per pose (median, ms) and
     episodes/min;
  3. measures the baselines on the same machine in the same run: the planner's full IK solve
     (`IKSolver.solve` from the arm's home, what a naive per-pose replay would cost) against the
     tracker's warm-started step, and generation episodes/min against retargeting episodes/min.

Prints one JSON object (also written to --out/bench_retarget.json).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from pipelines.camera import CameraSpec  # noqa: E402
from pipelines.generate import GenerateConfig, generate  # noqa: E402
from pipelines.retarget.stage import RetargetConfig, retarget  # noqa: E402
from pipelines.tasks import all_tasks  # noqa: E402


def full_ik_ms(store_path: str, source: str, n: int = 200) -> float:
    """Median time of the planner's IK from home (150 iterations max) on poses of the store."""
    from pipelines.ik import IKSolver
    from pipelines.planner.plan import Pose
    from pipelines.scene import build_scene
    from pipelines.sim import Sim
    from pipelines.store import EpisodeStore
    from pipelines.tasks import get_task

    store = EpisodeStore.open(store_path)
    meta = store.meta_table()
    scene = build_scene(source, get_task(str(meta["task"][0])), int(meta["variation"][0]))
    sim = Sim(scene)
    sim.reset_home()
    ik = IKSolver(scene)
    poses = store.frames("eef_pose")[:: max(1, store.n_frames // n)][:n].astype(np.float64)
    times = []
    for p in poses:
        t0 = time.perf_counter()
        ik.solve(Pose(p[:3], p[3:]), scene.home_qpos, sim.data.qpos)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=10, help="target episodes per task")
    ap.add_argument("--tasks", default="all", help="comma-separated task names, or 'all'")
    ap.add_argument("--src", action="append", help="source arm (repeat); default sawyer")
    ap.add_argument("--tgt", default="panda")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--size", type=int, default=64, help="image size (px); rendering is not what is measured")
    ap.add_argument("--out", default=None, help="directory for the stores and the JSON (default: a temp dir)")
    args = ap.parse_args()
    tasks = list(all_tasks()) if args.tasks == "all" else args.tasks.split(",")
    sources = args.src or ["sawyer"]
    out = args.out or tempfile.mkdtemp(prefix="bench_retarget_")
    os.makedirs(out, exist_ok=True)

    target = os.path.join(out, f"{args.tgt}.zarr")
    t0 = time.perf_counter()
    gen = generate(GenerateConfig(robot=args.tgt, tasks=tasks, episodes=args.episodes,
                                  camera=CameraSpec(width=args.size, height=args.size)),
                   target, workers=args.workers)
    gen_wall = time.perf_counter() - t0
    gen_rate = sum(gen.written.values()) / max(gen.wall_s, 1e-9) * 60
    result = {"target": args.tgt, "episodes_per_task": args.episodes, "tasks": tasks, "workers": args.workers,
              "generation": {"episodes_per_min": gen_rate, "wall_s": gen_wall, "written": gen.written}, "sources": {}}
    for src in sources:
        summary = retarget(RetargetConfig(source=src), target, os.path.join(out, f"{src}.zarr"),
                           os.path.join(out, f"{src}_pairs.zarr"), workers=args.workers, overwrite=True).to_dict()
        per_task = {}
        for t in tasks:
            tried = summary["attempted"].get(t, 0)
            per_task[t] = {"tried": tried, "paired": summary["paired"].get(t, 0),
                           "success_rate": summary["paired"].get(t, 0) / tried if tried else None,
                           "excluded": summary["excluded"].get(t, {}), **summary["tracking"].get(t, {})}
        ik_full = full_ik_ms(target, src)
        ik_track = float(np.median([v["ik_ms_median"] for v in per_task.values() if "ik_ms_median" in v]))
        result["sources"][src] = {
            "replay_success": summary["replay_success"], "episodes_per_min": summary["episodes_per_min"],
            "per_task": per_task, "ik_ms_tracker": ik_track, "ik_ms_full_solve_baseline": ik_full,
            "ik_speedup_vs_full_solve": ik_full / ik_track if ik_track else None,
            "throughput_vs_generation": summary["episodes_per_min"] / gen_rate if gen_rate else None,
        }
        print(json.dumps({src: {k: v for k, v in result["sources"][src].items() if k != "per_task"}}), flush=True)
    with open(os.path.join(out, "bench_retarget.json"), "w") as f:
        json.dump(result, f, indent=2)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
