"""Monotone alignment of two embedded episodes: DTW path, frame map, confidence, progress.

`dtw_path(cost, step_penalty)`: the minimum-cost monotone path through a (N, M) cost matrix with
steps (1, 0), (0, 1), (1, 1), from (0, 0) to (N-1, M-1); a horizontal or vertical step costs
`step_penalty` more than a diagonal one, so where the costs cannot tell frames apart (a slow motion,
a held grasp) the path keeps a steady pace instead of wandering; `align` sets it relative to the
mean matching cost (`step_penalty` x mean), so it does not depend on the embedding's scale.
`frame_map`: for target frame k, the middle of the source frames the path matches it to:
non-decreasing and within [0, M-1] by construction.
`confidence`: the soft nearest-neighbour probability mass (temperature `tau`) of the matched source
frame and its two neighbours, times (1 - drop probability of the target frame).
`progress`: normalised arc length of an episode's embedding trajectory (0 at the first frame, 1 at
the last): a pause adds no progress, a fast segment a lot.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _accumulate(cost: np.ndarray, penalty: float) -> np.ndarray:
    n, m = cost.shape
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            acc[i, j] = cost[i - 1, j - 1] + min(acc[i - 1, j - 1], acc[i - 1, j] + penalty, acc[i, j - 1] + penalty)
    return acc


def dtw_path(cost: np.ndarray, step_penalty: float = 0.0) -> list[tuple[int, int]]:
    """Monotone minimum-cost path [(i, j), ...] from (0, 0) to (N-1, M-1)."""
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    acc = _accumulate(cost, float(step_penalty))
    i, j = cost.shape
    path = [(i - 1, j - 1)]
    while (i, j) != (1, 1):
        steps = (((i - 1, j - 1), 0.0), ((i - 1, j), step_penalty), ((i, j - 1), step_penalty))
        i, j = min(steps, key=lambda s: acc[s[0]] + s[1] if s[0][0] >= 1 and s[0][1] >= 1 else np.inf)[0]
        path.append((i - 1, j - 1))
    return path[::-1]


def frame_map(path: list[tuple[int, int]], n: int) -> np.ndarray:
    """Target frame k -> middle of its matched source frames (monotone, in bounds)."""
    lo = np.full(n, np.iinfo(np.int64).max)
    hi = np.full(n, -1)
    for i, j in path:
        lo[i], hi[i] = min(lo[i], j), max(hi[i], j)
    return ((lo + hi) // 2).astype(np.int64)


def confidence(dist: np.ndarray, fmap: np.ndarray, tau: float, drop: np.ndarray | None = None) -> np.ndarray:
    """Soft-NN mass of the matched source frame +-1 for each target frame (dist: (N, M) squared)."""
    logits = -dist / tau
    p = np.exp(logits - logits.max(1, keepdims=True))
    p /= p.sum(1, keepdims=True)
    m = dist.shape[1]
    conf = np.array([p[k, max(0, j - 1): min(m, j + 2)].sum() for k, j in enumerate(fmap)])
    if drop is not None:
        conf *= 1.0 - drop
    return conf.astype(np.float32)


def progress(z: np.ndarray) -> np.ndarray:
    """Normalised arc length (T,) of an embedding trajectory (T, d)."""
    step = np.linalg.norm(np.diff(z, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(step)])
    return (cum / cum[-1]).astype(np.float32) if cum[-1] > 0 else np.linspace(0, 1, len(z), dtype=np.float32)


def pairwise_sq_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) mean squared difference per dimension of rows of a (N, d) and b (M, d)."""
    return ((a[:, None, :] - b[None, :, :]) ** 2).mean(-1)


def align(z_target: np.ndarray, z_source: np.ndarray, tau: float = 0.1, drop_target: np.ndarray | None = None,
          progress_target: np.ndarray | None = None, progress_source: np.ndarray | None = None,
          progress_cost: float = 0.0, state_target: np.ndarray | None = None,
          state_source: np.ndarray | None = None, state_cost: float = 0.0, step_penalty: float = 0.0):
    """Frame map (N,) target -> source, confidence (N,) and the mean DTW cost of two embedded episodes.

    The cost of matching target frame k to source frame j is |z_k - z_j|^2 / dim, plus
    `progress_cost * (p_k - p_j)^2` when per-frame progress estimates are given and
    `state_cost * |s_k - s_j|^2 / 4` when predicted tool states are given; non-diagonal DTW steps cost
    `step_penalty` x the mean matching cost more."""
    dist = pairwise_sq_dist(z_target, z_source)
    if progress_cost and progress_target is not None and progress_source is not None:
        dist = dist + progress_cost * (progress_target[:, None] - progress_source[None, :]) ** 2
    if state_cost and state_target is not None and state_source is not None:
        dist = dist + state_cost * pairwise_sq_dist(state_target, state_source)
    path = dtw_path(dist, step_penalty * float(dist.mean()))
    fmap = frame_map(path, len(z_target))
    return fmap, confidence(dist, fmap, tau, drop_target), float(sum(dist[i, j] for i, j in path) / len(path))


def align_embedded(target, source, cfg):
    """`align` for two `Embedded` episodes with the aligner's settings (a head trained with weight 0
    adds no cost)."""
    # a head trained with weight 0 predicts nothing: its cost term is off
    progress_cost = cfg.progress_cost if cfg.progress_weight > 0 else 0.0
    state_cost = cfg.state_cost if cfg.state_weight > 0 else 0.0
    return align(target.z, source.z, cfg.temperature, target.drop, target.progress, source.progress, progress_cost,
                 target.state, source.state, state_cost, cfg.step_penalty)
