"""LeRobot dataset v3.0 (huggingface/lerobot `codebase_version: "v3.0"`): export, and import back.

```
meta/info.json                         codebase_version, robot_type, totals, fps, splits, path templates, features
meta/stats.json                        per feature: min, max, mean, std, count, q01 q10 q50 q90 q99
meta/tasks.parquet                     index "task" (the task string) -> column task_index
meta/episodes/chunk-000/file-000.parquet   one row per episode: length, data/ and videos/ file indices,
                                       dataset_from_index / dataset_to_index, video from/to timestamps, stats/...
data/chunk-000/file-000.parquet        one row per frame: observation.state, action (fixed-size float32 lists),
                                       timestamp, frame_index, episode_index, index, task_index
videos/observation.images.<cam>/chunk-000/file-000.mp4   all episodes back to back (H.264, yuv420p)
```

Checked field by field against lerobot's `datasets/utils.py` (`DEFAULT_FEATURES`, path templates,
`create_empty_dataset_info`), `lerobot_dataset.py` (`_save_episode_data`/`_save_episode_video`/
`_save_episode_metadata`: episode columns and timestamps) and `compute_stats.py` (stats keys,
images per channel over sampled frames, /255, shape (3, 1, 1)). Videos are H.264 (lerobot's
default is AV1 via libsvtav1, which PyAV's wheels may lack; lerobot decodes any codec PyAV reads).

A file rolls over to the next index when it would exceed `data_files_size_in_mb` (parquet) or
`video_files_size_in_mb` (mp4), as lerobot does; chunk folders hold `chunks_size` files.
"""

from __future__ import annotations

import json
import os
import time
from fractions import Fraction

import numpy as np

from pipelines.interop.common import (ImportFormatError, ImportSummary, check_robot_name, export_source, split_views,
                                      stack_views, validate_episode, view_names, with_actions, write_episodes,
                                      written_beside)

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_FILES_MB = 100
VIDEO_FILES_MB = 500
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
IMAGE_STATS_FRAMES = 100  # frames sampled per episode for image statistics
DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
STATE_NAMES = ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
ACTION_NAMES = ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "dgripper"]


def _next_index(chunk: int, file: int) -> tuple[int, int]:
    file += 1
    if file >= CHUNKS_SIZE:
        return chunk + 1, 0
    return chunk, file


def _stats(x: np.ndarray) -> dict:
    """lerobot's per-feature statistics over axis 0 (vectors) as lists."""
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    out = {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0), "count": np.array([len(x)])}
    for q in QUANTILES:
        out[f"q{int(round(q * 100)):02d}"] = np.quantile(x, q, axis=0)
    return {k: v.tolist() for k, v in out.items()}


def _image_stats(frames: np.ndarray) -> dict:
    """Per-channel statistics of uint8 frames scaled to [0, 1], shapes (3, 1, 1) (lerobot's layout)."""
    idx = np.linspace(0, len(frames) - 1, min(len(frames), IMAGE_STATS_FRAMES)).round().astype(int)
    px = frames[idx].reshape(-1, 3).astype(np.float64) / 255.0
    out = {"min": px.min(0), "max": px.max(0), "mean": px.mean(0), "std": px.std(0)}
    for q in QUANTILES:
        out[f"q{int(round(q * 100)):02d}"] = np.quantile(px, q, axis=0)
    res = {k: v.reshape(3, 1, 1).tolist() for k, v in out.items()}
    res["count"] = [int(len(idx))]
    return res


def _combine(parts: list[dict]) -> dict:
    """Count-weighted combination of per-episode stats (lerobot's `aggregate_stats`; quantiles
    count-weighted averages, as lerobot approximates them)."""
    counts = np.array([p["count"][0] for p in parts], dtype=np.float64)
    w = counts / counts.sum()
    arr = {k: np.array([p[k] for p in parts], dtype=np.float64) for k in parts[0] if k != "count"}
    wb = w.reshape((-1,) + (1,) * (arr["mean"].ndim - 1))
    mean = (arr["mean"] * wb).sum(0)
    var = ((arr["std"] ** 2 + (arr["mean"] - mean) ** 2) * wb).sum(0)
    out = {"min": arr["min"].min(0), "max": arr["max"].max(0), "mean": mean, "std": np.sqrt(var)}
    for k in arr:
        if k.startswith("q"):
            out[k] = (arr[k] * wb).sum(0)
    res = {k: v.tolist() for k, v in out.items()}
    res["count"] = [int(counts.sum())]
    return res


