"""Generation benchmark: rendered frames/s and episodes/min, against a bare `mujoco.Renderer` loop.

    .venv/bin/python benchmarks/bench_generate.py --episodes 6 --size 128

In one run, on the same scene (pick_and_lift, panda) and resolution, it measures
  1. bare renderer: `mujoco.Renderer(model, H, W)` with default settings, update_scene + render
     on a fixed state (the baseline);
  2. our render path: the re-render stage's loop (restore stored state + FrameRenderer);
  3. generation with 1 worker and with 2 workers (plan + physics + rendering + store writes);
and prints JSON with the ratios render/bare and generation/bare, and the 1 -> 2 worker speed-up.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from pipelines.camera import CameraSpec  # noqa: E402
from pipelines.episode import reset_scene  # noqa: E402
from pipelines.generate import GenerateConfig, generate  # noqa: E402
from pipelines.render import FrameRenderer, apply_camera  # noqa: E402
from pipelines.scene import build_scene  # noqa: E402
from pipelines.sim import Sim  # noqa: E402
from pipelines.tasks import get_task  # noqa: E402


def bare_renderer_fps(task: str, size: int, frames: int) -> float:
    scene = build_scene("panda", get_task(task), 0)
    sim = Sim(scene)
    reset_scene(sim, get_task(task), 0, 0)
    apply_camera(scene.model, sim.data, scene.camera, CameraSpec(width=size, height=size))
    r = mujoco.Renderer(scene.model, size, size)
    for _ in range(5):
        r.update_scene(sim.data, camera=scene.camera)
        r.render()
    t0 = time.perf_counter()
    for _ in range(frames):
        r.update_scene(sim.data, camera=scene.camera)
        r.render()
    return frames / (time.perf_counter() - t0)


def our_render_fps(store_path: str, size: int) -> float:
    from pipelines.store import EpisodeStore

    store = EpisodeStore.open(store_path)
    meta = store.meta_table()
    scene = build_scene("panda", get_task(str(meta["task"][0])), int(meta["variation"][0]))
    sim = Sim(scene)
    apply_camera(scene.model, sim.data, scene.camera, CameraSpec(width=size, height=size))
    states = store.frames("sim_state", 0, store.n_frames)
    renderer = FrameRenderer(scene.model, scene.camera, size, size)
    buf = np.empty((size, size, 3), np.uint8)
    t0 = time.perf_counter()
    for flat in states:
        sim.set_state(flat)
        renderer.render(sim.data, out=buf)
    return len(states) / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="pick_and_lift")
    p.add_argument("--episodes", type=int, default=6)
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--bare-frames", type=int, default=300)
    a = p.parse_args()
    tmp = tempfile.mkdtemp(prefix="djepa_bench_")
    try:
        bare = bare_renderer_fps(a.task, a.size, a.bare_frames)
        runs = {}
        for workers in (1, 2):
            cfg = GenerateConfig(robot="panda", tasks=[a.task], episodes=a.episodes,
                                 camera=CameraSpec(width=a.size, height=a.size))
            path = os.path.join(tmp, f"w{workers}.zarr")
            s = generate(cfg, path, workers=workers).to_dict()
            runs[workers] = {"frames": s["frames_written"], "wall_s": s["wall_s"], "frames_per_s": s["frames_per_s"],
                             "episodes_per_min": s["episodes_per_min"],
                             "episodes_per_min_per_worker": s["episodes_per_min"] / workers,
                             "attempts": s["attempts"]}
        ours = our_render_fps(os.path.join(tmp, "w1.zarr"), a.size)
        bare_after = bare_renderer_fps(a.task, a.size, a.bare_frames)  # the machine is noisy: measure twice
        bare_mean = 0.5 * (bare + bare_after)
        out = {
            "task": a.task, "size": a.size, "episodes": a.episodes,
            "bare_renderer_fps": bare_mean,
            "render_stage_fps": ours,
            "render_stage_over_bare": ours / bare_mean,
            "generation": runs,
            "generation_fps_over_bare": runs[1]["frames_per_s"] / bare_mean,
            "speedup_1_to_2_workers": runs[2]["frames_per_s"] / runs[1]["frames_per_s"],
        }
        json.dump(out, sys.stdout, indent=2)
        sys.stdout.write("\n")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
