"""The vocabulary of task plans: what a task asks the motion planner to do, step by step.

A task's `plan(sim)` returns a list of steps. Targets are tool-centre-point (TCP) poses in the world
frame (position in m, orientation as a unit quaternion wxyz), or callables `target(sim) -> Pose`
evaluated when the step starts, so a plan can follow objects that moved (closed loop).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Union

import numpy as np


@dataclass(frozen=True)
class Pose:
    """TCP pose: `pos` (3,) in m and `quat` (4,) wxyz, world frame."""

    pos: np.ndarray
    quat: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "pos", np.asarray(self.pos, dtype=np.float64).reshape(3))
        q = np.asarray(self.quat, dtype=np.float64).reshape(4)
        object.__setattr__(self, "quat", q / np.linalg.norm(q))

    def offset(self, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0) -> "Pose":
        """The same orientation, translated by (dx, dy, dz) m in the world frame."""
        return Pose(self.pos + np.array([dx, dy, dz]), self.quat)


Target = Union[Pose, Callable[..., Pose]]


@dataclass(frozen=True)
class MoveFree:
    """Collision-free joint-space motion to the IK solution of `target` (RRT-Connect)."""

    target: Target
    label: str = "move"


@dataclass(frozen=True)
class MoveLinear:
    """Straight-line TCP motion to `target` at `speed` m/s (approach, push, lift, pull...).

    `contact_ok` lists body names the arm may touch on the way (the object being pushed).
    """

    target: Target
    speed: float = 0.08
    label: str = "linear"
    contact_ok: tuple[str, ...] = ()


@dataclass(frozen=True)
class Grip:
    """Drive the gripper to closing fraction `fraction` (0 open, 1 closed) and wait `duration` s.

    With `expect` set to a body name, the step fails unless the gripper then holds that body.
    """

    fraction: float
    duration: float = 0.6
    expect: str | None = None
    label: str = "grip"


@dataclass(frozen=True)
class Pause:
    """Hold still for `duration` s."""

    duration: float
    label: str = "pause"


Step = Union[MoveFree, MoveLinear, Grip, Pause]


def resolve(target: Target, sim) -> Pose:
    """Evaluate a step target against the current simulator state."""
    return target(sim) if callable(target) else target
