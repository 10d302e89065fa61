"""Inverse kinematics of the arm's grip site with mink (differential IK, one small QP per iteration).

Two solvers share one set-up (`_ArmIK`: a frame task on the grip site, a weak posture task toward a
reference configuration, joint position limits, and only the arm's dofs free to move; every other
joint of the scene is held at the configuration given):

* `IKSolver` (the motion planner's): solve to one pose from a starting guess, up to 150 iterations,
  None when the pose is not reached; `solve_with_restarts` retries from random guesses near home.
* `IKTracker` (cross-embodiment replay's and closed-loop imitation's): follow a sequence of poses at
  the control rate, a few iterations per pose, warm-started from its own previous solution (not
  the measured arm), with joint velocity limits and collision avoidance between the arm links and
  the static scene (table, fixtures). The simulation then tracks its configuration with the arm's
  joint servos, so the physics, not the IK, moves the objects.

Targets are grip-site (TCP) poses in the world frame: position (m) and quaternion wxyz. Units: rad,
rad/s, m.
"""

from __future__ import annotations

import time

import mink
import mujoco
import numpy as np

from pipelines.planner.plan import Pose
from pipelines.scene import Scene

SOLVER = "daqp"
GRIP_SITE = "gripper0_right_grip_site"
JOINT_VEL_LIMIT = 3.0  # rad/s, cap on the tracker's joint velocity per iteration
COLLISION_MARGIN = 0.005  # m kept between arm links and the static scene (tracker)
COLLISION_DETECT = 0.05  # m, distance at which the tracker's collision constraint becomes active


class _ArmIK:
    """The mink set-up both solvers share; `limits` starts with the joint position limits."""

    def __init__(self, scene: Scene, *, posture_cost: float, orientation_cost: float, lm_damping: float):
        self.scene = scene
        self.model = scene.model
        self.configuration = mink.Configuration(self.model)
        self.frame_task = mink.FrameTask(frame_name=GRIP_SITE, frame_type="site", position_cost=1.0,
                                         orientation_cost=orientation_cost, lm_damping=lm_damping)
        self.posture_task = mink.PostureTask(self.model, cost=posture_cost)
        self.limits = [mink.ConfigurationLimit(self.model)]
        # Only arm dofs move: the others' velocities are zeroed after each QP.
        self._frozen = np.ones(self.model.nv, dtype=bool)
        self._frozen[scene.arm_dof] = False

    def _start(self, qpos: np.ndarray, q_arm: np.ndarray, posture: np.ndarray | None = None) -> None:
        """Configuration = the full scene configuration `qpos` with the arm at `q_arm`; posture target
        = the same with the arm at `posture` (default: home)."""
        s = self.scene
        full = np.array(qpos, dtype=np.float64)
        full[s.arm_qpos] = q_arm
        self.configuration.update(full)
        post = full.copy()
        post[s.arm_qpos] = s.home_qpos if posture is None else posture
        self.posture_task.set_target(post)

    def _set_target(self, pos: np.ndarray, quat: np.ndarray) -> None:
        self.frame_task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(wxyz=quat), pos))

    def _error(self) -> tuple[float, float]:
        """(position error m, rotation error rad) of the current configuration to the target."""
        err = self.frame_task.compute_error(self.configuration)
        return float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))

    def _converge(self, iters: int, dt: float, damping: float, pos_tol: float, rot_tol: float) -> tuple[float, float]:
        """Up to `iters` QP iterations toward the target, stopping once within both tolerances;
        returns the final `_error()`."""
        tasks = [self.frame_task, self.posture_task]
        for _ in range(iters):
            pos_err, rot_err = self._error()
            if pos_err < pos_tol and rot_err < rot_tol:
                break
            vel = mink.solve_ik(self.configuration, tasks, dt, SOLVER, damping=damping, limits=self.limits)
            vel[self._frozen] = 0.0
            self.configuration.integrate_inplace(vel, dt)
        return self._error()

    @property
    def q(self) -> np.ndarray:
        """The arm part of the current configuration (rad)."""
        return self.configuration.q[self.scene.arm_qpos].copy()


