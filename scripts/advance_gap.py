"""Where the arm is when the closed loop passes a goal: for each goal-following rollout of `eval imitate`,
at every step that advances the walk (its logged `i` grows), the tool position after the step against the
paired recording's at the frame of the last goal passed (source index i - 1 + Delta, matched as `tracking`
does), in mm; pooled by outcome (success, stalled failure, failure that walked on) and printed as JSON:
advances, median mm, share above `--mm`. It bounds what gating the walk on the arm's position could do: a
gate at `--mm` with a perfect position reading would have held back that share of each outcome's advances.
README: *Ablation: stage 0's rollout loss over 3 steps*.

    .venv/bin/python scripts/advance_gap.py runs/cl/pairs.zarr runs/cl/oracle_s0_seed1_alone_n10/rollouts.jsonl [more.jsonl ...] [--mm 40]
"""

import argparse
import json

import numpy as np

from demojepa.evaluate.report import _follows_goals, stalled
from demojepa.imitate import matched_target_frame
from pipelines.pairs import open_pairs

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("pairs")
ap.add_argument("rollouts", nargs="+")
ap.add_argument("--mm", type=float, default=40.0, help="the gate whose held-back share is printed (mm)")
args = ap.parse_args()
pairs = open_pairs(args.pairs)
out = {}
for path in args.rollouts:
    gaps = {"success": [], "stalled": [], "walked_on": []}
    for r in map(json.loads, open(path)):
        if not _follows_goals(r) or not r.get("log"):
            continue
        pair = pairs.pair(r["pair"])
        ts = pairs.target.episode_slice(pair["target_episode"])
        recorded = pairs.target.frames("state", ts.start, ts.stop)
        outcome = "success" if r["success"] else "stalled" if stalled(r) else "walked_on"
        before = 0
        for step in r["log"]:
            if step["i"] > before:
                j = matched_target_frame(pair["frame_map"], step["i"] - 1 + r["delta"])
                gaps[outcome].append(1e3 * float(np.linalg.norm(np.subtract(step["state"][:3], recorded[j, :3]))))
            before = step["i"]
    out[path] = {k: {"advances": len(v), "median_mm": float(np.median(v)) if v else None,
                     f"above_{args.mm:g}mm": float(np.mean(np.asarray(v) > args.mm)) if v else None}
                 for k, v in gaps.items()}
print(json.dumps(out, indent=1))
