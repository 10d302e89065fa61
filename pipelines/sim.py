"""The physics simulator of one scene: control at `CONTROL_HZ`, readings in the DESIGN.md conventions.

Frames: world frame, metres, radians. Orientations are unit quaternions in MuJoCo's (w, x, y, z)
order. The gripper is a normalised closing fraction in [0, 1] (0 open, 1 closed).
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from pipelines.scene import Scene

CONTROL_HZ = 20


class Sim:
    """MuJoCo data for a `Scene`, with joint-position control of the arm and the gripper."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        self.substeps = int(round(1.0 / (CONTROL_HZ * self.model.opt.timestep)))
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self.gripper_command = 0.0

    # ------------------------------------------------------------------ reset and control
    def reset_home(self) -> None:
        """Arm at its home configuration, gripper open, everything at rest; objects at model defaults."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.scene.arm_qpos] = self.scene.home_qpos
        self.data.qpos[self.scene.grip_qpos] = self.scene.info["grip_q_open"]
        self.command(self.scene.home_qpos, 0.0)
        mujoco.mj_forward(self.model, self.data)

    def command(self, q_arm: np.ndarray, gripper: float | None = None) -> None:
        """Set the arm's joint targets (rad) and optionally the gripper closing fraction."""
        self.data.ctrl[self.scene.arm_act] = q_arm
        if gripper is not None:
            self.gripper_command = float(np.clip(gripper, 0.0, 1.0))
            s = self.scene
            self.data.ctrl[s.grip_act] = s.grip_ctrl_open + self.gripper_command * (s.grip_ctrl_closed - s.grip_ctrl_open)

    def step(self, n: int = 1) -> None:
        """Advance `n` control periods (1 / CONTROL_HZ s each) with the current commands held."""
        mujoco.mj_step(self.model, self.data, nstep=self.substeps * n)

    def step_ramp(self, q_from: np.ndarray, q_to: np.ndarray) -> None:
        """Advance one control period while the arm's joint targets ramp linearly from `q_from` to
        `q_to` (rad) over the physics substeps (first-order hold). A stiff servo given a new target
        once per period (zero-order hold) gets a step of `v * dt` each time, which asks for short
        torque peaks far above what the trajectory's own accelerations need; on arms with small
        wrist torque limits (Sawyer: 9 N m) those peaks saturate and the arm falls behind."""
        act, m, d = self.scene.arm_act, self.model, self.data
        dq = (np.asarray(q_to) - np.asarray(q_from)) / self.substeps
        for k in range(1, self.substeps + 1):
            d.ctrl[act] = q_from + k * dq
            mujoco.mj_step(m, d)

    def settle(self, seconds: float = 0.3) -> None:
        """Let objects come to rest under the current commands."""
        mujoco.mj_step(self.model, self.data, nstep=int(round(seconds / self.model.opt.timestep)))

    def refresh(self) -> None:
        """Recompute poses (kinematics, cameras, lights) from the current qpos.

        After `mj_step`, MuJoCo's derived quantities describe the state *before* the last
        integration step; recording calls this first, so a recorded frame is exactly what
        `set_state` + render of the stored state reproduces."""
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    # ------------------------------------------------------------------ readings
    @property
    def time(self) -> float:
        return float(self.data.time)

    def arm_q(self) -> np.ndarray:
        """Arm joint positions (rad), shape (dof,)."""
        return self.data.qpos[self.scene.arm_qpos].copy()

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Tool-centre point pose: position (3,) m and orientation quaternion wxyz (4,), world frame."""
        sid = self.scene.tcp_site
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[sid])
        return self.data.site_xpos[sid].copy(), quat

    def tcp_rotation(self) -> np.ndarray:
        return self.data.site_xmat[self.scene.tcp_site].reshape(3, 3).copy()

    def gripper_fraction(self) -> float:
        """Measured gripper closing fraction in [0, 1] from the finger joints."""
        info = self.scene.info
        q = self.data.qpos[self.scene.grip_qpos]
        span = info["grip_q_closed"] - info["grip_q_open"]
        used = np.abs(span) > 1e-4
        frac = (q[used] - info["grip_q_open"][used]) / span[used]
        return float(np.clip(frac.mean(), 0.0, 1.0))

    def state(self) -> np.ndarray:
        """7-D target-arm state `[x, y, z, roll, pitch, yaw, gripper]` (m, rad, fraction)."""
        pos, _ = self.tcp_pose()
        rpy = Rotation.from_matrix(self.tcp_rotation()).as_euler("xyz")
        return np.concatenate([pos, rpy, [self.gripper_fraction()]])

    def eef_pose(self) -> np.ndarray:
        """TCP pose as 7 numbers: position (m) then quaternion wxyz."""
        pos, quat = self.tcp_pose()
        return np.concatenate([pos, quat])

    # ------------------------------------------------------------------ objects
    def body_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            raise KeyError(f"no body named {name!r} in scene {self.scene.task_name}")
        return i

    def body_pos(self, name: str) -> np.ndarray:
        return self.data.xpos[self.body_id(name)].copy()

    def body_quat(self, name: str) -> np.ndarray:
        return self.data.xquat[self.body_id(name)].copy()

    def site_pos(self, name: str) -> np.ndarray:
        return self.data.site(name).xpos.copy()

    def joint_value(self, name: str) -> float:
        return float(self.data.joint(name).qpos[0])

    def set_joint_value(self, name: str, value: float) -> None:
        self.data.joint(name).qpos[0] = value

    def set_free_body(self, joint: str, pos, quat=(1.0, 0.0, 0.0, 0.0)) -> None:
        """Place a free-jointed object: position (m) and quaternion wxyz, world frame; velocity zeroed."""
        j = self.data.joint(joint)
        j.qpos[:3] = pos
        j.qpos[3:7] = quat
        j.qvel[:] = 0.0

    def body_poses(self, names: list[str]) -> np.ndarray:
        """Poses of bodies as (len(names), 7): position then quaternion wxyz."""
        ids = [self.body_id(n) for n in names]
        return np.concatenate([self.data.xpos[ids], self.data.xquat[ids]], axis=1)

    def in_contact(self, geoms_a, geoms_b) -> bool:
        """True if any active contact touches one geom of each set."""
        a, b = set(int(g) for g in geoms_a), set(int(g) for g in geoms_b)
        for c in self.data.contact[: self.data.ncon]:
            if (c.geom1 in a and c.geom2 in b) or (c.geom1 in b and c.geom2 in a):
                return True
        return False

    def body_geoms(self, body: str, subtree: bool = True) -> np.ndarray:
        """Geom ids of a body (and, by default, its descendants)."""
        root = self.body_id(body)
        bodies = {root}
        if subtree:
            for b in range(self.model.nbody):
                p = b
                while p > 0:
                    if p == root:
                        bodies.add(b)
                        break
                    p = self.model.body_parentid[p]
        return np.array([g for g in range(self.model.ngeom) if self.model.geom_bodyid[g] in bodies], dtype=int)

    def is_grasping(self, body: str) -> bool:
        """True if the gripper is closing and `body` is touched by at least two different gripper
        bodies (two fingers, or a finger and a pad)."""
        if self.gripper_command <= 0.5:
            return False
        obj = set(int(g) for g in self.body_geoms(body))
        grip = set(int(g) for g in self.scene.gripper_geoms)
        touching = set()
        for c in self.data.contact[: self.data.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if g1 in obj and g2 in grip:
                touching.add(int(self.model.geom_bodyid[g2]))
            elif g2 in obj and g1 in grip:
                touching.add(int(self.model.geom_bodyid[g1]))
        return len(touching) >= 2

    # ------------------------------------------------------------------ full state
    def get_state(self) -> np.ndarray:
        """Flattened MuJoCo integration state (time, qpos, qvel, act, ctrl, warm start, ...), float64."""
        size = mujoco.mj_stateSize(self.model, self._state_spec)
        out = np.empty(size)
        mujoco.mj_getState(self.model, self.data, out, self._state_spec)
        return out

    def set_state(self, flat: np.ndarray) -> None:
        """Restore a state from `get_state` and recompute derived quantities (poses, contacts); the
        gripper command is read back from the restored actuator controls (the state holds `ctrl`), so
        checks such as `is_grasping` see the command of that moment."""
        mujoco.mj_setState(self.model, self.data, np.asarray(flat, dtype=np.float64), self._state_spec)
        mujoco.mj_forward(self.model, self.data)
        s = self.scene
        span = np.atleast_1d(s.grip_ctrl_closed - s.grip_ctrl_open).astype(float)
        k = int(np.argmax(np.abs(span)))       # the gripper actuator with the largest control range
        if len(s.grip_act) and span[k]:
            ctrl = float(np.atleast_1d(self.data.ctrl[s.grip_act])[k])
            self.gripper_command = float(np.clip((ctrl - np.atleast_1d(s.grip_ctrl_open)[k]) / span[k], 0.0, 1.0))
