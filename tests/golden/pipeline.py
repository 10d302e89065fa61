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
TIMINGS = ("duration_s", "ik_ms")  # wall-clock figures, not behaviour
# How far an array may be from its recording and still be the same behaviour: (atol, rtol) by name
# suffix, first match; floats not named here within DEFAULT_ATOL. A CPU other than the recording one
# rounds differently (another BLAS kernel under the IK's QP, others under torch), and a contact
# amplifies it: measured on an AMD EPYC against the recording's Intel machine (2026-12-24), the largest
# differences were 2.4e-4 in a gripper fraction and an action near a grasp, 2e-5 m in an object's pose,
# 3e-6 in the tool pose, 0.16 in a solver warm start and 0.01 in a velocity of `sim_state`, and in the
# GTCC run (10 torch steps) 1.4e-3 in progress, a third of a confidence, 2 frames in 5 of 114 matches.
# A change of scene, camera, plan or motion moves these by millimetres to centimetres.
DEFAULT_ATOL = 1e-3                  # m, rad, gripper fraction: 4x the largest cross-CPU difference
TOLERANCE = {
    "/sim_state": (0.5, 0.0),        # velocities and warm starts at a contact; its positions: the poses above
    "gtcc/data/progress": (5e-3, 0.0),
    "gtcc/data/confidence": (0.0, 0.5),
    "gtcc/meta/episode_dtw_cost": (0.0, 0.5),
    "gtcc/meta/episode_mean_confidence": (0.0, 0.05),
}
FRAME_MAP_SLACK = 2                  # frames a GTCC match may move (measured: 2, in 5 of 114 frames)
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


def differences(got: dict[str, np.ndarray], expected: dict[str, np.ndarray]) -> list[str]:
    """One line per array of `got` that is not `expected`'s behaviour (missing, other shape or dtype,
    or outside its tolerance above); wall-clock figures are not compared."""
    def compared(names):
        return sorted(k for k in names if not any(t in k for t in TIMINGS))

    names = compared(expected)
    out = [f"{k}: missing" for k in names if k not in got]
    out += [f"{k}: not in the recording" for k in compared(got) if k not in expected]
    for k in (k for k in names if k in got):
        a, b = got[k], expected[k]
        if a.shape != b.shape or a.dtype != b.dtype:
            out.append(f"{k}: {a.dtype}{a.shape} against the recorded {b.dtype}{b.shape}")
        elif k.endswith("/rgb"):
            # renderers may differ by a rounding step; any change of scene, camera or motion is far larger
            if (mean := np.abs(a.astype(np.int16) - b).mean()) >= 0.5:
                out.append(f"{k}: mean pixel difference {mean:.2f}")
        elif k.endswith("gtcc/data/frame_map"):
            if (moved := np.abs(a.astype(np.int64) - b).max(initial=0)) > FRAME_MAP_SLACK:
                out.append(f"{k}: a match moved {moved} frames")
        elif a.dtype.kind == "f":
            atol, rtol = next((t for s, t in TOLERANCE.items() if k.endswith(s)), (DEFAULT_ATOL, 0.0))
            bad = ~np.isclose(a, b, rtol=rtol, atol=atol)
            if bad.any():
                out.append(f"{k}: {int(bad.sum())} of {bad.size} values off, by up to "
                           f"{np.abs(a.astype(np.float64) - b)[bad].max():.3g}")
        elif not np.array_equal(a, b):
            out.append(f"{k}: {int((a != b).sum())} of {a.size} values differ")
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