class _VideoWriter:
    """Appends episodes to one H.264 stream per file; rolls over to a new file past the size limit."""

    def __init__(self, root: str, key: str, fps: int, width: int, height: int):
        self.root, self.key, self.fps, self.w, self.h = root, key, fps, width, height
        self.chunk, self.file = 0, -1
        self.container = None
        self._open_next()

    def _path(self) -> str:
        return os.path.join(self.root, VIDEO_PATH.format(video_key=self.key, chunk_index=self.chunk, file_index=self.file))

    def _open_next(self) -> None:
        import av

        self.close()
        if self.file >= 0:
            self.chunk, self.file = _next_index(self.chunk, self.file)
        else:
            self.file = 0
        os.makedirs(os.path.dirname(self._path()), exist_ok=True)
        self.container = av.open(self._path(), mode="w", options={"movflags": "+faststart"})
        self.stream = self.container.add_stream("libx264", rate=self.fps)
        self.stream.width, self.stream.height = self.w, self.h
        self.stream.pix_fmt = "yuv420p"
        self.stream.codec_context.time_base = Fraction(1, self.fps)
        self.stream.options = {"crf": "18", "g": "2"}
        self.frames = 0

    def add_episode(self, frames: np.ndarray) -> tuple[int, int, float, float]:
        """Append `frames`; returns (chunk, file, from_timestamp, to_timestamp) in s."""
        import av

        if self.frames and os.path.getsize(self._path()) >= VIDEO_FILES_MB * 1e6:
            self._open_next()
        start = self.frames
        for img in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            frame.pts = self.frames
            for packet in self.stream.encode(frame):
                self.container.mux(packet)
            self.frames += 1
        return self.chunk, self.file, start / self.fps, self.frames / self.fps

    def close(self) -> None:
        if self.container is not None:
            for packet in self.stream.encode():
                self.container.mux(packet)
            self.container.close()
            self.container = None


