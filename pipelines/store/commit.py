"""How writes to an episode store become visible: the writer lock, the episode commit, the staged
array replacement (`ArrayWriter`) and the crash recovery of an append-mode open.

Commit protocol (crash safety). `append_episode` writes the data rows, then the per-episode meta
entries, then `meta/episode_ends` last. The new `episode_ends` value is written into its chunk
*before* the array is grown, so the commit itself is one atomic replace of
`meta/episode_ends/zarr.json` (LocalStore writes files as temp file + rename). Readers bound every
array by `episode_ends`, never by the raw array length, so rows or meta entries of an episode that
was being written when the writer died are invisible; opening in append mode trims them, so a
resumed run never duplicates an episode. Protection is against killed processes, not power loss
(zarr does not fsync).

One writer per store: append mode takes an exclusive `flock` on the store directory (local paths),
so parallel generators must send finished episodes to one writing process.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import zarr

from pipelines.store.layout import StoreError, child_names, create_data_array, is_local, local_path, open_node
from pipelines.store.verify import diagnose

if TYPE_CHECKING:
    from pipelines.store.episodes import EpisodeStore

_STAGING = "_staging"          # root-level group holding arrays being rewritten by write_array


def lock(path: str) -> int:
    """Take the exclusive writer lock on a local store directory; returns the fd to close."""
    from pipelines.locking import DirectoryBusy, lock_directory

    try:
        return lock_directory(local_path(path), "store")
    except DirectoryBusy:
        raise StoreError(f"store {path} is open for writing by another process (one writer per store)") from None
    except OSError as e:
        raise StoreError(f"cannot open {path} for writing: {e.strerror}") from e


def committed_count(ends: np.ndarray, data_lens: Iterable[int], meta_lens: Iterable[int]) -> int:
    """Length of the longest prefix of `ends` that is a valid, fully written set of episodes."""
    data_lens, meta_lens = list(data_lens), list(meta_lens)
    limit_rows = min(data_lens) if data_lens else None
    limit_eps = min(meta_lens) if meta_lens else len(ends)
    n, prev = 0, 0
    for e in ends[: min(len(ends), limit_eps)]:
        e = int(e)
        if e <= prev or (limit_rows is not None and e > limit_rows):
            break
        n, prev = n + 1, e
    return n


def commit_value(ends: zarr.Array, n: int, value: int) -> None:
    """Set `ends[n] = value` and grow `ends` to n + 1 entries as one atomic metadata replace."""
    try:
        # The same array seen with n + 1 entries (its metadata with the new shape, its store path and
        # config): writing through it stores the chunk only, not the metadata.
        view = zarr.Array(zarr.AsyncArray(ends.metadata.update_shape((n + 1,)), ends.store_path, config=ends.config))
    except (AttributeError, TypeError):  # other zarr versions: two steps, see recover
        view = None
    if view is not None:
        view[n] = value          # into the chunk, beyond the visible shape: invisible to readers
        ends.resize((n + 1,))    # the commit
    else:
        ends.resize((n + 1,))
        ends[n] = value


def rollback(data: Iterable[zarr.Array], meta: Iterable[zarr.Array], n: int, start: int) -> None:
    """Best effort after a failed write: cut the `data` arrays back to `start` rows and the `meta`
    arrays (with `episode_ends`) back to `n` entries, the committed size."""
    for a in data:
        try:
            if a.shape[0] > start:
                a.resize((start,) + a.shape[1:])
        except Exception:  # noqa: BLE001 - the disk may still be full; readers ignore the rows
            pass
    for a in meta:
        try:
            if a.shape[0] > n:
                a.resize((n,))
        except Exception:  # noqa: BLE001
            pass


def recover(path: str, root: zarr.Group) -> None:
    """Append-mode open: undo whatever a killed writer left beyond the last committed episode."""
    local = is_local(path)
    if local:
        base = local_path(path)
        staging = base / _STAGING
        if staging.exists():
            for old in staging.glob("*.old"):  # killed between the two renames of write_array
                dst = base / "data" / old.name[:-4]
                if not dst.exists():
                    os.replace(old, dst)
            shutil.rmtree(staging)
        for p in base.rglob("*.partial"):      # zarr's temp files of a write that was killed
            p.unlink(missing_ok=True)
    try:
        meta, data = open_node(root, "meta"), open_node(root, "data")
    except Exception:  # noqa: BLE001 - damaged: diagnose says how
        meta = data = None
    if meta is not None and data is not None and _first_episode_pending(meta):  # no commit yet: the first append rebuilds the layout
        for g in (data, meta):
            for name in child_names(g):
                if name != "episode_ends":
                    _delete_child(g, name, path)
        ends_arr = meta["episode_ends"]
        if ends_arr.shape[0]:
            ends_arr.resize((0,))
        return
    problems = diagnose(root, path, decode=False, committed_only=True)
    if problems:
        raise StoreError(f"store {path} is damaged and cannot be appended to: {'; '.join(problems)}. "
                         "It can still be opened read-only; pass --overwrite to start again")
    ends_arr = meta["episode_ends"]
    ends = np.asarray(ends_arr[:], dtype=np.int64)
    if len(ends) >= 1 and int(ends[-1]) <= (int(ends[-2]) if len(ends) >= 2 else 0):
        ends_arr.resize((len(ends) - 1,))       # a two-step commit interrupted between its steps
        ends = ends[:-1]
    n, end = len(ends), int(ends[-1]) if len(ends) else 0
    for name in child_names(data):
        a = open_node(data, name)
        if a.shape[0] > end:
            a.resize((end,) + a.shape[1:])
    for name in child_names(meta):
        if name != "episode_ends":
            a = open_node(meta, name)
            if a.shape[0] > n:
                a.resize((n,))


def _first_episode_pending(meta: zarr.Group) -> bool:
    try:
        ends = np.asarray(open_node(meta, "episode_ends")[:])
    except Exception:  # noqa: BLE001 - damaged: let diagnose say so
        return False
    return len(ends) == 0 or (len(ends) == 1 and int(ends[0]) <= 0)


def _delete_child(group: zarr.Group, name: str, path: str) -> None:
    if is_local(path):
        shutil.rmtree(local_path(path) / group.path / name, ignore_errors=True)
    else:
        del group[name]


def _drop_empty_staging(base: Path) -> None:
    staging = base / _STAGING
    if staging.exists() and set(os.listdir(staging)) <= {"zarr.json"}:
        shutil.rmtree(staging, ignore_errors=True)


class ArrayWriter:
    """Streams rows of a replacement data array; see `EpisodeStore.array_writer`."""

    def __init__(self, store: EpisodeStore, key: str, frame_shape: tuple[int, ...], dtype: np.dtype):
        if key.startswith("rgb") and (dtype != np.uint8 or len(frame_shape) != 3 or frame_shape[-1] != 3):
            raise StoreError(f"data[{key!r}] must be (N, H, W, 3) uint8, got frames {frame_shape} {dtype}")
        self.store, self.key, self.frame_shape, self.dtype = store, key, frame_shape, dtype
        self.rows = 0
        self._local = is_local(store.path)
        self._arr: zarr.Array | None = None

    def __enter__(self) -> "ArrayWriter":
        st = self.store
        parent = st._root.require_group(_STAGING) if self._local else st._root["data"]
        name = self.key
        if name in parent:
            del parent[name]
        self._arr = create_data_array(parent, name, self.frame_shape, self.dtype)
        return self

    def write(self, rows: np.ndarray) -> None:
        """Append `rows` (shape (k,) + frame_shape) to the new array."""
        rows = np.asarray(rows)
        if rows.shape[1:] != self.frame_shape:
            raise StoreError(f"rows for {self.key!r} have frame shape {rows.shape[1:]}, expected {self.frame_shape}")
        if self.rows + len(rows) > self.store.n_frames:
            raise StoreError(f"{self.key!r}: more rows than the store's {self.store.n_frames} frames")
        a = self._arr
        try:
            a.resize((self.rows + len(rows),) + self.frame_shape)
            a[self.rows:] = rows.astype(self.dtype, copy=False)
        except OSError as e:
            raise StoreError(f"writing {self.key!r} to {self.store.path} failed ({e.strerror or e}); "
                             "the store is unchanged") from e
        self.rows += len(rows)

    def _discard(self) -> None:
        st = self.store
        if self._local:
            shutil.rmtree(local_path(st.path) / _STAGING / self.key, ignore_errors=True)
            _drop_empty_staging(local_path(st.path))
        else:
            try:
                del st._root["data"][self.key]
            except Exception:  # noqa: BLE001
                pass
            st._load()

    def __exit__(self, exc_type, exc, tb) -> None:
        st = self.store
        if exc_type is not None:
            self._discard()
            return
        if self.rows != st.n_frames:
            self._discard()
            raise StoreError(f"{self.key!r}: wrote {self.rows} rows, the store has {st.n_frames} frames; "
                             "the store is unchanged")
        if self._local:
            base = local_path(st.path)
            new, dst, old = base / _STAGING / self.key, base / "data" / self.key, base / _STAGING / f"{self.key}.old"
            if dst.exists():
                os.replace(dst, old)
            os.replace(new, dst)
            shutil.rmtree(old, ignore_errors=True)
            _drop_empty_staging(base)
        keys = sorted(set(st._attrs.get("data_keys", [])) | {self.key})
        st._root.attrs["data_keys"] = keys
        st._attrs["data_keys"] = keys
        st._load()
