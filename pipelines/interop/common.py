"""What every importer shares: HDF5 opening with clear errors, frame-rate resampling, image resizing,
the DESIGN.md state/action mapping, and writing validated episodes into a store.

Conventions (DESIGN.md): state = [x, y, z, roll, pitch, yaw, gripper] (m, rad extrinsic xyz, 0 open
.. 1 closed); action = difference of consecutive states (`pipelines.actions`); eef_pose = position
+ quaternion wxyz. A file without end-effector poses imports without `state`/`action` (an
action-free store, which is all a source embodiment needs); its own actions are kept as
`native_action`.
"""

from __future__ import annotations

import os
import re
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from pipelines.actions import actions_from_states
from pipelines.store import EpisodeStore

ROBOT_NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_\-]*$")


class ImportFormatError(ValueError):
    """The input file is not what the format promises (missing keys, bad shapes, not HDF5...)."""


def open_hdf5(path: str):
    """Open an HDF5 file for reading; a missing, non-HDF5 or truncated file is an `ImportFormatError`."""
    import h5py

    if not os.path.exists(path):
        raise ImportFormatError(f"{path}: no such file")
    if not h5py.is_hdf5(path):
        raise ImportFormatError(f"{path} is not an HDF5 file")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise ImportFormatError(f"{path}: cannot read the HDF5 file ({e}); is it truncated?") from None


def read(group, key: str, where: str) -> np.ndarray:
    """`group[key]` as an array; a truncated dataset is an `ImportFormatError` naming it."""
    try:
        return np.asarray(group[key][()])
    except (OSError, KeyError) as e:
        raise ImportFormatError(f"{where}: cannot read {key!r} ({e})") from None


def resample_indices(n: int, fps_in: float, fps_out: float) -> np.ndarray:
    """Frame indices of an `n`-frame episode at `fps_in` nearest to the ticks of `fps_out`."""
    if fps_in <= 0 or fps_out <= 0:
        raise ValueError(f"frame rates must be positive, got {fps_in} -> {fps_out}")
    if fps_out > fps_in:
        raise ValueError(f"cannot resample {fps_in} fps up to {fps_out} fps; choose --fps <= {fps_in:g}")
    duration = (n - 1) / fps_in
    ticks = np.arange(int(np.floor(duration * fps_out + 1e-9)) + 1) / fps_out
    return np.clip(np.round(ticks * fps_in).astype(int), 0, n - 1)