def export_lerobot(store_path: str, out: str, *, image_key: str = "rgb", camera_name: str = "front",
                   overwrite: bool = False, progress=None) -> dict:
    """Write the store as a LeRobot v3.0 dataset folder at `out` (written beside, then renamed). A
    frame of stacked views is one video feature per view (`view_names`): with the wrist camera
    `observation.images.<camera_name>` and `observation.images.wrist`."""
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    t0 = time.perf_counter()
    store = export_source(store_path)
    if os.path.exists(out) and not overwrite:
        raise ValueError(f"{out} exists; pass --overwrite to replace it")
    a, meta, keys = store.attrs, store.meta_table(), store.keys
    fps = int(round(float(a["fps"])))
    with written_beside(out) as tmp:   # out.partial, moved into place on success, deleted on an error
        os.makedirs(os.path.join(tmp, "meta"))
        views = view_names(a.get("camera") or {}, camera_name, "wrist") if image_key == "rgb" else [camera_name]
        vkeys = [f"observation.images.{v}" for v in views]   # one video feature per stacked view
        has_video, has_sa = image_key in keys, "state" in keys and "action" in keys
        features = {}
        if has_video:
            h, w = store.frames(image_key, 0, 1).shape[1:3]
            h //= len(views)
            for vkey in vkeys:
                features[vkey] = {"dtype": "video", "shape": [int(h), int(w), 3], "names": ["height", "width", "channels"],
                                  "info": {"video.height": int(h), "video.width": int(w), "video.codec": "h264",
                                           "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": fps,
                                           "video.channels": 3, "has_audio": False}}
        if has_sa:
            features["observation.state"] = {"dtype": "float32", "shape": [7], "names": STATE_NAMES}
            features["action"] = {"dtype": "float32", "shape": [7], "names": ACTION_NAMES}
        features.update(DEFAULT_FEATURES)
        vector_cols = [k for k in ("observation.state", "action") if k in features]

        tasks = sorted(set(meta["task"].tolist()))
        task_index = {t: i for i, t in enumerate(tasks)}
        videos = {vkey: _VideoWriter(tmp, vkey, fps, int(features[vkey]["shape"][1]), int(features[vkey]["shape"][0]))
                  for vkey in vkeys} if has_video else {}
        schema = pa.schema([(c, pa.list_(pa.float32(), 7)) for c in vector_cols] +
                           [("timestamp", pa.float32()), ("frame_index", pa.int64()), ("episode_index", pa.int64()),
                            ("index", pa.int64()), ("task_index", pa.int64())])
        data_chunk, data_file, writer, written_mb = 0, 0, None, 0.0
        episodes, ep_stats = [], []
        index = 0
        try:
            for e in range(store.n_episodes):
                ep = store.episode(e)
                n = int(meta["length"][e])
                ti = task_index[str(meta["task"][e])]
                cols = {"timestamp": (np.arange(n) / fps).astype(np.float32), "frame_index": np.arange(n),
                        "episode_index": np.full(n, e), "index": np.arange(index, index + n), "task_index": np.full(n, ti)}
                if has_sa:
                    cols["observation.state"], cols["action"] = ep["state"], ep["action"]
                arrays = [pa.FixedSizeListArray.from_arrays(pa.array(cols[c].astype(np.float32).reshape(-1)), 7)
                          for c in vector_cols]
                arrays += [pa.array(cols[c], type=schema.field(c).type) for c in
                           ("timestamp", "frame_index", "episode_index", "index", "task_index")]
                table = pa.Table.from_arrays(arrays, schema=schema)
                est_mb = table.nbytes / 1e6
                if writer is not None and written_mb + est_mb >= DATA_FILES_MB:
                    writer.close()
                    writer, written_mb = None, 0.0
                    data_chunk, data_file = _next_index(data_chunk, data_file)
                if writer is None:
                    path = os.path.join(tmp, DATA_PATH.format(chunk_index=data_chunk, file_index=data_file))
                    os.makedirs(os.path.dirname(path), exist_ok=True)
                    writer = pq.ParquetWriter(path, schema, compression="snappy", use_dictionary=True)
                writer.write_table(table)
                written_mb += est_mb
                stats = {k: _stats(cols[k]) for k in cols}
                row = {"episode_index": e, "tasks": [str(meta["task"][e])], "length": n,
                       "data/chunk_index": data_chunk, "data/file_index": data_file,
                       "dataset_from_index": index, "dataset_to_index": index + n}
                parts = split_views(ep[image_key], len(videos)) if videos else []
                for (vkey, video), frames_v in zip(videos.items(), parts):
                    c, f_, t_from, t_to = video.add_episode(frames_v)
                    row.update({f"videos/{vkey}/chunk_index": c, f"videos/{vkey}/file_index": f_,
                                f"videos/{vkey}/from_timestamp": t_from, f"videos/{vkey}/to_timestamp": t_to})
                    stats[vkey] = _image_stats(frames_v)
                row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
                for feat, st in stats.items():
                    for sk, sv in st.items():
                        row[f"stats/{feat}/{sk}"] = sv
                episodes.append(row)
                ep_stats.append(stats)
                index += n
                if progress:
                    progress({"episodes": e + 1, "frames": index})
        finally:
            if writer is not None:
                writer.close()
            for video in videos.values():
                video.close()

        ep_path = os.path.join(tmp, EPISODES_PATH.format(chunk_index=0, file_index=0))
        os.makedirs(os.path.dirname(ep_path), exist_ok=True)
        pa.Table.from_pylist(episodes).to_pandas().to_parquet(ep_path, index=False)
        pd.DataFrame({"task_index": np.arange(len(tasks), dtype=np.int64)},
                     index=pd.Index(tasks, name="task")).to_parquet(os.path.join(tmp, "meta", "tasks.parquet"))
        stats = {k: _combine([s[k] for s in ep_stats]) for k in ep_stats[0]}
        info = {"codebase_version": CODEBASE_VERSION, "robot_type": a.get("robot"), "total_episodes": store.n_episodes,
                "total_frames": index, "total_tasks": len(tasks), "chunks_size": CHUNKS_SIZE,
                "data_files_size_in_mb": DATA_FILES_MB, "video_files_size_in_mb": VIDEO_FILES_MB, "fps": fps,
                "splits": {"train": f"0:{store.n_episodes}"}, "data_path": DATA_PATH,
                "video_path": VIDEO_PATH if has_video else None, "features": features}
        for name, obj in (("info.json", info), ("stats.json", stats)):
            with open(os.path.join(tmp, "meta", name), "w") as f:
                json.dump(obj, f, indent=4, ensure_ascii=False)
    wall = time.perf_counter() - t0
    return {"out": out, "format": "lerobot", "episodes": store.n_episodes, "frames": index, "wall_s": wall,
            "frames_per_s": index / max(wall, 1e-9), "features": sorted(features)}


