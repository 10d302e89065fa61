"""ALOHA / ACT episodes (one HDF5 file per episode): import into an episode store.

Layout (tonyzhaozh/act `record_sim_episodes.py`, Interbotix aloha `record_episodes.py`), 50 Hz:

```
/ attrs: sim (bool), compress (bool, newer files)
action (T, 14)                     [left 6 joints + gripper, right 6 joints + gripper] commands
observations/qpos (T, 14)          measured joints, grippers normalised (1 = open)
observations/qvel (T, 14), observations/effort (T, 14, optional)
observations/images/<cam> (T, H, W, 3) uint8, or with compress: (T, padded) JPEG bytes and
compress_len (n_cams, T) the true byte lengths (cameras in the order of the images group)
```

ALOHA files hold no end-effector poses, so the store is action-free in our convention: `rgb`,
`joint_pos` (T, 14), `gripper` (T, 2) closing fractions (1 - normalised opening), `native_action`.
JPEG frames are decoded with OpenCV, which returns the channels in the order they were encoded
(ACT encodes and decodes with OpenCV on both sides, so the order is kept as recorded).
"""

from __future__ import annotations

import glob
import os

import numpy as np

from pipelines.interop.common import (ImportFormatError, ImportSummary, check_images, check_robot_name, open_hdf5,
                                      read, resample_indices, resize_frames, validate_episode, write_episodes)

ALOHA_FPS = 50.0
GRIPPER_COLUMNS = (6, 13)


def episode_files(paths: list[str]) -> list[str]:
    """Expand directories into their `episode_<i>.hdf5` files (numeric order)."""
    out = []
    for p in paths:
        if os.path.isdir(p):
            found = glob.glob(os.path.join(p, "episode_*.hdf5"))
            if not found:
                raise ImportFormatError(f"{p}: no episode_<i>.hdf5 files in this directory")
            out += sorted(found, key=lambda f: int("".join(c for c in os.path.basename(f) if c.isdigit()) or 0))
        else:
            out.append(p)
    return out


def import_aloha(paths: list[str], out: str, *, robot: str = "aloha", task: str = "imported",
                 camera: str | None = None, size: int | None = None, fps: float | None = None,
                 fps_in: float = ALOHA_FPS, overwrite: bool = False, progress=None) -> ImportSummary:
    robot = check_robot_name(robot)
    files = episode_files(paths)
    if not files:
        raise ImportFormatError("no ALOHA episode files given")
    fps = float(fps or fps_in)
    with open_hdf5(files[0]) as f:
        if "observations" not in f or "images" not in f["observations"]:
            raise ImportFormatError(f"{files[0]}: no observations/images group; keys: {sorted(f.keys())}")
        cams = list(f["observations/images"].keys())
        if not cams:
            raise ImportFormatError(f"{files[0]}: observations/images holds no camera")
    camera = camera or cams[0]
    if camera not in cams:
        raise ImportFormatError(f"{files[0]}: no camera {camera!r}; cameras: {cams}")
    summary = ImportSummary(out, "aloha")
    summary.keys_used = {"rgb": f"observations/images/{camera}", "joint_pos": "observations/qpos",
                         "gripper": "1 - observations/qpos[:, [6, 13]]", "native_action": "action"}
    summary.skipped["state"] = "ALOHA files hold no end-effector poses: imported without state/action"
    attrs = {"robot": robot, "fps": fps, "camera": {},
             "config": {"import": {"format": "aloha", "files": len(files), "camera": camera, "size": size,
                                   "fps_in": fps_in, "fps": fps, "task": task}},
             "import": {"format": "aloha", "keys_used": summary.keys_used}}

    def episodes():
        for i, path in enumerate(files):
            yield _episode(path, camera, cams, size, fps_in, fps), {
                "task": task, "variation": 0, "seed": i, "success": True,
                "scene_id": f"{task}/import/{os.path.basename(path)}", "source_file": os.path.basename(path)}

    write_episodes(out, attrs, episodes(), overwrite, summary, progress)
    return summary


def _episode(path: str, camera: str, cams: list[str], size, fps_in, fps) -> dict:
    with open_hdf5(path) as f:
        for key in ("action", "observations/qpos", f"observations/images/{camera}"):
            if key not in f:
                found = sorted(f.keys()) + [f"observations/{k}" for k in f.get("observations", {}).keys()]
                raise ImportFormatError(f"{path}: missing {key!r} (found {found})")
        qpos = read(f, "observations/qpos", path)
        if qpos.ndim != 2 or qpos.shape[1] <= max(GRIPPER_COLUMNS):
            raise ImportFormatError(f"{path}: observations/qpos must be (T, 14), got {qpos.shape}")
        images = read(f, f"observations/images/{camera}", path)
        if f.attrs.get("compress", False) or images.ndim == 2:
            if "compress_len" not in f:
                raise ImportFormatError(f"{path}: compressed images without 'compress_len'")
            lengths = read(f, "compress_len", path)
            order = list(f["observations/images"].keys())
            images = _decode_jpeg(images, lengths[order.index(camera)], path)
        images = check_images(images, f"{path}/observations/images/{camera}")
        n = len(qpos)
        if n < 2:
            raise ImportFormatError(f"{path}: {n} frame(s); an episode needs at least 2")
        idx = resample_indices(n, fps_in, fps)
        data = {"rgb": resize_frames(images[idx], size), "joint_pos": qpos[idx].astype(np.float32),
                "gripper": (1.0 - qpos[idx][:, list(GRIPPER_COLUMNS)]).astype(np.float32),
                "native_action": read(f, "action", path)[idx].astype(np.float32)}
    return validate_episode(data, path)


def _decode_jpeg(padded: np.ndarray, lengths: np.ndarray, path: str) -> np.ndarray:
    import cv2

    frames = []
    for t, (buf, n) in enumerate(zip(padded, lengths)):
        img = cv2.imdecode(np.asarray(buf[: int(n)], dtype=np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise ImportFormatError(f"{path}: frame {t} is not a decodable JPEG")
        frames.append(img)
    return np.stack(frames)
