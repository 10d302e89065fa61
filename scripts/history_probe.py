"""Does the world model predict better with more frames of history? One-step prediction error over
the copy-last distance, per view, with 1, 2 and 3 frames of context: the world model's own causal
forward (teacher forcing) on held-out 4-frame windows of a store (the model's validation split on
its training store). The planner (`WorldModel.rollout`) plans from one frame; a ratio that falls with
context says planning with history would help.

    .venv/bin/python scripts/history_probe.py runs/wr/s0 runs/wr/panda.zarr [--windows 256] [--json]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from demojepa.evaluate.world_model import held_out_latents

CONTEXT = 3


def history_ratios(checkpoint: str, store: str, windows: int = 256, seed: int = 0) -> list[list[float]]:
    """Per view, the error / copy-last ratio of the prediction of frame k + 1 from frames 0..k, k = 0..2."""
    d = held_out_latents(checkpoint, store, torch.device("cpu"))
    rows = d.window_rows(CONTEXT + 1, windows, np.random.default_rng(seed))
    idx = torch.as_tensor(rows)[:, None] + torch.arange(CONTEXT + 1)
    V = d.encoder.cfg.views
    with torch.inference_mode():
        hw = d.h[idx]
        pred = d.wm(hw[:, :CONTEXT], d.states[idx][:, :CONTEXT], d.actions[idx][:, :CONTEXT])
        out = []
        for p, t, c in zip(pred.chunk(V, -1), hw[:, 1:].chunk(V, -1), hw[:, :CONTEXT].chunk(V, -1)):
            out.append(((p - t).abs().mean(dim=(0, 2, 3)) / (c - t).abs().mean(dim=(0, 2, 3))).tolist())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("store")
    ap.add_argument("--windows", type=int, default=256)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    ratios = history_ratios(a.checkpoint, a.store, a.windows)
    if a.json:
        print(json.dumps({"checkpoint": a.checkpoint, "context_frames": list(range(1, CONTEXT + 1)), "per_view": ratios}))
    else:
        for v, r in enumerate(ratios):
            print(f"view {v}: error / copy-last with 1 / 2 / 3 frames of context: " + " / ".join(f"{x:.3f}" for x in r))


if __name__ == "__main__":
    main()
