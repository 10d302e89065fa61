"""`djepa eval predictor`: the Dreamer Predictor's latent goals on held-out pairs, against baselines.

For every target frame k of the held-out pairs (the run's validation pairs when the pairs store is
its training store, every pair of any other pairs store), without perturbation:

- **goal error**: mean squared error of `z_goal` to the true `LN(E(o^t_{k+n}))`, against the *naive*
  goal (the source future latent `z^s_{k+n}`, what planning to the demonstration directly would use)
  and *copy-current* (`z^t_k`: predict no progress);
- **retrieval@1**: the true future frame k+n is the nearest (MSE) of the target episode's frames to
  `z_goal` (and, for reference, to the naive goal); `retrieval_within_1` allows the neighbours of
  k+n (consecutive 5 fps frames are close).

Reported per evaluation suite of the run's task split (grounding / bridging / zero-shot) and overall.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import torch

from torch.utils.data import default_collate

from demojepa.config import DemoJepaConfig
from demojepa.data import DataError
from demojepa.evaluate.world_model import same_path
from demojepa.latents import pair_latents
from demojepa.runs import load_dreamer


def eval_predictor(checkpoint: str | Path, pairs: str, *, device: torch.device | None = None) -> dict:
    device = device or torch.device("cpu")
    encoder, predictor, meta = load_dreamer(checkpoint, device)
    cfg = DemoJepaConfig.from_dict(meta["config"], f"{checkpoint} (its config)")
    latents = pair_latents(pairs, encoder, cfg, device)
    same = same_path(pairs, meta["pairs"])
    ids = meta["pairs_split"]["val"] if same else list(range(len(latents.pairs)))
    if not ids:
        raise DataError("no held-out pairs (the run's validation split is empty); evaluate on another pairs store")
    split, n = cfg.split, cfg.stage1.n
    sums: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    with torch.inference_mode():
        for p in ids:
            t0, s0, fm = latents.pairs[p]
            ds = latents.windows([p], n, 0)
            if not len(ds):
                continue
            b = {k: v.to(device) for k, v in default_collate([ds[i] for i in range(len(ds))]).items()}
            z_t, z_sn, goal = b["z_t"], b["z_sn"], b["goal"]
            z_goal = predictor(z_t, b["z_s"], z_sn)
            episode = latents.h_t[t0:t0 + len(fm)].to(device)                 # (L, N, D)
            truth = b["k"] + n

            def nearest(q):
                d = ((q[:, None] - episode[None]) ** 2).mean(dim=(-2, -1))     # (K, L)
                return d.argmin(dim=1)

            found = nearest(z_goal)
            rows = {"goal_mse": ((z_goal - goal) ** 2).mean(dim=(1, 2)),
                    "naive_mse": ((z_sn - goal) ** 2).mean(dim=(1, 2)),
                    "copy_current_mse": ((z_t - goal) ** 2).mean(dim=(1, 2)),
                    "retrieval_at_1": (found == truth).float(),
                    "retrieval_within_1": ((found - truth).abs() <= 1).float(),
                    "naive_retrieval_at_1": (nearest(z_sn) == truth).float(),
                    # the planner's distance (mean L1), the scale of `imitate.epsilon`
                    "goal_l1": (z_goal - goal).abs().mean(dim=(1, 2)),
                    "naive_l1": (z_sn - goal).abs().mean(dim=(1, 2)),
                    "copy_current_l1": (z_t - goal).abs().mean(dim=(1, 2))}
            for suite in (split.suite(latents.tasks[p]), "all"):
                for k, v in rows.items():
                    sums[suite][k] += float(v.sum())
                sums[suite]["samples"] += len(truth)
                sums[suite]["pairs"] += 1
    report = {}
    for suite, s in sums.items():
        m = s["samples"]
        report[suite] = {k: (v / m if k not in ("samples", "pairs") else int(v)) for k, v in s.items()}
        report[suite]["beats_naive"] = report[suite]["goal_mse"] < report[suite]["naive_mse"]
        report[suite]["beats_copy_current"] = report[suite]["goal_mse"] < report[suite]["copy_current_mse"]
    tasks = sorted({latents.tasks[p] for p in ids})
    return {"checkpoint": str(checkpoint), "pairs": str(pairs), "held_out": "validation split" if same else "all pairs",
            "fusion": meta["dreamer"]["fusion"], "n": n, "tasks": {t: split.suite(t) for t in tasks},
            "suites": report}
