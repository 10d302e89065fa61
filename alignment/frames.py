"""Episodes of an episode store as small frame arrays for the aligner.

Frames are resized to `size` x `size` (area interpolation) and kept as uint8 (T, H, W, 3); `to_tensor`
makes float32 (T, 3, H, W) in [0, 1]. Episodes are grouped by task: alignment pairs only episodes of
the same task. Where the store records `state`, an episode also carries its tool state (T, 4):
position xyz (world frame, metres) and gripper (0 open .. 1 closed), the training target of the
aligner's tool-state head (never an input: alignment itself sees frames only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipelines.interop.common import resize_frames
from pipelines.store import EpisodeStore


@dataclass
class Episode:
    store: str
    index: int  # episode index in its store
    task: str
    frames: np.ndarray  # (T, size, size, 3) uint8
    state: np.ndarray | None = None  # (T, 4) float32: tool xyz (world, m), gripper 0..1; None if not recorded


def load_episodes(path: str, size: int = 64, key: str = "rgb", tasks: set[str] | None = None,
                  min_frames: int = 4) -> list[Episode]:
    """Every (successful) demo of the store at `path`, resized (play episodes, `kind` = play, are no
    demos of their task and are skipped); episodes shorter than `min_frames` or of constant frames are
    an error (no alignment can be meaningful there)."""
    store = EpisodeStore.open(path, mode="r")
    if key not in store.keys:
        raise ValueError(f"{path} has no image key {key!r}; keys: {', '.join(store.keys)}")
    meta = store.meta_table()
    kinds = store.kinds()
    out = []
    for i in range(store.n_episodes):
        task = str(meta["task"][i])
        if kinds[i] == "play" or (tasks is not None and task not in tasks):
            continue
        sl = store.episode_slice(i)
        frames = resize_frames(store.frames(key, sl.start, sl.stop), size)
        if len(frames) < min_frames:
            raise ValueError(f"{path} episode {i} has {len(frames)} frames; alignment needs at least {min_frames}")
        if np.ptp(frames.reshape(len(frames), -1).astype(np.int16), axis=0).max() == 0:
            raise ValueError(f"{path} episode {i} is constant (every frame identical): nothing to align")
        state = None
        if "state" in store.keys:
            st = store.frames("state", sl.start, sl.stop)
            state = np.concatenate([st[:, :3], st[:, 6:7]], 1).astype(np.float32)
        out.append(Episode(path, i, task, frames, state))
    return out


def to_tensor(frames: np.ndarray):
    import torch

    return torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float().div_(255.0)
