"""Collision-free joint-space paths: RRT-Connect with MuJoCo collision checking.

Paths are lists of arm configurations (rad). A straight segment that is already free is returned
as is; otherwise RRT-Connect searches, and the path is shortcut-smoothed with the same checker.

Two backends of the same algorithm (Kuffner & LaValle 2000):
  * "native" (default): a small numpy RRT-Connect that draws every sample from the scene's own
    generator, so a scene plans the same path in any process, whatever ran there before;
  * "ompl": OMPL's RRTConnect. OMPL's random seed can only be set once per process (it warns and
    ignores later seeds), so paths then depend on what the process planned before; use it to
    cross-check the native planner, or where determinism across worker layouts does not matter.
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
    backend: str = "native",
) -> list[np.ndarray] | None:
    """A collision-free path from `q_start` to `q_goal`, or None if none was found in `timeout` s."""
    if kin.segment_free(q_start, q_goal, resolution):
        return [q_start, q_goal]
    if kin.in_collision(q_goal):
        return None
    if backend == "native":
        path = rrt_connect(kin, q_start, q_goal, rng, timeout=timeout, resolution=resolution)
    elif backend == "ompl":
        path = _ompl_rrt_connect(kin, q_start, q_goal, timeout, resolution, seed=int(rng.integers(2**31 - 1)))
    else:
        raise ValueError(f"unknown RRT backend {backend!r}; valid: native, ompl")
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


def _sampling_bounds(kin: Kinematics, q_start, q_goal) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = kin.scene.arm_limits.T
    unlimited = ~(lo < hi)
    lo = np.where(unlimited, np.minimum(q_start, q_goal) - np.pi, lo)
    hi = np.where(unlimited, np.maximum(q_start, q_goal) + np.pi, hi)
    return lo, hi


def rrt_connect(
    kin: Kinematics,
    q_start: np.ndarray,
    q_goal: np.ndarray,
    rng: np.random.Generator,
    *,
    timeout: float = 2.0,
    resolution: float = 0.02,
    step: float = 0.3,
) -> list[np.ndarray] | None:
    """RRT-Connect: two trees grown towards uniform samples (EXTEND on one, CONNECT on the other),
    swapped every iteration, until they meet. `step` is the extension length (rad, max-norm)."""
    import time

    lo, hi = _sampling_bounds(kin, q_start, q_goal)
    trees = [([np.asarray(q_start, float)], [-1]), ([np.asarray(q_goal, float)], [-1])]
    start_tree = trees[0]
    deadline = time.perf_counter() + timeout

    def nearest(tree, q):
        nodes = np.asarray(tree[0])
        return int(np.argmin(np.abs(nodes - q).max(axis=1)))

    def steer(q_from, q_to):
        d = q_to - q_from
        n = np.abs(d).max()
        return q_to if n <= step else q_from + d * (step / n)

    def extend(tree, q_target) -> tuple[str, int]:
        i = nearest(tree, q_target)
        q_new = steer(tree[0][i], q_target)
        if not kin.segment_free(tree[0][i], q_new, resolution):
            return "trapped", i
        tree[0].append(q_new)
        tree[1].append(i)
        return ("reached" if np.allclose(q_new, q_target) else "advanced"), len(tree[0]) - 1

    def branch(tree, i):
        out = []
        while i >= 0:
            out.append(tree[0][i])
            i = tree[1][i]
        return out

    while time.perf_counter() < deadline:
        q_rand = rng.uniform(lo, hi)
        a, b = trees
        status, i_new = extend(a, q_rand)
        if status != "trapped":
            q_new = a[0][i_new]
            while True:
                status_b, j = extend(b, q_new)
                if status_b != "advanced":
                    break
            if status_b == "reached":
                pa, pb = branch(a, i_new), branch(b, j)
                path = pa[::-1] + pb[1:]
                return path if a is start_tree else path[::-1]
        trees.reverse()
    return None


def _ompl_rrt_connect(kin: Kinematics, q_start, q_goal, timeout: float, resolution: float, seed: int):
    global _OMPL_QUIET
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    if not _OMPL_QUIET:
        ou.setLogLevel(ou.LogLevel.LOG_WARN)
        _OMPL_QUIET = True
    ou.RNG.setSeed(seed)
    dof = len(q_start)
    lo, hi = _sampling_bounds(kin, q_start, q_goal)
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
