"""Recompute the spatial fields of `eval imitate` rollouts written before the fields existed
(`closest_approach`, `first_shut`) from their logged states, and print the report's summary of them
per task and method (`closest_mm`, `shut_at_closest`, `shut_early`), as JSON. The same functions
`eval imitate` now records with (`demojepa.evaluate.tracking`); README: C2's pick_and_lift rows.

    .venv/bin/python scripts/rollout_fields.py runs/cl/oracle_steps3/rollouts.jsonl runs/cl/pairs.zarr [-t pick_and_lift]
"""

import argparse
import json
from collections import defaultdict

from demojepa.evaluate.report import _closest
from demojepa.evaluate.tracking import closest_approach, first_shut
from demojepa.imitate import StepLog
from pipelines.pairs import open_pairs
from pipelines.tasks import get_task

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("rollouts")
ap.add_argument("pairs")
ap.add_argument("-t", "--task", action="append")
args = ap.parse_args()
pairs = open_pairs(args.pairs)
by = defaultdict(list)
for line in open(args.rollouts):
    r = json.loads(line)
    if args.task and r["task"] not in args.task:
        continue
    log = [StepLog(**s) for s in r["log"]]
    ts = pairs.target.episode_slice(r["target_episode"])
    start = pairs.target.frames("object_pose", ts.start, ts.start + 1)[0]
    r.update(closest_approach(log, dict(zip(get_task(r["task"]).objects, start))))
    r.update(first_shut(log, pairs.target.frames("state", ts.start, ts.stop), pairs.pair(r["pair"])["frame_map"], r["delta"]))
    by[f"{r['task']}/{r['method']}"].append(r)
print(json.dumps({k: {**_closest(rs), "closest_approach": [r.get("closest_approach") for r in rs],
                     "first_shut": [r.get("first_shut") for r in rs]} for k, rs in by.items()}, indent=1))
