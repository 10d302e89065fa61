"""Render as its own stage: re-render a store's frames from the stored MuJoCo states.

No re-planning and no physics: each frame's `sim_state` is restored and drawn from the camera
at a new resolution or pose. With the same camera and size, a re-rendered frame equals the frame
recorded live at generation (see tests).
"""

from __future__ import annotations

import time
import numpy as np

from pipelines.camera import CameraSpec
from pipelines.episode import SceneCache
from pipelines.render import apply_camera
from pipelines.sim import Sim


def render_store(
    path: str,
    *,
    size: int | None = None,
    camera: CameraSpec | None = None,
    key: str | None = None,
    progress=None,
) -> dict:
    """Re-render every frame of the store at `path` into data/`key` (default `rgb_<size>`).

    `camera` replaces the store's camera (its pose and fov; per-episode jitter is then dropped);
    by default the store's camera is kept, including each episode's recorded jittered pose, and
    only the resolution changes. Returns a summary with frames/s.
    """
    from pipelines.store import EpisodeStore

    store = EpisodeStore.open(path, mode="a")
    base = CameraSpec.from_attrs(store.attrs["camera"])
    cam = camera or base
    if size is not None:
        cam = cam.resized(size)
    if key is None:
        key = f"rgb_{cam.width}" if cam.height == cam.width else f"rgb_{cam.height}x{cam.width}"
    robot = store.attrs["robot"]
    meta = store.meta_table()
    cache = SceneCache()
    t0 = time.perf_counter()
    with store.array_writer(key, (cam.height, cam.width, 3), np.uint8) as writer:
        for ep in range(store.n_episodes):
            task, variation = str(meta["task"][ep]), int(meta["variation"][ep])
            scene = cache.scene(robot, task, variation)
            sim = Sim(scene)
            sl = store.episode_slice(ep)
            size = int(meta["sim_state_size"][ep]) if "sim_state_size" in meta else None
            states = store.frames("sim_state", sl.start, sl.stop)[:, :size]
            apply_camera(scene.model, sim.data, scene.camera, cam)
            if camera is None and "camera_pose" in store.keys:  # keep each episode's recorded (jittered) pose
                pose = store.frames("camera_pose", sl.start, sl.start + 1)[0]
                scene.model.cam_pos[scene.camera], scene.model.cam_quat[scene.camera] = pose[:3], pose[3:7]
            renderer = cache.renderer(scene, cam.width, cam.height)
            frames = np.empty((len(states), cam.height, cam.width, 3), dtype=np.uint8)
            for k, flat in enumerate(states):
                sim.set_state(flat)
                renderer.render(sim.data, out=frames[k])
            writer.write(frames)
            if progress:
                progress({"episode": ep + 1, "episodes": store.n_episodes, "frames": int(sl.stop)})
    elapsed = time.perf_counter() - t0
    return {"store": str(path), "key": key, "frames": int(store.n_frames), "size": [cam.height, cam.width],
            "wall_s": elapsed, "frames_per_s": store.n_frames / max(elapsed, 1e-9)}

