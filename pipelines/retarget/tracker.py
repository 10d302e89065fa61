"""Differential IK that follows a TCP trajectory at the control rate (mink, one small QP per iteration).

The tracker keeps its own kinematic configuration `q` (the IK solution of the previous pose, not the
measured arm) and moves it toward each new grip-site target with a frame task, a weak posture task
toward the arm's home, joint position and velocity limits, and collision avoidance between the arm
links and the static scene (table, fixtures). The simulation then tracks `q` with the arm's own joint
servos, so the physics, not the IK, moves the objects.

Units: rad, rad/s, m; targets are grip-site poses (7,): position (m, world) + quaternion wxyz.
"""

from __future__ import annotations

import time

import mink
import mujoco
import numpy as np

from pipelines.scene import Scene

SOLVER = "daqp"
JOINT_VEL_LIMIT = 3.0  # rad/s, cap on the IK's joint velocity per iteration
COLLISION_MARGIN = 0.005  # m kept between arm links and the static scene
COLLISION_DETECT = 0.05  # m, distance at which the collision constraint becomes active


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


class IKTracker:
    """Follows a sequence of grip-site poses; `step(target)` returns the arm configuration (rad)."""

    def __init__(self, scene: Scene, *, collision: bool = True, posture_cost: float = 1e-3,
                 iters: int = 4, dt: float = 0.05, pos_tol: float = 1e-4, rot_tol: float = 1e-3):
        self.scene = scene
        self.model = scene.model
        self.iters, self.dt, self.pos_tol, self.rot_tol = iters, dt, pos_tol, rot_tol
        self.configuration = mink.Configuration(self.model)
        self.frame_task = mink.FrameTask("gripper0_right_grip_site", "site", position_cost=1.0,
                                         orientation_cost=1.0, lm_damping=1e-4)
        self.posture_task = mink.PostureTask(self.model, cost=posture_cost)
        names = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, int(j)) for j in scene.arm_joints]
        self.limits = [mink.ConfigurationLimit(self.model),
                       mink.VelocityLimit(self.model, {n: JOINT_VEL_LIMIT for n in names})]
        if collision:
            links, static = arm_link_geoms(scene), static_scene_geoms(scene)
            if links and static:
                self.limits.append(mink.CollisionAvoidanceLimit(
                    self.model, [(links, static)], minimum_distance_from_collisions=COLLISION_MARGIN,
                    collision_detection_distance=COLLISION_DETECT))
        self._frozen = np.ones(self.model.nv, dtype=bool)
        self._frozen[scene.arm_dof] = False
        self.solve_seconds: list[float] = []

    def reset(self, qpos: np.ndarray, q_arm: np.ndarray) -> None:
        """Start from the full scene configuration `qpos` with the arm at `q_arm` (rad)."""
        full = np.array(qpos, dtype=np.float64)
        full[self.scene.arm_qpos] = q_arm
        self.configuration.update(full)
        post = full.copy()
        post[self.scene.arm_qpos] = self.scene.home_qpos
        self.posture_task.set_target(post)

    @property
    def q(self) -> np.ndarray:
        return self.configuration.q[self.scene.arm_qpos].copy()

    def step(self, target: np.ndarray, iters: int | None = None) -> tuple[np.ndarray, float, float]:
        """Move toward the grip-site pose `target` (7,); returns (q_arm, position error m, rotation
        error rad) of the configuration reached."""
        t0 = time.perf_counter()
        self.frame_task.set_target(mink.SE3.from_rotation_and_translation(
            mink.SO3(wxyz=np.asarray(target[3:], dtype=np.float64)), np.asarray(target[:3], dtype=np.float64)))
        tasks = [self.frame_task, self.posture_task]
        for _ in range(self.iters if iters is None else iters):
            err = self.frame_task.compute_error(self.configuration)
            if np.linalg.norm(err[:3]) < self.pos_tol and np.linalg.norm(err[3:]) < self.rot_tol:
                break
            vel = mink.solve_ik(self.configuration, tasks, self.dt, SOLVER, damping=1e-4, limits=self.limits)
            vel[self._frozen] = 0.0
            self.configuration.integrate_inplace(vel, self.dt)
        err = self.frame_task.compute_error(self.configuration)
        self.solve_seconds.append(time.perf_counter() - t0)
        return self.q, float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
