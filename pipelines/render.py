"""Offscreen rendering of the scene camera, set up for throughput.

`mujoco.Renderer` returns upright images (row 0 is the top of the picture), so no flip is needed
anywhere in this project. Multisampling is off in the model (`scene.py`); shadows, reflections,
skybox and fog are off here unless asked for.
"""

from __future__ import annotations

import mujoco
import numpy as np

from pipelines.camera import WRIST_CAMERA, CameraSpec
from pipelines.scene import HIDDEN_GROUP


def apply_camera(model: mujoco.MjModel, data: mujoco.MjData, camera_id: int, spec: CameraSpec) -> None:
    """Move the scene camera to `spec`'s (first view's) pose and field of view (and update its world
    pose). A twin camera's other view is applied by `FrameRenderer.render` of a renderer set up by
    `FrameRenderer.for_camera`."""
    view = spec.views()[0]
    _set_pose(model, data, camera_id, (view.position(), view.quat_wxyz(), view.fovy))


def _set_pose(model: mujoco.MjModel, data: mujoco.MjData, camera_id: int, pose: tuple) -> None:
    """The scene camera at `pose` = (position (3,), quaternion wxyz (4,), fovy deg)."""
    model.cam_pos[camera_id], model.cam_quat[camera_id], model.cam_fovy[camera_id] = pose
    mujoco.mj_camlight(model, data)


class FrameRenderer:
    """Renders `(height, width, 3)` uint8 RGB frames from the scene camera (`width x height` is one
    view's size: a twin camera's frame is `views` of them stacked, see `for_camera`)."""

    def __init__(self, model: mujoco.MjModel, camera_id: int, width: int, height: int, quality: bool = False):
        self.model = model
        self.camera_id = camera_id
        self._poses: list[tuple] = []   # > 1 view: each fixed view's camera pose, drawn in turn (`for_camera`)
        self._wrist: int | None = None  # the eye-in-hand camera's id when the frame ends with the wrist view
        self.renderer = mujoco.Renderer(model, height=height, width=width)
        # robosuite's collision geoms were moved to HIDDEN_GROUP by scene.py; everything else shows.
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = 1
        self.option.geomgroup[HIDDEN_GROUP] = 0
        self.option.sitegroup[:] = 0
        flags = self.renderer.scene.flags
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX, mujoco.mjtRndFlag.mjRND_FOG):
            flags[flag] = bool(quality)

    def for_camera(self, camera: CameraSpec) -> "FrameRenderer":
        """Set up for `camera`'s views (this renderer must be of one view's size); returns self."""
        views = camera.views()
        if (views[0].width, views[0].height) != (self.renderer.width, self.renderer.height):
            raise ValueError(f"a {self.renderer.width}x{self.renderer.height} renderer cannot draw views of "
                             f"{views[0].width}x{views[0].height}")
        self._poses = [(v.position(), v.quat_wxyz(), v.fovy) for v in views] if camera.n_views > 1 else []
        self._wrist = None
        if camera.wrist:
            self._wrist = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, WRIST_CAMERA)
            if self._wrist < 0:
                raise ValueError(f"this scene's arm has no eye-in-hand camera {WRIST_CAMERA!r} for camera.wrist")
        return self

    def render(self, data: mujoco.MjData, out: np.ndarray | None = None) -> np.ndarray:
        if not self._poses:
            self.renderer.update_scene(data, camera=self.camera_id, scene_option=self.option)
            return self.renderer.render(out=out)
        h = self.renderer.height
        if out is None:
            out = np.empty((h * (len(self._poses) + (self._wrist is not None)), self.renderer.width, 3), dtype=np.uint8)
        if self._wrist is not None:                    # the last slot: the hand's own camera, where the hand is now
            self.renderer.update_scene(data, camera=self._wrist, scene_option=self.option)
            self.renderer.render(out=out[len(self._poses) * h:(len(self._poses) + 1) * h])
        for k in reversed(range(len(self._poses))):   # bottom view first: the first view's pose is left applied
            _set_pose(self.model, data, self.camera_id, self._poses[k])
            self.renderer.update_scene(data, camera=self.camera_id, scene_option=self.option)
            self.renderer.render(out=out[k * h:(k + 1) * h])
        return out

    def close(self) -> None:
        """Free the GL context. EGL teardown can fail (e.g. after another context was released);
        the renderer is then disarmed so that `Renderer.__del__` does not retry and print errors."""
        r = self.renderer
        ctx = getattr(r, "_gl_context", None)
        try:
            if ctx is not None:
                ctx.make_current()
            r.close()
        except Exception:  # noqa: BLE001 - teardown only
            pass
        finally:  # whatever happened, leave nothing for Renderer.__del__ to free again
            r._gl_context = None
            r._mjr_context = None
            if ctx is not None:
                ctx._context = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