# ---------------------------------------------------------------------- import
def import_lerobot(root: str, out: str, *, robot: str | None = None, camera: str | None = None,
                   overwrite: bool = False, progress=None) -> ImportSummary:
    """Import a LeRobot v3.0 dataset folder (frames decoded from its videos at the episode timestamps).
    `camera`: the video feature (default the first); several, comma-separated
    (`observation.images.front,observation.images.wrist`), are stacked top to bottom into one frame."""
    import pandas as pd

    info_path = os.path.join(root, "meta", "info.json")
    if not os.path.exists(info_path):
        raise ImportFormatError(f"{root}: no meta/info.json (not a LeRobot dataset folder)")
    with open(info_path) as f:
        info = json.load(f)
    if info.get("codebase_version") != CODEBASE_VERSION:
        raise ImportFormatError(f"{root}: codebase_version {info.get('codebase_version')!r}; only v3.0 is read")
    feats = info["features"]
    videos = [k for k, v in feats.items() if v.get("dtype") == "video"]
    camera = camera or (videos[0] if videos else None)
    cameras = [c.strip() for c in camera.split(",")] if camera else []   # several: stacked top to bottom
    for c in cameras:
        if c not in videos:
            raise ImportFormatError(f"{root}: no video feature {c!r}; video features: {videos}")
    eps = pd.concat([pd.read_parquet(p) for p in sorted(_glob(root, "meta/episodes"))], ignore_index=True)
    tasks = pd.read_parquet(os.path.join(root, "meta", "tasks.parquet"))
    task_of = {int(i): str(t) for t, i in zip(tasks.index, tasks["task_index"])}
    frames = pd.concat([pd.read_parquet(p) for p in sorted(_glob(root, "data"))], ignore_index=True)
    summary = ImportSummary(out, "lerobot")
    if cameras:
        summary.keys_used["rgb"] = " + ".join(f"videos/{c}" for c in cameras) + (
            " (stacked top to bottom)" if len(cameras) > 1 else "")
    has_sa = "observation.state" in frames.columns
    if has_sa:
        summary.keys_used["state"] = "observation.state (7-D: ours; else kept as native_state)"
        summary.keys_used["action"] = "from consecutive states (DESIGN.md); the file's action as native_action"
    else:
        summary.skipped["state"] = "no observation.state: imported without state and action"
    robot = check_robot_name(robot or info.get("robot_type") or "imported")
    attrs = {"robot": robot, "fps": info["fps"], "camera": {},
             "config": {"import": {"format": "lerobot", "root": str(root), "camera": camera}},
             "import": {"format": "lerobot", "keys_used": summary.keys_used}}

    def episodes():
        for _, row in eps.sort_values("episode_index").iterrows():
            e = int(row["episode_index"])
            rows = frames[frames["episode_index"] == e].sort_values("frame_index")
            data = {}
            views = []
            for c in cameras:
                path = os.path.join(root, info["video_path"].format(
                    video_key=c, chunk_index=int(row[f"videos/{c}/chunk_index"]),
                    file_index=int(row[f"videos/{c}/file_index"])))
                views.append(_decode(path, float(row[f"videos/{c}/from_timestamp"]), len(rows), info["fps"]))
            if views:
                data["rgb"] = stack_views(views, f"{root} episode {e}")
            if has_sa:
                state = np.stack(rows["observation.state"].to_numpy()).astype(np.float32)
                if state.shape[1] == 7:  # our convention; actions follow from the states
                    data["state"] = state
                else:
                    data["native_state"] = state
                if "action" in rows.columns:
                    data["native_action"] = np.stack(rows["action"].to_numpy()).astype(np.float32)
            with_actions(data)
            if "action" in data and np.array_equal(data.get("native_action"), data["action"]):
                del data["native_action"]  # the file's actions are ours (a djepa export)
            task = task_of.get(int(rows["task_index"].iloc[0]), "imported")
            yield validate_episode(data, f"{root} episode {e}"), {
                "task": task, "variation": 0, "seed": e, "success": True, "scene_id": f"{task}/lerobot/{e}"}

    write_episodes(out, attrs, episodes(), overwrite, summary, progress)
    return summary


def _glob(root: str, sub: str) -> list[str]:
    import glob

    found = glob.glob(os.path.join(root, sub, "chunk-*", "file-*.parquet"))
    if not found:
        raise ImportFormatError(f"{root}: no {sub}/chunk-*/file-*.parquet files")
    return found


def _decode(path: str, t_from: float, n: int, fps: float) -> np.ndarray:
    """`n` frames of the video at `path` starting at `t_from` s (frame-accurate: by presentation index)."""
    import av

    first = int(round(t_from * fps))
    out = []
    with av.open(path) as c:
        stream = c.streams.video[0]
        for i, frame in enumerate(c.decode(stream)):
            if i >= first:
                out.append(frame.to_ndarray(format="rgb24"))
            if len(out) == n:
                break
    if len(out) != n:
        raise ImportFormatError(f"{path}: expected {n} frames from {t_from:.3f} s, decoded {len(out)}")
    return np.stack(out)
