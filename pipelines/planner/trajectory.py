"""Time parameterisation: joint paths and Cartesian lines -> joint targets at the control rate.

Each segment follows a minimum-jerk profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5, whose peak
velocity is 1.875 x (distance / duration); durations are chosen so that every joint stays within
its velocity limit (rad/s) and the TCP within its linear speed (m/s).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from pipelines.planner.plan import Pose

MIN_JERK_PEAK = 1.875


def min_jerk(tau: np.ndarray) -> np.ndarray:
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


def segment_duration(q0: np.ndarray, q1: np.ndarray, vmax: np.ndarray, min_duration: float = 0.25) -> float:
    """Shortest min-jerk duration (s) keeping every joint below `vmax` (rad/s)."""
    return max(min_duration, float(np.max(MIN_JERK_PEAK * np.abs(q1 - q0) / vmax)))


def time_parameterize(path: list[np.ndarray], vmax: np.ndarray, hz: float) -> np.ndarray:
    """Joint targets at `hz` along a piecewise-linear path, shape (T, dof); ends exactly at path[-1]."""
    out = []
    for q0, q1 in zip(path[:-1], path[1:]):
        T = segment_duration(q0, q1, vmax)
        n = max(1, int(np.ceil(T * hz)))
        s = min_jerk(np.arange(1, n + 1) / n)
        out.append(q0[None] + s[:, None] * (q1 - q0)[None])
    return np.concatenate(out) if out else np.asarray(path[-1:])


def cartesian_line(start: Pose, goal: Pose, speed: float, hz: float, rot_speed: float = 0.8) -> list[Pose]:
    """TCP poses at `hz` along the straight line start -> goal (slerped orientation), min-jerk timed,
    peak linear speed `speed` m/s and peak angular speed `rot_speed` rad/s. Excludes `start`."""
    dist = float(np.linalg.norm(goal.pos - start.pos))
    r0 = Rotation.from_quat(np.roll(start.quat, -1))
    r1 = Rotation.from_quat(np.roll(goal.quat, -1))
    angle = float((r0.inv() * r1).magnitude())
    T = max(0.25, MIN_JERK_PEAK * dist / speed, MIN_JERK_PEAK * angle / rot_speed)
    n = max(1, int(np.ceil(T * hz)))
    s = min_jerk(np.arange(1, n + 1) / n)
    slerp = Slerp([0.0, 1.0], Rotation.concatenate([r0, r1]))
    quats = np.roll(slerp(s).as_quat(), 1, axis=1)
    return [Pose(start.pos + si * (goal.pos - start.pos), qi) for si, qi in zip(s, quats)]
