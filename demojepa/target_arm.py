"""The target arm of the closed loop in its MuJoCo scene (`TargetArm`).

`TargetArm` is the target robot in its MuJoCo scene: an action `[dxyz, drpy, dgripper]` moves the
tool pose command `c_k` to `c_{k+1} = apply_action(c_k, a)` over the `CONTROL_HZ / fps` control ticks
of one recorded frame -- straight line in position, slerp in rotation, each tick solved by
differential IK (`pipelines.ik.IKTracker`, from the joints `c_k` was solved at) and tracked by
the arm's joint servos (`Sim.step_ramp`). With `"measured"` (`imitate.command`'s default and the
presets') `c_k` is the measured pose `s_k`: each frame falls short by the servos' lag, and a press
stops where the contact holds the hand. With `"commanded"` `c_k` is the last command, its position
pulled to within `max_lead` of the measured one, as the recorded demos were made: the lag carries
over from frame to frame and a hand stopped by a button keeps pressing. `"measured_lead"` keeps that
position lead alone: orientation and joints are the measured ones, as with `"measured"`. Recorded actions replay in
39 of 40 held-out scenes with it against 24 (push_button 10 against 0), but the planner, which sees
only the measured frame, steers worse with the lag it cannot see (README "the executor": the oracle
11 of 30 against 16 on one world model). The gripper is a latched command: closed
when dgripper > `grip_threshold`, opened when dgripper < -`grip_threshold` (a measured closing
fraction of a grasp is below 1, so holding "the measured fraction" would let go). World frame,
metres, radians.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from demojepa.config import ImitateConfig


class TargetArm:
    """The target arm in scene `(task, variation, seed)`, reset at home as the recorded episodes are.

    `camera` and `camera_jitter` are those of the target store, so frames look like its frames."""

    def __init__(self, robot: str, task: str, variation: int, seed: int, *, fps: int, camera, camera_jitter: float,
                 cfg: ImitateConfig, cache=None):
        from pipelines.episode import stage_scene
        from pipelines.ik import IKTracker
        from pipelines.sim import CONTROL_HZ

        self.cfg = cfg
        self.task, self.sim, self.camera, self.renderer = stage_scene(robot, task, variation, seed, camera,
                                                                      camera_jitter, cache=cache)
        self.ticks = CONTROL_HZ // fps
        self.tracker = IKTracker(self.sim.scene)
        self.gripper = 0.0  # latched command, closing fraction
        self.sim.command(self.sim.arm_q(), self.gripper)
        self.command: np.ndarray | None = None   # (tool pose c_k (7,), joint command (dof,)), "commanded" only
        self.on_control = None   # called with the Sim after every control period (a `pipelines.episode.Recorder`)

    @classmethod
    def of_store(cls, attrs: dict, task: str, variation: int, seed: int, cfg: ImitateConfig, cache=None) -> "TargetArm":
        """The arm of a store (its `attrs`: robot, fps, camera and its jitter) in scene `(task, variation, seed)`."""
        from pipelines.camera import CameraSpec

        return cls(attrs["robot"], task, variation, seed, fps=int(attrs["fps"]), camera=CameraSpec.from_attrs(attrs["camera"]),
                   camera_jitter=float(attrs.get("config", {}).get("camera_jitter", 0.0)), cfg=cfg, cache=cache)

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        """(rgb (H, W, 3) uint8, state (7,)) of the current moment."""
        state = self.state()
        return self.renderer.render(self.sim.data).copy(), state

    def state(self) -> np.ndarray:
        """The measured tool state (7,) of the current moment, without rendering a frame."""
        self.sim.refresh()
        return self.sim.state()

    def success(self) -> bool:
        return bool(self.task.success(self.sim))

    def execute(self, action: np.ndarray) -> None:
        """Run one planned action for one recorded-frame period (see the module docstring)."""
        from pipelines.actions import apply_action

        sim, R = self.sim, self.ticks
        action = np.asarray(action, dtype=np.float64)
        s = sim.state()
        start, q_prev = self._command_start(s)
        goal = apply_action(start, action)
        if action[6] > self.cfg.grip_threshold:
            self.gripper = 1.0
        elif action[6] < -self.cfg.grip_threshold:
            self.gripper = 0.0
        rots = Rotation.from_euler("xyz", np.stack([start[3:6], goal[3:6]]))
        slerp = Slerp([0.0, 1.0], rots)
        self.tracker.reset(sim.data.qpos, q_prev)
        for t in range(1, R + 1):
            u = min(t + self.cfg.lead, R) / R
            quat = slerp([u]).as_quat()[0]  # xyzw
            pose = np.concatenate([(1 - u) * start[:3] + u * goal[:3], [quat[3], quat[0], quat[1], quat[2]]])
            q, _, _ = self.tracker.step(pose)
            sim.command(q_prev, self.gripper)
            sim.step_ramp(q_prev, q)
            q_prev = q
            if self.on_control is not None:
                self.on_control(sim)
            if not np.isfinite(sim.data.qpos).all():
                raise RuntimeError("the simulation diverged")
        if self.cfg.command != "measured":
            self.command = (goal, q_prev)

    def _command_start(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tool pose c_k (7,), joint command (dof,)) an action starts from, given the measured state `s`:
        the measured ones; or ("commanded") the last command with its position at most `max_lead` m ahead
        of `s`'s, a command pulled back starting the IK from the measured joints (its own are further
        ahead); or ("measured_lead") the measured pose and joints with the last command's position lead
        over `s`, at most `max_lead` m, added: the lag carries over in position only."""
        if self.cfg.command == "measured" or self.command is None:
            return s, self.sim.arm_q()
        c, q = self.command
        lead = c[:3] - s[:3]
        n = float(np.linalg.norm(lead))
        if self.cfg.command == "commanded" and n <= self.cfg.max_lead:
            return c, q
        c = (s if self.cfg.command == "measured_lead" else c).copy()
        c[:3] = s[:3] + lead * min(1.0, self.cfg.max_lead / max(n, 1e-12))
        return c, self.sim.arm_q()
