"""Import / export throughput (frames/s), against a raw h5py baseline measured in the same run.

    .venv/bin/python benchmarks/bench_interop.py --episodes 8 --size 128

Generates a Panda store (pick_and_lift), then times: robomimic export and re-import, LeRobot export
(parquet + H.264) and re-import (video decode), ALOHA import of files written from the same frames;
the baseline is writing and reading the same rgb/state arrays with bare h5py (gzip level 1, as the
exporter). Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import h5py  # noqa: E402
import numpy as np  # noqa: E402

from pipelines.camera import CameraSpec  # noqa: E402
from pipelines.generate import GenerateConfig, generate  # noqa: E402
from pipelines.interop.aloha import import_aloha  # noqa: E402
from pipelines.interop.lerobot import export_lerobot, import_lerobot  # noqa: E402
from pipelines.interop.robomimic import export_robomimic, import_robomimic  # noqa: E402
from pipelines.store import EpisodeStore  # noqa: E402


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--size", type=int, default=128)
    args = ap.parse_args()
    d = tempfile.mkdtemp(prefix="bench_interop_")
    store = os.path.join(d, "panda.zarr")
    generate(GenerateConfig(robot="panda", tasks=["pick_and_lift"], episodes=args.episodes,
                            camera=CameraSpec(width=args.size, height=args.size)), store, workers=2)
    s = EpisodeStore.open(store)
    n = s.n_frames
    rgb, state = s.frames("rgb"), s.frames("state")

    def raw_write():
        with h5py.File(os.path.join(d, "raw.hdf5"), "w") as f:
            for i in range(s.n_episodes):
                sl = s.episode_slice(i)
                f.create_dataset(f"e{i}/rgb", data=rgb[sl], compression="gzip", compression_opts=1)
                f[f"e{i}/state"] = state[sl]

    def raw_read():
        with h5py.File(os.path.join(d, "raw.hdf5")) as f:
            for i in range(s.n_episodes):
                f[f"e{i}/rgb"][()], f[f"e{i}/state"][()]

    def aloha_files():
        os.makedirs(os.path.join(d, "aloha"), exist_ok=True)
        for i in range(s.n_episodes):
            sl = s.episode_slice(i)
            with h5py.File(os.path.join(d, "aloha", f"episode_{i}.hdf5"), "w") as f:
                m = sl.stop - sl.start
                f["action"] = np.zeros((m, 14), np.float32)
                f["observations/qpos"] = np.zeros((m, 14), np.float32)
                f["observations/images/top"] = rgb[sl]

    aloha_files()
    t = {
        "raw_h5py_write": timed(raw_write),
        "raw_h5py_read": timed(raw_read),
        "robomimic_export": timed(lambda: export_robomimic(store, os.path.join(d, "x.hdf5"))),
        "robomimic_import": timed(lambda: import_robomimic(os.path.join(d, "x.hdf5"), os.path.join(d, "r.zarr"),
                                                           robot="panda")),
        "lerobot_export": timed(lambda: export_lerobot(store, os.path.join(d, "lerobot"))),
        "lerobot_import": timed(lambda: import_lerobot(os.path.join(d, "lerobot"), os.path.join(d, "l.zarr"))),
        "aloha_import": timed(lambda: import_aloha([os.path.join(d, "aloha")], os.path.join(d, "a.zarr"))),
    }
    fps = {k: n / v for k, v in t.items()}
    result = {"frames": n, "size": args.size, "frames_per_s": fps,
              "export_vs_raw_write": fps["robomimic_export"] / fps["raw_h5py_write"],
              "import_vs_raw_read": fps["robomimic_import"] / fps["raw_h5py_read"]}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
