"""Inverse kinematics of the tool-centre point with mink (differential IK, QP per iteration).

Targets are TCP poses in the world frame (m, quaternion wxyz). Only the arm joints are solved for;
every other joint of the scene is held at the snapshot given to the solver.
"""

from __future__ import annotations

import mink
import numpy as np

from pipelines.planner.plan import Pose
from pipelines.scene import Scene

SOLVER = "daqp"


class IKSolver:
    """Iterative TCP pose IK for one scene, warm-started from a given configuration."""

    def __init__(self, scene: Scene, posture_cost: float = 1e-3, orientation_cost: float = 1.0):
        self.scene = scene
        self.model = scene.model
        self.configuration = mink.Configuration(self.model)
        self.frame_task = mink.FrameTask(
            frame_name="gripper0_right_grip_site",
            frame_type="site",
            position_cost=1.0,
            orientation_cost=orientation_cost,
            lm_damping=1e-3,
        )
        self.posture_task = mink.PostureTask(self.model, cost=posture_cost)
        self.limits = [mink.ConfigurationLimit(self.model)]
        # Only arm dofs move: everything else gets a zero-velocity equality via a huge damping.
        self._frozen = np.ones(self.model.nv, dtype=bool)
        self._frozen[scene.arm_dof] = False

    def solve(
        self,
        target: Pose,
        q_init: np.ndarray,
        qpos: np.ndarray,
        *,
        iters: int = 150,
        dt: float = 0.1,
        pos_tol: float = 1e-3,
        rot_tol: float = 1e-2,
        posture: np.ndarray | None = None,
    ) -> np.ndarray | None:
        """Arm configuration (rad) reaching `target` within `pos_tol` m / `rot_tol` rad, or None.

        `qpos` is the full scene configuration (objects etc.); `q_init` the arm's starting guess;
        `posture` (default: the arm's home) is the weak regulariser pulling the solution.
        """
        s = self.scene
        full = np.array(qpos, dtype=np.float64)
        full[s.arm_qpos] = q_init
        self.configuration.update(full)
        self.frame_task.set_target(mink.SE3.from_rotation_and_translation(
            mink.SO3(wxyz=target.quat), target.pos))
        post = full.copy()
        post[s.arm_qpos] = s.home_qpos if posture is None else posture
        self.posture_task.set_target(post)
        tasks = [self.frame_task, self.posture_task]
        for _ in range(iters):
            err = self.frame_task.compute_error(self.configuration)
            if np.linalg.norm(err[:3]) < pos_tol and np.linalg.norm(err[3:]) < rot_tol:
                return self.configuration.q[s.arm_qpos].copy()
            vel = mink.solve_ik(self.configuration, tasks, dt, SOLVER, damping=1e-3, limits=self.limits)
            vel[self._frozen] = 0.0
            self.configuration.integrate_inplace(vel, dt)
        err = self.frame_task.compute_error(self.configuration)
        if np.linalg.norm(err[:3]) < pos_tol and np.linalg.norm(err[3:]) < rot_tol:
            return self.configuration.q[s.arm_qpos].copy()
        return None


def solve_with_restarts(
    ik: IKSolver,
    target: Pose,
    q_init: np.ndarray,
    qpos: np.ndarray,
    rng: np.random.Generator,
    *,
    restarts: int = 8,
    accept=None,
) -> np.ndarray | None:
    """Try IK from `q_init`, then from random configurations near home; `accept(q)` may veto a
    solution (e.g. one in collision)."""
    lo, hi = ik.scene.arm_limits.T
    lo = np.where(lo < hi, lo, -np.pi)
    hi = np.where(lo < hi, hi, np.pi)
    guesses = [q_init, ik.scene.home_qpos]
    for _ in range(restarts):
        guesses.append(np.clip(ik.scene.home_qpos + rng.normal(0.0, 0.6, size=len(q_init)), lo, hi))
    for guess in guesses:
        q = ik.solve(target, guess, qpos)
        if q is not None and (accept is None or accept(q)):
            return q
    return None

