"""A small seeded data pipeline whose every array is recorded (`arrays.npz`) so that refactors can
prove they changed no behaviour: Panda planner demos (with camera jitter and a play episode), their
replay on a Sawyer (source store + exact pairs), independent UR5e demos, and GTCC alignment of the
UR5e episodes to the Panda's.

Record (only when behaviour is meant to change, and say so in the commit):

    .venv/bin/python -m tests.golden.pipeline
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
import zarr

GOLDEN = Path(__file__).with_name("arrays.npz")
TASKS = ["push_button", "reach"]
SIZE = 32


def _plain(a: np.ndarray) -> np.ndarray:
    """Variable-length strings as fixed-width unicode (npz stores those without pickling)."""
    return np.array(a.tolist(), dtype=str) if a.dtype.kind in "OT" else a


def _group_arrays(group, prefix: str) -> dict[str, np.ndarray]:
    out = {f"{prefix}/{name}": _plain(np.asarray(a[...])) for name, a in sorted(group.arrays(), key=lambda m: m[0])}
    for sub_name, sub in sorted(group.groups(), key=lambda m: m[0]):
        out |= _group_arrays(sub, f"{prefix}/{sub_name}")
    return out


def run(d: Path) -> dict[str, np.ndarray]:
    """Run the pipeline in directory `d`; every array it wrote."""
    from alignment.model import AlignerConfig
    from alignment.stage import align_stores
    from pipelines.camera import CameraSpec
    from pipelines.generate import GenerateConfig, generate
    from pipelines.retarget.stage import RetargetConfig, retarget

    cam = CameraSpec(width=SIZE, height=SIZE)
    generate(GenerateConfig(robot="panda", tasks=TASKS, episodes=2, play=1, camera=cam, camera_jitter=0.02),
             str(d / "panda.zarr"))
    retarget(RetargetConfig(source="sawyer"), str(d / "panda.zarr"), str(d / "sawyer.zarr"), str(d / "pairs.zarr"))
    generate(GenerateConfig(robot="ur5e", tasks=TASKS, episodes=1, seed0=100, camera=cam), str(d / "ur5e.zarr"))
    align_stores(str(d / "ur5e.zarr"), str(d / "panda.zarr"), str(d / "gtcc.zarr"),
                 cfg=AlignerConfig(size=SIZE, dim=8), steps=10, seed=0)
    out = {}
    for name in ("panda", "sawyer", "pairs", "ur5e", "gtcc"):
        out |= _group_arrays(zarr.open_group(str(d / f"{name}.zarr"), mode="r"), name)
    return out


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        arrays = run(Path(tmp))
    np.savez_compressed(GOLDEN, **arrays)
    print(f"recorded {len(arrays)} arrays to {GOLDEN}", file=sys.stderr)
