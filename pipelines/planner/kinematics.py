"""Kinematic queries on a scratch copy of the scene: TCP forward kinematics and collision checks.

Joint angles in rad; poses in the world frame (m, rotation matrices). The scratch data never touches
the simulator's own `MjData`, so the planner can query freely while the simulation runs.
"""

from __future__ import annotations

import mujoco
import numpy as np

from pipelines.scene import Scene


class Kinematics:
    """FK and collision checking for the arm of `scene`, other bodies frozen at a snapshot."""

    def __init__(self, scene: Scene, qpos: np.ndarray | None = None):
        self.scene = scene
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        self.data.qpos[:] = qpos if qpos is not None else self.model.qpos0
        self.data.qpos[scene.arm_qpos] = scene.home_qpos if qpos is None else qpos[scene.arm_qpos]
        self.checked_geoms = self._arm_and_gripper_geoms()
        self.allowed: set[int] = set()

    def snapshot(self, qpos: np.ndarray, mocap_pos: np.ndarray | None = None, mocap_quat: np.ndarray | None = None) -> None:
        """Freeze the non-arm state (objects, gripper, articulated parts, mocap bodies) at `qpos`."""
        self.data.qpos[:] = qpos
        if mocap_pos is not None:
            self.data.mocap_pos[:] = mocap_pos
            self.data.mocap_quat[:] = mocap_quat

    def allow(self, geoms) -> None:
        """Geoms the arm may touch (the object being pushed or held); replaces the previous set."""
        self.allowed = set(int(g) for g in geoms)

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP position (3,) and rotation (3, 3) at arm configuration `q`."""
        self.data.qpos[self.scene.arm_qpos] = q
        mujoco.mj_kinematics(self.model, self.data)
        sid = self.scene.tcp_site
        return self.data.site_xpos[sid].copy(), self.data.site_xmat[sid].reshape(3, 3).copy()

    def in_collision(self, q: np.ndarray, depth: float = 1e-4) -> bool:
        """True if an arm or gripper geom penetrates (deeper than `depth` m) anything that is not
        the robot or allowed."""
        self.data.qpos[self.scene.arm_qpos] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_collision(self.model, self.data)
        robot = self._robot_geom_set
        for c in self.data.contact[: self.data.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            a, b = g1 in self.checked_geoms, g2 in self.checked_geoms
            if a == b:
                continue  # neither is the arm, or both are (self contacts are filtered by MuJoCo)
            other = g2 if a else g1
            if other in robot or other in self.allowed:
                continue
            if c.dist < -depth:
                return True
        return False

    def segment_free(self, q0: np.ndarray, q1: np.ndarray, resolution: float = 0.02) -> bool:
        """True if the straight joint-space segment q0 -> q1 is collision-free (checked every
        `resolution` rad of the largest joint motion)."""
        n = max(2, int(np.ceil(np.abs(q1 - q0).max() / resolution)) + 1)
        return not any(self.in_collision(q0 + t * (q1 - q0)) for t in np.linspace(0.0, 1.0, n))

    def _arm_and_gripper_geoms(self) -> set[int]:
        names = ("robot0_", "gripper0_")
        out = set()
        for g in self.scene.robot_geoms:
            body = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, self.model.geom_bodyid[g]) or ""
            if body.startswith(names) and body != "robot0_base":
                out.add(int(g))
        self._robot_geom_set = set(int(g) for g in self.scene.robot_geoms)
        return out


def tcp_rotation_at(scene: Scene, q: np.ndarray) -> np.ndarray:
    """TCP rotation matrix at arm configuration `q` (other joints at their defaults)."""
    return Kinematics(scene).fk(q)[1]
