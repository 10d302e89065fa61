"""Render as its own stage: re-render a store's frames from the stored MuJoCo states.

No re-planning and no physics: each frame's `sim_state` is restored and drawn from the camera
at a new resolution or pose. With the same camera and size, a re-rendered frame equals the frame
recorded live at generation (see tests).

Render owns the image keys it writes and nothing else: the destination is an `rgb_*` key, never the
recorded frames `rgb` or any other array, and a key it wrote before (listed with its camera in the
store attribute `rendered`) is replaced only by another render. Each rendered key's camera is
recorded beside it, so its attributes always describe its pixels.
"""

from __future__ import annotations

import time

import numpy as np

from pipelines.camera import CameraSpec
from pipelines.episode import SceneCache
from pipelines.render import apply_camera
from pipelines.sim import Sim


def render_source(store) -> CameraSpec:
    """The recorded camera of an episode store that can be re-rendered; a StoreError naming what
    is missing otherwise (pairs stores and imported datasets have no MuJoCo states to draw)."""
    from pipelines.store import StoreError

    cam = store.attrs.get("camera") or {}
    if "sim_state" not in store.keys or "width" not in cam or "robot" not in store.attrs:
        raise StoreError(f"{store.path} has no recorded MuJoCo states and camera to render from "
                         f"(render needs an episode store written by `djepa data generate` or `retarget`)")
    return CameraSpec.from_attrs(cam)


def check_render_key(store, key: str) -> None:
    """Refuse a destination that is not render's own: `rgb_*` only, not the recorded `rgb`, and an
    existing key only when an earlier render wrote it."""
    from pipelines.store import StoreError

    if not key.startswith("rgb_"):
        raise StoreError(f"render writes image keys named rgb_<something>, not {key!r}"
                         + (" (the recorded frames)" if key == "rgb" else ""))
    if key in store.keys and key not in store.attrs.get("rendered", {}):
        raise StoreError(f"data/{key} exists and was not written by render; choose another --key")


def render_store(
    path: str,
    *,
    size: int | None = None,
    camera: CameraSpec | None = None,
    fovy: float | None = None,
    key: str | None = None,
    progress=None,
) -> dict:
    """Re-render every frame of the store at `path` into data/`key` (default `rgb_<size>`).

    `camera` replaces the store's camera (its pose and fov; per-episode jitter is then dropped), and
    so does `fovy` (deg: the store's camera with another field of view); by default the store's
    camera is kept, including each episode's recorded jittered pose, and only the resolution
    changes. Everything is checked before a pixel is written. Returns a summary with frames/s.
    """
    from dataclasses import replace

    from pipelines.store import EpisodeStore, StoreError

    if size is not None:
        CameraSpec(width=size, height=size)   # a size the renderer refuses fails before the store opens
    store = EpisodeStore.open(path, mode="a")
    try:
        base = render_source(store)
        if camera is None and fovy is not None:
            camera = replace(base, fovy=fovy)
        cam = camera or base
        if size is not None:
            cam = cam.resized(size)
        if key is None:
            key = f"rgb_{cam.width}" if cam.height == cam.width else f"rgb_{cam.height}x{cam.width}"
        check_render_key(store, key)
        if camera is None and len(cam.views()) > 1 and float(store.attrs.get("config", {}).get("camera_jitter", 0)):
            raise StoreError("this store's twin camera was jittered per episode and its recorded pose is the "
                             "first view's only: re-render it with --camera (the jitter is then dropped)")
        t0 = time.perf_counter()
        # the key's camera beside its pixels (`camera` stays the recorded frames'): a new key is claimed
        # before any pixel is written (a killed render leaves it claimed, and no array), a re-rendered
        # one gets its new camera when the new array is swapped in
        rendered = {**store.attrs.get("rendered", {}), key: cam.to_attrs()}
        if key not in store.keys:
            store.set_attrs({"rendered": rendered})
        _render_into(store, key, cam, keep_jitter=camera is None, progress=progress)
        store.set_attrs({"rendered": rendered})
        elapsed = time.perf_counter() - t0
    finally:
        store.close()
    return {"store": str(path), "key": key, "frames": int(store.n_frames), "size": [cam.height, cam.width],
            "wall_s": elapsed, "frames_per_s": store.n_frames / max(elapsed, 1e-9)}


def _render_into(store, key: str, cam: CameraSpec, *, keep_jitter: bool, progress) -> None:
    """Draw every stored state from `cam` into a replacement of data/`key` (swapped in at the end)."""
    robot = store.attrs["robot"]
    meta = store.meta_table()
    cache = SceneCache()
    with store.array_writer(key, (cam.height, cam.width, 3), np.uint8) as writer:
        for ep in range(store.n_episodes):
            task, variation = str(meta["task"][ep]), int(meta["variation"][ep])
            scene = cache.scene(robot, task, variation)
            sim = Sim(scene)
            sl = store.episode_slice(ep)
            size = int(meta["sim_state_size"][ep]) if "sim_state_size" in meta else None
            states = store.frames("sim_state", sl.start, sl.stop)[:, :size]
            apply_camera(scene.model, sim.data, scene.camera, cam)
            if keep_jitter and "camera_pose" in store.keys:  # each episode's recorded (jittered) pose
                pose = store.frames("camera_pose", sl.start, sl.start + 1)[0]
                scene.model.cam_pos[scene.camera], scene.model.cam_quat[scene.camera] = pose[:3], pose[3:7]
            renderer = cache.renderer(scene, cam)
            frames = np.empty((len(states), cam.height, cam.width, 3), dtype=np.uint8)
            for k, flat in enumerate(states):
                sim.set_state(flat)
                renderer.render(sim.data, out=frames[k])
            writer.write(frames)
            if progress:
                progress({"episode": ep + 1, "episodes": store.n_episodes, "frames": int(sl.stop)})