# ---------------------------------------------------------------------- the planner's solve-to-pose IK
class IKSolver(_ArmIK):
    """Iterative TCP pose IK for one scene, warm-started from a given configuration."""

    def __init__(self, scene: Scene, posture_cost: float = 1e-3, orientation_cost: float = 1.0):
        super().__init__(scene, posture_cost=posture_cost, orientation_cost=orientation_cost, lm_damping=1e-3)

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
        self._start(qpos, q_init, posture)
        self._set_target(target.pos, target.quat)
        pos_err, rot_err = self._converge(iters, dt, 1e-3, pos_tol, rot_tol)
        return self.q if pos_err < pos_tol and rot_err < rot_tol else None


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


# ---------------------------------------------------------------------- the tracker's differential IK
def static_scene_geoms(scene: Scene) -> list[int]:
    """Colliding geoms outside the robot whose body tree holds no free joint (table, cabinets,
    fixtures, hinged lids); objects that can be picked up are excluded."""
    m = scene.model
    robot = set(int(g) for g in scene.robot_geoms)
    free_roots = set()
    for j in range(m.njnt):
        if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            free_roots.add(int(m.body_rootid[m.jnt_bodyid[j]]))
    out = []
    for g in range(m.ngeom):
        if g in robot or (m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0):
            continue
        if int(m.body_rootid[m.geom_bodyid[g]]) in free_roots:
            continue
        out.append(g)
    return out


def arm_link_geoms(scene: Scene) -> list[int]:
    """Colliding geoms of the arm links (the gripper excluded: it is meant to touch things)."""
    m = scene.model
    arm = np.setdiff1d(scene.robot_geoms, scene.gripper_geoms)
    return [int(g) for g in arm if m.geom_contype[g] or m.geom_conaffinity[g]]


class IKTracker(_ArmIK):
    """Follows a sequence of grip-site poses; `step(target)` returns the arm configuration (rad)."""

    def __init__(self, scene: Scene, *, collision: bool = True, posture_cost: float = 1e-3,
                 iters: int = 4, dt: float = 0.05, pos_tol: float = 1e-4, rot_tol: float = 1e-3):
        super().__init__(scene, posture_cost=posture_cost, orientation_cost=1.0, lm_damping=1e-4)
        self.iters, self.dt, self.pos_tol, self.rot_tol = iters, dt, pos_tol, rot_tol
        names = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, int(j)) for j in scene.arm_joints]
        self.limits.append(mink.VelocityLimit(self.model, {n: JOINT_VEL_LIMIT for n in names}))
        if collision:
            links, static = arm_link_geoms(scene), static_scene_geoms(scene)
            if links and static:
                self.limits.append(mink.CollisionAvoidanceLimit(
                    self.model, [(links, static)], minimum_distance_from_collisions=COLLISION_MARGIN,
                    collision_detection_distance=COLLISION_DETECT))
        self.solve_seconds: list[float] = []

    def reset(self, qpos: np.ndarray, q_arm: np.ndarray) -> None:
        """Start from the full scene configuration `qpos` with the arm at `q_arm` (rad)."""
        self._start(qpos, q_arm)

    def step(self, target: np.ndarray, iters: int | None = None) -> tuple[np.ndarray, float, float]:
        """Move toward the grip-site pose `target` (7,); returns (q_arm, position error m, rotation
        error rad) of the configuration reached."""
        t0 = time.perf_counter()
        self._set_target(np.asarray(target[:3], dtype=np.float64), np.asarray(target[3:], dtype=np.float64))
        pos_err, rot_err = self._converge(self.iters if iters is None else iters, self.dt, 1e-4,
                                          self.pos_tol, self.rot_tol)
        self.solve_seconds.append(time.perf_counter() - t0)
        return self.q, pos_err, rot_err
