"""What the frame's latents see of the tool's motion, per camera view and direction (issue 15).

One view cannot tell how far along its own ray a point is, and a planner whose energy is a distance
between frames' latents cannot steer what the latents do not see. This measures it in the simulator:
in a store's demo scenes the target arm is driven along the recorded tool positions to a frame near
the demo's end (`frames_from_end` before it: above the button, at the drawer, over the cube), then
moved `offset` mm along each view's ray (from the look-at toward the camera), across it (horizontal)
and up in its picture (perpendicular to both), and along the demo's own `approach` (from that frame
to the demo's last tool position: the motion the planner still has to make, the same world direction
whatever the camera, so cameras compare on it), and the frame's embedding is compared with the
unmoved one's (mean |.|: the planner's `l1` distance). A view that sees its ray at a small fraction
of "across" leaves the planner blind along that direction. Per task it also reports how much of the
demos' last-third tool motion lies along each view's ray (`last_third_along_ray`, from the recorded
states: the share of the final centimetres the view is blind to). And whether the latents see the
gripper itself (`gripper`): at the frame before the demo first shuts its gripper (at the cube, for a
grasp; the probe frame above when a demo never shuts it), the frame after toggling the gripper for
`GRIP_PERIODS` recorded-frame periods without moving (`toggle`) against the unmoved frame, beside
the same periods held (`hold`: what settling alone changes); `gripper_over_across` compares the
toggle with the largest offset across the first view's ray.

`embed` maps an RGB frame (H, W, 3) uint8 to an array: the encoder's latents (`encoder_embed`), or
the pixels themselves (`pixel_embed`, no model). World frame, metres; the report in mm.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pipelines.actions import SHUT
from pipelines.camera import CameraSpec

GRIP_PERIODS = 2  # recorded-frame periods the gripper probe waits after toggling (a close takes 0.4-0.6 s)


def view_directions(camera: CameraSpec) -> dict[str, np.ndarray]:
    """Unit directions per view `v` of `camera` (world frame): `v<i>_ray` (look-at toward the camera),
    `v<i>_across` (horizontal, perpendicular to the ray), `v<i>_up` (perpendicular to both, +z side)."""
    out = {}
    for i, view in enumerate(camera.views()):
        ray = view.ray()
        across = np.cross([0.0, 0.0, 1.0], ray)
        across /= np.linalg.norm(across)
        up = np.cross(ray, across)
        up *= np.sign(up[2]) / np.linalg.norm(up)
        out.update({f"v{i}_ray": ray, f"v{i}_across": across, f"v{i}_up": up})
    return out


def pixel_embed(rgb: np.ndarray) -> np.ndarray:
    return rgb.astype(np.float32) / 255.0


def encoder_embed(encoder) -> Callable[[np.ndarray], np.ndarray]:
    """The frozen encoder's normalised patch latents of one frame (the planner's `z_t`)."""
    import torch

    def embed(rgb: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return encoder.latents(torch.from_numpy(np.ascontiguousarray(rgb))[None, None])[0, 0].numpy()

    return embed


def view_sensitivity(store_path: str, embed: Callable[[np.ndarray], np.ndarray], *, tasks: list[str] | None = None,
                     episodes: int = 5, offsets_mm: tuple[float, ...] = (10.0, 20.0, 40.0), frames_from_end: int = 3,
                     camera: CameraSpec | None = None, progress: Callable[[int, int], None] | None = None) -> dict:
    """Latent change per direction and offset over the first `episodes` demos of each task of the
    store (default: every task with demos), seen through `camera` (default: the store's; another
    one compares cameras on the same scenes). See the module docstring. Raises `StoreError` / `ValueError`
    naming the problem (no demos, a task the store lacks, a store without states to drive to)."""
    from demojepa.config import ImitateConfig
    from demojepa.target_arm import TargetArm
    from pipelines.episode import SceneCache
    from pipelines.store import EpisodeStore, StoreError

    if episodes < 1 or not offsets_mm or min(offsets_mm) <= 0 or frames_from_end < 0:
        raise ValueError("need episodes >= 1, offsets > 0 mm and frames_from_end >= 0")
    store = EpisodeStore.open(store_path)
    try:
        attrs = store.attrs
        if "camera" not in attrs or "state" not in store.keys:
            raise StoreError(f"{store_path} has no recorded camera and tool states to drive the arm along")
        camera = camera or CameraSpec.from_attrs(attrs["camera"])
        meta, kinds = store.meta_table(), store.kinds()
        names = [str(t) for t in meta["task"]]
        demo_tasks = sorted({t for t, k in zip(names, kinds) if k == "demo"})
        tasks = list(tasks) if tasks else demo_tasks
        missing = [t for t in tasks if t not in demo_tasks]
        if missing:
            raise StoreError(f"no demos of {', '.join(missing)} in {store_path} (it has: {', '.join(demo_tasks) or 'none'})")
        chosen = [(t, [e for e in range(store.n_episodes) if names[e] == t and kinds[e] == "demo"][:episodes])
                  for t in tasks]
        dirs = view_directions(camera)
        cfg, cache = ImitateConfig(command="measured"), SceneCache()   # servoing to a measured target
        fps, jitter = int(attrs["fps"]), float(attrs.get("config", {}).get("camera_jitter", 0.0))
        total, done = sum(len(eps) for _, eps in chosen), 0
        per_task = {}
        for task, eps in chosen:
            names = [*dirs, "approach"]
            rows = {name: {o: [] for o in offsets_mm} for name in names}
            moved = {name: {o: [] for o in offsets_mm} for name in names}
            last_third = []   # the demos' recorded tool steps over their last third (m, world)
            grip = {"toggle": [], "hold": []}
            for ep in eps:
                sl = store.episode_slice(ep)
                S = store.frames("state", sl.start, sl.stop)
                steps = np.diff(S[:, :3], axis=0)
                last_third.append(steps[len(steps) * 2 // 3:])
                arm = TargetArm(attrs["robot"], task, int(meta["variation"][ep]), int(meta["seed"][ep]), fps=fps,
                                camera=camera, camera_jitter=jitter, cfg=cfg, cache=cache)
                probe_at = max(1, len(S) - frames_from_end) - 1
                shut = np.flatnonzero(S[:, 6] >= SHUT)
                grip_at = min(int(shut[0]) - 1, probe_at) if len(shut) else probe_at
                if grip_at < 1:
                    _gripper_probe(arm, embed, grip)
                for k in range(1, probe_at + 1):
                    _servo(arm, S[k, :3], steps=1)
                    if k == grip_at:
                        _gripper_probe(arm, embed, grip)
                rgb0, s0 = arm.observe()
                z0, saved = embed(rgb0), arm.sim.get_state()
                rest = S[-1, :3] - s0[:3]   # what is left of the demo's motion (a still end: straight up)
                approach = rest / np.linalg.norm(rest) if np.linalg.norm(rest) > 1e-3 else np.array([0.0, 0.0, 1.0])
                for name, v in {**dirs, "approach": approach}.items():
                    for o in offsets_mm:
                        arm.sim.set_state(saved)
                        _servo(arm, s0[:3] + o / 1000.0 * v, steps=3)
                        rgb, s = arm.observe()
                        rows[name][o].append(float(np.abs(embed(rgb) - z0).mean()))
                        moved[name][o].append(float(np.linalg.norm(s[:3] - s0[:3]) * 1000.0))
                done += 1
                if progress:
                    progress(done, total)
            per_task[task] = {
                "episodes": [int(e) for e in eps],
                "change": {name: {f"{o:g}": float(np.median(r[o])) for o in offsets_mm} for name, r in rows.items()},
                "moved_mm": {name: {f"{o:g}": float(np.median(m[o])) for o in offsets_mm} for name, m in moved.items()},
                "last_third_along_ray": ray_share(np.concatenate(last_third), camera),
                "gripper": {name: float(np.median(v)) for name, v in grip.items()},
            }
    finally:
        store.close()
    top = f"{max(offsets_mm):g}"

    def median(name: str) -> float:
        return float(np.median([r["change"][name][top] for r in per_task.values()]))

    ratios = {f"v{i}": median(f"v{i}_ray") / max(median(f"v{i}_across"), 1e-12) for i in range(len(camera.views()))}
    return {"store": str(store_path), "camera": camera.as_dict(), "views": camera.n_views,
            "offsets_mm": list(offsets_mm), "frames_from_end": frames_from_end,
            "directions": {k: v.round(4).tolist() for k, v in dirs.items()}, "tasks": per_task,
            "ray_over_across": ratios, "approach_change": median("approach"),
            "gripper_over_across": float(np.median([r["gripper"]["toggle"] for r in per_task.values()]))
            / max(median("v0_across"), 1e-12)}


def _gripper_probe(arm, embed: Callable[[np.ndarray], np.ndarray], out: dict[str, list]) -> None:
    """Append to `out` the latent change of toggling the gripper (close when open, else open) for
    GRIP_PERIODS periods in place (`toggle`), and of holding it as long (`hold`); the arm, its latch
    and the scene are left as they were."""

    rgb0, s0 = arm.observe()
    z0, saved, latch = embed(rgb0), arm.sim.get_state(), arm.gripper
    for name, dg in (("hold", 0.0), ("toggle", 1.0 if s0[6] < SHUT else -1.0)):
        arm.sim.set_state(saved)
        arm.gripper = latch
        for _ in range(GRIP_PERIODS):
            arm.execute(np.r_[np.zeros(6), dg])
        out[name].append(float(np.abs(embed(arm.observe()[0]) - z0).mean()))
    arm.sim.set_state(saved)
    arm.gripper = latch


def ray_share(steps: np.ndarray, camera: CameraSpec) -> dict[str, float]:
    """Per view `v<i>`, the fraction of the tool steps' squared motion (n, 3) that lies along the
    view's ray: the part of that motion the view cannot see (0 = all across it, 1 = all along it)."""
    total = max(float((steps ** 2).sum()), 1e-18)
    return {f"v{i}": float(((steps @ view.ray()) ** 2).sum()) / total for i, view in enumerate(camera.views())}


def _servo(arm, target: np.ndarray, steps: int) -> None:
    """Move the tool toward `target` (m) in up to `steps` recorded-frame periods (translation only)."""
    for _ in range(steps):
        a = np.zeros(7)
        a[:3] = np.clip(target - arm.state()[:3], -0.05, 0.05)
        arm.execute(a)
