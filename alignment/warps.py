"""Random monotone time warps with inserted pauses: a source episode re-timed with a known truth.

`random_warp(n, rng)` returns `w`, the original frame index shown at each frame of the warped
episode: piecewise-constant speed (each segment of ~8 frames at U(0.5, 1.8) x), and, after a segment,
a pause (the current frame repeated 2-6 times) with probability `pause_prob`. `w` is non-decreasing,
starts at 0 and ends at n-1, so warped frame j shows original moment w[j].
"""

from __future__ import annotations

import numpy as np


def random_warp(n: int, rng: np.random.Generator, speed=(0.5, 1.8), segment: int = 8, pause_prob: float = 0.3,
                pause=(2, 6)) -> np.ndarray:
    t, out = 0.0, [0]
    while t < n - 1:
        s = rng.uniform(*speed)
        for _ in range(segment):
            t = min(t + s, n - 1)
            out.append(int(round(t)))
            if t >= n - 1:
                break
        if t < n - 1 and rng.random() < pause_prob:
            out += [out[-1]] * int(rng.integers(pause[0], pause[1] + 1))
    w = np.maximum.accumulate(np.asarray(out, dtype=np.int64))
    w[-1] = n - 1
    return w
