"""The calibrated tool frame of a gripper: what "the same TCP pose" means across grippers.

robosuite's grip site (`Scene.tcp_site`) sits at a gripper-specific depth between the fingers (the
fingertips reach 9 mm beyond it on the Panda, 14 mm on the Sawyer, 18-24 mm on the Robotiq and Jaco
hands) and its axes follow each gripper's model. The *tool frame* fixes both:

* origin on the approach axis, `GRASP_DEPTH` above the closed fingertips, so that two grippers at
  the same tool pose pinch an object at the same height and touch a surface at the same depth;
* axes canonical: z along the approach direction, y along the finger-closing direction, taken from
  the arm's home grasp orientation (every arm's home grasp closes its fingers along world y).

`T_tool = T_site @ T_offset`, with `T_offset` constant per gripper (a rigid transform in the site
frame). Poses are 7-vectors: position (m, world) then quaternion wxyz.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

GRASP_DEPTH = 0.01  # m above the closed fingertips, along the approach axis (the Panda's own grip site: 9 mm)
# The canonical tool axes at the home grasp, in the world frame: x forward, y = closing axis, z down.
CANONICAL_HOME = np.diag([1.0, -1.0, -1.0])


def _rot(quat_wxyz) -> Rotation:
    """Rotation(s) from wxyz quaternion(s) (..., 4)."""
    return Rotation.from_quat(np.asarray(quat_wxyz, dtype=np.float64), scalar_first=True)


def _wxyz(rot: Rotation) -> np.ndarray:
    """wxyz quaternion(s) of a rotation (stack)."""
    return rot.as_quat(scalar_first=True)


@dataclass(frozen=True)
class ToolFrame:
    """Rigid offset from a gripper's grip site to its tool frame, in the site frame.

    `pos` (m) and `quat` (wxyz) such that tool = site * offset.
    """

    robot: str
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]

    def site_to_tool(self, poses: np.ndarray) -> np.ndarray:
        """Grip-site poses (..., 7) -> tool poses (..., 7)."""
        poses = np.asarray(poses, dtype=np.float64)
        flat = poses.reshape(-1, 7)
        R = _rot(flat[:, 3:])
        pos = flat[:, :3] + R.apply(self.pos)
        quat = _wxyz(R * _rot(self.quat))
        return np.concatenate([pos, quat], axis=1).reshape(poses.shape)

    def tool_to_site(self, poses: np.ndarray) -> np.ndarray:
        """Tool poses (..., 7) -> grip-site poses (..., 7)."""
        poses = np.asarray(poses, dtype=np.float64)
        flat = poses.reshape(-1, 7)
        R_site = _rot(flat[:, 3:]) * _rot(self.quat).inv()
        pos = flat[:, :3] - R_site.apply(self.pos)
        return np.concatenate([pos, _wxyz(R_site)], axis=1).reshape(poses.shape)

    def to_attrs(self) -> dict:
        return {"robot": self.robot, "pos": list(self.pos), "quat": list(self.quat), "grasp_depth": GRASP_DEPTH}


_MEASURED: dict[str, ToolFrame] = {}  # per robot name: the hand does not depend on the task


def measured_tool_frame(robot: str) -> ToolFrame | None:
    """The tool frame of `robot` if this process has measured it already."""
    return _MEASURED.get(robot)


def tool_frame(sim) -> ToolFrame:
    """Measure the tool frame of `sim`'s gripper (cached per robot for the process): fingertip reach
    from the closed hand's collision geometry, axes from the arm's home grasp orientation."""
    from pipelines.tasks.base import home_down_rotation
    from pipelines.tasks.common import tip_offset

    cached = _MEASURED.get(sim.scene.robot.name)
    if cached is not None:
        return cached
    depth = tip_offset(sim, closed=True) - GRASP_DEPTH
    R_site_home = home_down_rotation(sim)  # world rotation of the grip site at the home grasp
    R_off = Rotation.from_matrix(R_site_home.T @ CANONICAL_HOME)
    tf = ToolFrame(sim.scene.robot.name, (0.0, 0.0, float(depth)), tuple(float(v) for v in _wxyz(R_off)))
    _MEASURED[sim.scene.robot.name] = tf
    return tf


def pose_error(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error (mm) and rotation error (deg) between pose arrays (..., 7)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    pos = np.linalg.norm(a[..., :3] - b[..., :3], axis=-1) * 1000.0
    dot = np.abs(np.sum(a[..., 3:] * b[..., 3:], axis=-1) /
                 (np.linalg.norm(a[..., 3:], axis=-1) * np.linalg.norm(b[..., 3:], axis=-1)))
    rot = np.degrees(2 * np.arccos(np.clip(dot, 0.0, 1.0)))
    return pos, rot
