"""Alignment metrics against a known truth.

Setting: target episode frames k = 0..N-1 correspond exactly to source frames k (retargeted pairs);
the source was re-timed by a warp `w` (warped frame j shows original moment w[j]). A predicted map
`pred` (target k -> warped source j) is judged in original time: error_k = |w[pred_k] - k| frames
(a pause's repeated frames all show the same moment, so any of them is correct).
"""

from __future__ import annotations

import numpy as np
from scipy.stats import kendalltau


def frame_errors(pred: np.ndarray, w: np.ndarray) -> np.ndarray:
    return np.abs(w[np.asarray(pred)] - np.arange(len(pred)))


def kendall_tau(nn: np.ndarray, w: np.ndarray) -> float:
    """Kendall's tau between target time and the original time of each target frame's nearest
    neighbour in the warped source (1 = perfectly ordered)."""
    tau = kendalltau(np.arange(len(nn)), w[np.asarray(nn)]).statistic
    return float(0.0 if np.isnan(tau) else tau)


def progress_error(pred_progress: np.ndarray, w: np.ndarray, n: int) -> float:
    """Mean |predicted - true| progress over the warped source frames (true = w[j] / (n - 1))."""
    return float(np.abs(np.asarray(pred_progress) - w / max(n - 1, 1)).mean())


def summarize(errors: list[np.ndarray], taus: list[float], prog: list[float]) -> dict:
    e = np.concatenate(errors)
    return {"mean_frame_error": float(e.mean()), "within_1_frame": float((e <= 1).mean()),
            "kendall_tau": float(np.mean(taus)), "progress_error": float(np.mean(prog)), "frames": int(len(e))}
