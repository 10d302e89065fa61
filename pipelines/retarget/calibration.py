"""The calibrated tool frame of a gripper: what "the same TCP pose" means across grippers.

The origin is robosuite's grip site (`Scene.tcp_site`), the grasp point between the fingers that
robosuite places per gripper; the axes are made canonical: z along the approach direction, y along
the finger-closing direction, x completing a right-handed frame, taken from the arm's home grasp
orientation (every arm's home grasp closes its fingers along world y). So two grippers at the same
tool pose hold an object at the same place between their fingers, whatever each model's site axes.

Why not align the fingertips instead: the fingertips reach 9 mm beyond the grip site on the Panda,
14 mm on the Sawyer and 18-24 mm on the Robotiq and Jaco hands. A tool origin a fixed distance above
the tips was tried first: the long-finger hands then pinch small objects with the last centimetre of
their pads and drop them in transit (IIWA: basketball, phone, rubbish replays failed; 18/18 on those
six tasks with the grip site). Pushes are unaffected: the deeper tips of those hands press a button
or a drawer front a little further, and contact stops them. The tip depth is recorded (`tip_depth`).

`T_tool = T_site @ T_offset`, with `T_offset` a constant rotation per gripper. Poses are 7-vectors:
position (m, world) then quaternion wxyz.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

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
    tip_depth: float = 0.0  # m the closed fingertips reach beyond the origin along the approach axis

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
        return {"robot": self.robot, "pos": list(self.pos), "quat": list(self.quat), "tip_depth": self.tip_depth}


_MEASURED: dict[str, ToolFrame] = {}  # per robot name: the hand does not depend on the task


def measured_tool_frame(robot: str) -> ToolFrame | None:
    """The tool frame of `robot` if this process has measured it already."""
    return _MEASURED.get(robot)


def tool_frame(sim) -> ToolFrame:
    """Measure the tool frame of `sim`'s gripper (cached per robot for the process): axes from the
    arm's home grasp orientation, fingertip reach from the closed hand's collision geometry."""
    from pipelines.tasks.base import home_down_rotation
    from pipelines.tasks.common import tip_offset

    cached = _MEASURED.get(sim.scene.robot.name)
    if cached is not None:
        return cached
    R_site_home = home_down_rotation(sim)  # world rotation of the grip site at the home grasp
    R_off = Rotation.from_matrix(R_site_home.T @ CANONICAL_HOME)
    tf = ToolFrame(sim.scene.robot.name, (0.0, 0.0, 0.0), tuple(float(v) for v in _wxyz(R_off)),
                   float(tip_offset(sim, closed=True)))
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