def check_images(frames: np.ndarray, where: str) -> np.ndarray:
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ImportFormatError(f"{where}: images must be (T, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    return frames


def resize_frames(frames: np.ndarray, size: int | None) -> np.ndarray:
    """Resize (T, H, W, 3) uint8 frames to size x size (area interpolation); None keeps them."""
    if size is None or frames.shape[1:3] == (size, size):
        return frames
    import cv2

    return np.stack([cv2.resize(f, (size, size), interpolation=cv2.INTER_AREA) for f in frames])


def view_names(camera: dict, first: str, wrist: str) -> list[str]:
    """The names an export gives the views a store's frames stack, top to bottom (`CameraSpec.views`):
    `[first]` for one view, `[first, wrist]` with the arm's eye-in-hand view below (`camera.wrist`;
    robomimic calls it `robot0_eye_in_hand`, LeRobot datasets `wrist`), `[first, first_twin]` with a
    twin view. `camera` is a store's `camera` attribute (empty for an imported store: one view)."""
    if camera.get("wrist"):
        return [first, wrist]
    if camera.get("twin_azimuth") is not None:
        return [first, f"{first}_twin"]
    return [first]


def split_views(frames: np.ndarray, n: int) -> list[np.ndarray]:
    """(T, n*h, W, 3) frames of `n` stacked views -> n arrays (T, h, W, 3), top to bottom."""
    return np.split(frames, n, axis=1) if n > 1 else [frames]


def stack_views(views: list[np.ndarray], where: str) -> np.ndarray:
    """The inverse of `split_views`: views of one width and length stacked top to bottom into one
    frame, as a store holds a wrist or twin camera's (an `ImportFormatError` when they do not fit)."""
    if len(views) == 1:
        return views[0]
    shapes = [v.shape for v in views]
    if len({(s[0], s[2]) for s in shapes}) > 1:
        raise ImportFormatError(f"{where}: views to stack need one length and width, got {shapes} "
                                f"(pass a size to resize each to size x size)")
    return np.concatenate(views, axis=1)


def state_from_pose(pos: np.ndarray, quat_wxyz: np.ndarray, gripper: np.ndarray) -> np.ndarray:
    """DESIGN.md state (T, 7) float32 from TCP position (T, 3) m, quaternion wxyz (T, 4) and gripper
    closing fraction (T,)."""
    rpy = Rotation.from_quat(np.asarray(quat_wxyz, dtype=np.float64), scalar_first=True).as_euler("xyz")
    return np.concatenate([pos, rpy, np.asarray(gripper).reshape(-1, 1)], axis=1).astype(np.float32)


def with_actions(data: dict) -> dict:
    """Add `action` (DESIGN.md convention) when the episode has a `state`."""
    if "state" in data:
        data["action"] = actions_from_states(data["state"]).astype(np.float32)
    return data


def check_robot_name(robot: str) -> str:
    robot = robot.lower()
    if not ROBOT_NAME_RE.match(robot):
        raise ValueError(f"robot name {robot!r}: use lower-case letters, digits, '_' or '-'")
    return robot


@dataclass
class ImportSummary:
    """What an import wrote and from which keys of the file."""

    store: str
    format: str
    episodes: int = 0
    frames: int = 0
    keys_used: dict[str, str] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    wall_s: float = 0.0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["frames_per_s"] = self.frames / max(self.wall_s, 1e-9)
        return d


def validate_episode(data: dict, where: str) -> dict:
    """Same length for every array, at least two frames (an episode of one frame has no motion)."""
    lengths = {k: len(v) for k, v in data.items()}
    if len(set(lengths.values())) != 1:
        raise ImportFormatError(f"{where}: arrays of different lengths {lengths}")
    n = next(iter(lengths.values()))
    if n < 2:
        raise ImportFormatError(f"{where}: {n} frame(s); an episode needs at least 2")
    for k, v in data.items():
        if v.dtype.kind == "f" and not np.isfinite(v).all():
            raise ImportFormatError(f"{where}: {k!r} holds NaN or infinite values")
    return data


def write_episodes(out: str, attrs: dict, episodes, overwrite: bool, summary: ImportSummary, progress=None) -> None:
    """Append `(data, meta)` pairs from the iterable `episodes` to a new store at `out`.

    Every episode is read and validated completely before it is appended (and appending commits
    atomically), so an import that fails part-way leaves only whole episodes in the store."""
    import time

    t0 = time.perf_counter()
    store = EpisodeStore.create(out, attrs, overwrite=overwrite)
    try:
        if store.n_episodes:
            raise ImportFormatError(f"{out} already holds {store.n_episodes} episodes; import into a new store "
                                    "or pass --overwrite")
        for data, meta in episodes:
            store.append_episode(data, meta)
            summary.episodes += 1
            summary.frames += len(next(iter(data.values())))
            if progress:
                progress({"episodes": summary.episodes, "frames": summary.frames})
    finally:
        store.close()
        summary.wall_s = time.perf_counter() - t0


@contextmanager
def written_beside(out: str) -> Iterator[str]:
    """The path `out.partial` to write an export into: on success it replaces `out` (a file or a
    folder), on any error (a damaged store, a full disk, Ctrl-C) it is deleted, so nothing
    half-written is ever left at either path."""
    tmp = f"{out}.partial"

    def discard():
        if os.path.isdir(tmp):
            shutil.rmtree(tmp, ignore_errors=True)
        elif os.path.exists(tmp):
            os.remove(tmp)

    discard()
    try:
        yield tmp
    except BaseException:
        discard()
        raise
    if os.path.isdir(out):
        shutil.rmtree(out)
    os.replace(tmp, out)


def export_source(store_path: str) -> EpisodeStore:
    """The episode store to export, read-only; a pairs store or an empty store is refused (an export
    of either would be a file of nothing)."""
    store = EpisodeStore.open(store_path, mode="r")
    if store.attrs.get("kind") == "pairs":
        raise ValueError(f"{store_path} is a pairs store (frame maps, no frames); export its source or "
                         f"target episode store ({store.attrs.get('source_store')} / {store.attrs.get('target_store')})")
    if store.n_episodes == 0:
        raise ValueError(f"{store_path} holds no episodes")
    return store
