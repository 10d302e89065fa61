"""Collision-free joint-space paths: OMPL RRT-Connect with MuJoCo collision checking.

Paths are lists of arm configurations (rad). A straight segment that is already free is returned
as is; otherwise RRT-Connect searches, and the path is shortcut-smoothed with the same checker.
"""

from __future__ import annotations

import numpy as np

from pipelines.planner.kinematics import Kinematics

_OMPL_QUIET = False


def plan_path(
    kin: Kinematics,
    q_start: np.ndarray,
    q_goal: np.ndarray,
    rng: np.random.Generator,
    *,
    timeout: float = 2.0,
    resolution: float = 0.02,
) -> list[np.ndarray] | None:
    """A collision-free path from `q_start` to `q_goal`, or None if none was found in `timeout` s."""
    if kin.segment_free(q_start, q_goal, resolution):
        return [q_start, q_goal]
    if kin.in_collision(q_goal):
        return None
    path = _rrt_connect(kin, q_start, q_goal, timeout, resolution, seed=int(rng.integers(2**31 - 1)))
    if path is None:
        return None
    return shortcut(kin, path, rng, resolution=resolution)


def shortcut(
    kin: Kinematics, path: list[np.ndarray], rng: np.random.Generator, *, iters: int = 60, resolution: float = 0.02
) -> list[np.ndarray]:
    """Random shortcutting: replace a sub-path by a straight segment whenever that segment is free."""
    path = [np.asarray(q) for q in path]
    for _ in range(iters):
        if len(path) <= 2:
            break
        i, j = sorted(rng.choice(len(path), size=2, replace=False))
        if j - i < 2:
            continue
        if kin.segment_free(path[i], path[j], resolution):
            path = path[: i + 1] + path[j:]
    return path


def _rrt_connect(kin: Kinematics, q_start, q_goal, timeout: float, resolution: float, seed: int):
    global _OMPL_QUIET
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    if not _OMPL_QUIET:
        ou.setLogLevel(ou.LogLevel.LOG_WARN)
        _OMPL_QUIET = True
    ou.RNG.setSeed(seed)
    dof = len(q_start)
    lo, hi = kin.scene.arm_limits.T
    unlimited = ~(lo < hi)
    lo = np.where(unlimited, np.minimum(q_start, q_goal) - np.pi, lo)
    hi = np.where(unlimited, np.maximum(q_start, q_goal) + np.pi, hi)
    space = ob.RealVectorStateSpace(dof)
    bounds = ob.RealVectorBounds(dof)
    for i in range(dof):
        bounds.setLow(i, float(lo[i]))
        bounds.setHigh(i, float(hi[i]))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)

    def valid(state) -> bool:
        return not kin.in_collision(np.array([state[i] for i in range(dof)]))

    setup.setStateValidityChecker(valid)
    info = setup.getSpaceInformation()
    extent = float(np.linalg.norm(hi - lo))
    info.setStateValidityCheckingResolution(min(0.5, resolution / max(extent, 1e-6)))
    start, goal = space.allocState(), space.allocState()
    for i in range(dof):
        start[i], goal[i] = float(q_start[i]), float(q_goal[i])
    setup.setStartAndGoalStates(start, goal)
    setup.setPlanner(og.RRTConnect(info))
    solved = setup.solve(timeout)
    if not solved or not setup.haveExactSolutionPath():
        return None
    path = setup.getSolutionPath()
    return [np.array([path.getState(k)[i] for i in range(dof)]) for k in range(path.getStateCount())]
