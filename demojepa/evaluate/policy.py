"""`djepa eval policy`: an action policy's (DP, Demo-DP, XSkill, VPP) actions against the recorded ones, open loop.

On the training pairs' held-out scenes of the policy's stage-II tasks (and, to tell under- from
overfitting, on a sample of its training frames): the policy samples a chunk from each frame's
observation (seeded), compared with the recorded chunk --

- `first_mm`: distance of the first sampled action's translation to the recorded one, mm (median),
  against `zero_first_mm`, the recorded translation itself (the error of standing still);
- `chunk_mm`: the same for the whole chunk's summed translation (where the chunk takes the tool),
  against `zero_chunk_mm`;
- `cosine`: median cosine between the sampled and the recorded chunk's translation;
- `gripper`: mean |dgripper| error of the first action.

A policy that learns must bring `chunk_mm` well below `zero_chunk_mm`; when it is low here but the
closed loop fails, the loop (compounding error, the latch, the simulator) is at fault, not the fit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from demojepa.config import DemoJepaConfig
from demojepa.latents import pair_latents, policy_windows
from demojepa.runs import load_policy_run


def eval_policy(checkpoint: str | Path, pairs: str, *, samples: int = 256, seed: int = 0,
                device: torch.device | None = None) -> dict:
    device = device or torch.device("cpu")
    encoder, loaded = load_policy_run(checkpoint, device)
    policy, meta, predictor = loaded.policy, loaded.meta, loaded.predictor
    cfg = DemoJepaConfig.from_dict(meta["config"], f"{checkpoint} (its config)")
    latents = pair_latents(pairs, encoder, cfg, device, keep_frames=policy.cfg.vision == "pixels")
    train, val = policy_windows(latents, cfg, int(meta["stage1"]["n"]))
    adapter = loaded.adapter
    for ds in (train, val):
        if ds is not None and adapter is not None:
            adapter.attach(ds)
    out = {"checkpoint": str(checkpoint), "pairs": str(pairs), "method": meta["method"], "samples": samples}
    g = torch.Generator().manual_seed(seed)
    for name, ds in (("held_out", val), ("train", train)):
        if ds is None or not len(ds):
            out[name] = None
            continue
        idx = np.random.default_rng(seed).choice(len(ds), min(samples, len(ds)), replace=False)
        items = [ds[int(i)] for i in idx]
        b = {k: torch.stack([it[k] for it in items]).to(device) for k in items[0]}
        with torch.inference_mode():
            goal = None
            if predictor is not None:
                goal = b["goal"] if "goal" in b else predictor(b["z_t"], b["z_s"], b["z_sn"])
            extra = adapter.extra(adapter.module, b, training=False) if adapter is not None else None
            a = policy.sample(policy.condition(b["obs_hist"], b["state"], goal, extra), g)
        rec = b["actions"]
        first, chunk = a[:, 0, :3] - rec[:, 0, :3], a[:, :, :3].sum(1) - rec[:, :, :3].sum(1)
        out[name] = {
            "windows": len(items),
            "first_mm": float(1e3 * first.norm(dim=-1).median()),
            "zero_first_mm": float(1e3 * rec[:, 0, :3].norm(dim=-1).median()),
            "chunk_mm": float(1e3 * chunk.norm(dim=-1).median()),
            "zero_chunk_mm": float(1e3 * rec[:, :, :3].sum(1).norm(dim=-1).median()),
            "cosine": float(torch.nn.functional.cosine_similarity(a[:, :, :3].sum(1), rec[:, :, :3].sum(1), dim=-1)
                            .median()),
            "gripper": float((a[:, 0, 6] - rec[:, 0, 6]).abs().mean())}
    return out
