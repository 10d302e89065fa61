"""`EpisodeStore`: an episode store opened for reading or appending.

The class a dataset is read and written through: `create` / `open`, the readers (`episode`,
`frames`, `meta_table`, `summary`, ...), all bounded by the committed `episode_ends`, and the writers
(`append_episode`, `write_array` / `array_writer`, `set_attrs`). The layout and the checks of an
episode are in `pipelines.store.layout`, how writes are committed and recovered in
`pipelines.store.commit`, damage detection in `pipelines.store.verify`.
"""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import zarr

from pipelines.store import commit
from pipelines.store.layout import (KEY_RE, ORIENTATION, StoreError, StoreMismatchError, check_episode_data,
                                    check_episode_meta, child_names, create_data_array, create_empty_layout,
                                    create_meta_array, episode_kinds, is_local, json_diff, jsonable, local_path,
                                    open_node, open_root, package_versions, writable, zarr_exists)
from pipelines.store.verify import missing_row_chunks, verify_store

LIFT_M = 0.03
"""An episode *lifts an object* when some task object's z (`object_pose`) rises more than this above
where the episode found it (m): `summary`'s `play_lifted`, how many play episodes picked a thing up."""


class EpisodeStore:
    """An episode store opened for reading (`mode="r"`) or appending (`mode="a"`).

    Build it with `EpisodeStore.create` or `EpisodeStore.open`. Everything a reader sees is bounded
    by the committed `episode_ends`. Use as a context manager (or call `close`) to release the
    writer lock.
    """

    def __init__(self, path: str, root: zarr.Group, mode: str):
        self.path = path
        self.mode = mode
        self._root = root
        self._lock_fd: int | None = None
        self._load()

    # ------------------------------------------------------------------------ construction
    @classmethod
    def create(cls, path: str | os.PathLike, attrs: dict, overwrite: bool = False) -> "EpisodeStore":
        """Create a store at `path` and open it for appending.

        `attrs` must hold `robot` (str), `fps` (recorded frames per second) and `config` (dict);
        `camera` (dict: intrinsics, extrinsics) and any other JSON-serialisable entries are kept.
        If a djepa store already exists at `path`: with `overwrite` it is deleted and recreated;
        otherwise, if its robot, fps and config equal the requested ones, it is opened for
        appending (resume); else `StoreMismatchError` names the differing fields.
        """
        path = os.fspath(path)
        for k in ("robot", "fps", "config"):
            if k not in attrs:
                raise StoreError(f"store attrs need {k!r} (got keys {sorted(attrs)})")
        if not isinstance(attrs["config"], Mapping):
            raise StoreError(f"store attrs['config'] must be a dict, got {type(attrs['config']).__name__}")
        if not (isinstance(attrs["fps"], (int, float, np.number)) and attrs["fps"] > 0):
            raise StoreError(f"store attrs['fps'] must be a positive number, got {attrs['fps']!r}")
        req = jsonable({k: v for k, v in attrs.items() if k not in ("format", "version")})
        req.setdefault("camera", {})
        req.setdefault("package_versions", package_versions())
        req["orientation"] = ORIENTATION

        local = is_local(path)
        lp = local_path(path) if local else None
        exists = lp.exists() if local else zarr_exists(path)
        if exists:
            if local and not lp.is_dir():
                raise StoreError(f"cannot create a store at {path}: it exists and is not a directory")
            is_zarr = (lp / "zarr.json").exists() if local else True
            if local and not is_zarr and any(lp.iterdir()):
                raise StoreError(f"cannot create a store at {path}: a non-empty directory that is not a Zarr "
                                 "store is there (it is not deleted, even with --overwrite)")
            if is_zarr and not overwrite:
                try:
                    old = open_root(path, "r")
                except StoreError as e:
                    raise StoreError(f"{e}; pass --overwrite to replace it") from e
                old_attrs = dict(old.attrs)
                diffs = []
                for k in ("robot", "fps"):
                    diffs += json_diff(old_attrs.get(k), req[k], k)
                diffs += json_diff(old_attrs.get("config"), req["config"], "config")
                if diffs:
                    raise StoreMismatchError(
                        f"store {path} was made with a different configuration ({'; '.join(diffs)}); "
                        "pass --overwrite to replace it, or write to another path",
                        [d.split(":", 1)[0] for d in diffs])
                return cls.open(path, mode="a")
            if is_zarr and overwrite:
                fd = commit.lock(path) if local else None
                try:
                    if local:
                        shutil.rmtree(lp)
                    else:
                        zarr.open_group(path, mode="w")
                except OSError as e:
                    raise StoreError(f"cannot delete the existing store at {path}: {e}") from e
                finally:
                    if fd is not None:
                        os.close(fd)
        try:
            if local:
                lp.mkdir(parents=True, exist_ok=True)
            create_empty_layout(path, req)
        except OSError as e:
            raise StoreError(f"cannot create a store at {path}: {e.strerror or e}") from e
        return cls.open(path, mode="a")

    @classmethod
    def open(cls, path: str | os.PathLike, mode: str = "r") -> "EpisodeStore":
        """Open an existing store for reading (`"r"`) or appending (`"a"`).

        Append mode takes the writer lock and trims whatever lies beyond the last committed episode
        (rows of a half-written episode, meta entries past `episode_ends`, an interrupted array
        rewrite). It refuses a damaged store (see `verify`); read mode opens it anyway.
        """
        path = os.fspath(path)
        if mode not in ("r", "a"):
            raise ValueError(f"mode must be 'r' or 'a', got {mode!r}")
        root = open_root(path, "r" if mode == "r" else "r+")
        if mode == "r":
            return cls(path, root, mode)
        fd = commit.lock(path) if is_local(path) else None
        try:
            commit.recover(path, root)
            store = cls(path, root, mode)
        except BaseException:
            if fd is not None:
                os.close(fd)
            raise
        store._lock_fd = fd
        return store

    def close(self) -> None:
        """Release the writer lock (append mode). Reading methods keep working."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> "EpisodeStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass

    def __len__(self) -> int:
        return self._n

    def __repr__(self) -> str:
        return f"EpisodeStore({self.path!r}, mode={self.mode!r}, episodes={self._n}, frames={self.n_frames})"

    # ------------------------------------------------------------------------ loading
    def _load(self) -> None:
        root = self._root
        self._attrs = dict(root.attrs)
        try:
            data, meta = open_node(root, "data"), open_node(root, "meta")
            ends_arr = open_node(meta, "episode_ends")
        except Exception as e:  # noqa: BLE001
            raise StoreError(f"{self.path} is damaged: cannot open data/, meta/ or meta/episode_ends ({e}); "
                             "`djepa data inspect` lists the damage") from e
        self._data: dict[str, zarr.Array] = {}
        for name in child_names(data):
            try:
                node = open_node(data, name)
            except Exception:  # noqa: BLE001 - damaged array: verify() reports it
                continue
            if isinstance(node, zarr.Array):
                self._data[name] = node
        self._meta: dict[str, zarr.Array] = {}
        for name in child_names(meta):
            if not name.startswith("episode_") or name == "episode_ends":
                continue
            try:
                node = open_node(meta, name)
            except Exception:  # noqa: BLE001
                continue
            if isinstance(node, zarr.Array):
                self._meta[name[len("episode_"):]] = node
        self._ends_arr = ends_arr
        ends = np.asarray(ends_arr[:], dtype=np.int64)
        self._n = commit.committed_count(ends, (a.shape[0] for a in self._data.values()),
                                   (a.shape[0] for a in self._meta.values()))
        self._ends = ends[: self._n].copy()
        self._scenes: set[tuple[str, int, int]] | None = None
        # read mode: per key, (frames it was listed at, row-chunk indices without a chunk file)
        self._missing: dict[str, tuple[int, set[int]]] = {}
        if self.mode == "a":
            self._data = {k: writable(a) for k, a in self._data.items()}
            self._meta = {k: writable(a) for k, a in self._meta.items()}
            self._ends_arr = writable(ends_arr)

    def refresh(self) -> None:
        """Re-read the store from storage (a reader following a live writer)."""
        self._root = zarr.open_group(self.path, mode="r" if self.mode == "r" else "r+")
        self._load()

    # ------------------------------------------------------------------------ readers
    @property
    def attrs(self) -> dict:
        """Root attributes (format, version, robot, camera, fps, config, package_versions, ...)."""
        return dict(self._attrs)

    @property
    def n_episodes(self) -> int:
        """Number of committed episodes."""
        return self._n

    @property
    def n_frames(self) -> int:
        """Number of committed frames (rows of every data array that readers may use)."""
        return int(self._ends[-1]) if self._n else 0

    @property
    def episode_ends(self) -> np.ndarray:
        """Cumulative frame counts of the committed episodes, int64, shape (n_episodes,)."""
        return self._ends.copy()

    @property
    def keys(self) -> list[str]:
        """Names of the data arrays."""
        return sorted(self._data)

    def episode_slice(self, i: int) -> slice:
        """Rows of episode `i` (negative counts from the end) in every data array."""
        n = self._n
        if not -n <= i < n:
            raise IndexError(f"episode {i} out of range: the store has {n} episodes")
        i %= n
        return slice(int(self._ends[i - 1]) if i else 0, int(self._ends[i]))

    def episode(self, i: int, keys: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """Every data array (or only `keys`) sliced to episode `i`."""
        sl = self.episode_slice(i)
        return {k: self._read(k, sl.start, sl.stop) for k in (self.keys if keys is None else keys)}

    def frames(self, key: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows `[start, stop)` of data array `key`, within the committed frames. A damaged store is
        refused with the damage named (`StoreError`), never read as zeros: a chunk file that is
        missing (read mode) or fails to decode."""
        n = self.n_frames
        stop = n if stop is None else stop
        if not 0 <= start <= stop <= n:
            raise IndexError(f"frames [{start}, {stop}) out of range: the store has {n} committed frames")
        return self._read(key, start, stop)

    def _read(self, key: str, start: int, stop: int) -> np.ndarray:
        a = self._array(key)
        c0 = a.chunks[0]
        if self.mode == "r" and stop > start:   # zarr reads a missing chunk as its fill value: refuse instead
            if self._missing.get(key, (-1,))[0] != self.n_frames:   # one listing per array (and per refresh)
                self._missing[key] = (self.n_frames, set(missing_row_chunks(a, self.n_frames)))
            gone = sorted(self._missing[key][1] & set(range(start // c0, math.ceil(stop / c0))))
            if gone:
                raise StoreError(f"store {self.path} is damaged: data/{key} has no chunk file for rows "
                                 f"{gone[0] * c0}..{min(stop, (gone[0] + 1) * c0) - 1} "
                                 f"(`djepa data inspect` lists the damage)")
        try:
            return a[start:stop]
        except Exception as e:  # noqa: BLE001 - a corrupt chunk (zstd, truncated file), named
            raise StoreError(f"store {self.path} is damaged: data/{key} rows {start}..{stop - 1} fail to decode "
                             f"({type(e).__name__}: {e}; `djepa data inspect` lists the damage)") from None

    def meta_table(self) -> dict[str, np.ndarray]:
        """Per-episode fields (task, variation, seed, length, success, scene_id, extras), each of
        length `n_episodes`; strings as numpy `str` arrays."""
        out = {}
        for k, a in sorted(self._meta.items()):
            v = a[: self._n]
            if v.dtype.kind == "T":
                v = np.array(v.tolist(), dtype=str)
            out[k] = v
        return out

    def kinds(self) -> np.ndarray:
        """Per-episode kind, "demo", "play" or "onpolicy" (`str` array of length `n_episodes`); see `episode_kinds`."""
        return episode_kinds(self.meta_table(), self._n)

    def scene_ids(self) -> set[str]:
        """Scene ids of the committed episodes."""
        return set(self.meta_table().get("scene_id", np.array([], dtype=str)).tolist())

    def has_scene(self, task: str, variation: int, seed: int) -> bool:
        """Whether a committed episode has this `(task, variation, seed)` (for resuming a run)."""
        if self._scenes is None:
            t = self.meta_table()
            self._scenes = {(str(a), int(b), int(c)) for a, b, c in
                            zip(t.get("task", []), t.get("variation", []), t.get("seed", []))}
        return (task, int(variation), int(seed)) in self._scenes

    def summary(self) -> dict:
        """robot, fps, resolution [H, W] (if rgb), episodes, frames, keys, tasks
        {task: {"episodes": n, "success": fraction, "demo": n, "play": n, "play_lifted": n, "onpolicy": n}}, path
        (`play_lifted`: play episodes that lift an object, `LIFT_M`; 0 without `object_pose`)."""
        t = self.meta_table()
        tasks: dict[str, dict] = {}
        if self._n and "task" in t:
            succ = t.get("success", np.zeros(self._n, bool)).astype(bool)
            kinds = episode_kinds(t, self._n)
            lifted = self._lifted(t, kinds == "play")
            for name in sorted(set(t["task"].tolist())):
                m = t["task"] == name
                tasks[name] = {"episodes": int(m.sum()), "success": float(succ[m].mean()),
                               "demo": int((m & (kinds == "demo")).sum()), "play": int((m & (kinds == "play")).sum()),
                               "play_lifted": int((m & lifted).sum()), "onpolicy": int((m & (kinds == "onpolicy")).sum())}
        out = {
            "path": self.path,
            "robot": self._attrs.get("robot"),
            "fps": self._attrs.get("fps"),
            "episodes": self._n,
            "frames": self.n_frames,
            "keys": self.keys,
            "tasks": tasks,
        }
        if "rgb" in self._data:
            out["resolution"] = [int(self._data["rgb"].shape[1]), int(self._data["rgb"].shape[2])]
        return out

    def _lifted(self, meta: dict, which: np.ndarray) -> np.ndarray:
        """(n_episodes,) bool: episode i is in `which` and lifts one of its `n_objects` objects."""
        out = np.zeros(self._n, bool)
        if not which.any() or "object_pose" not in self._data:
            return out
        z = self._array("object_pose")[: self.n_frames, :, 2]
        n_obj = meta.get("n_objects", np.full(self._n, z.shape[1]))
        for i in np.flatnonzero(which):
            ep = z[self.episode_slice(int(i)), : int(n_obj[i])]
            out[i] = ep.size > 0 and bool((ep - ep[0] > LIFT_M).any())
        return out

    def verify(self, deep: bool = False) -> list[str]:
        """Check the store on storage; returns one line per problem (empty list = healthy).

        Checks the groups and every array's zarr.json, that `episode_ends` is positive and strictly
        increasing, that every data array and meta field covers the committed episodes, that every
        chunk of the committed rows exists, and that the chunks of the last episode decode (all
        chunks with `deep`).
        """
        return verify_store(self.path, deep=deep)

    def _array(self, key: str) -> zarr.Array:
        try:
            return self._data[key]
        except KeyError:
            raise KeyError(f"no data array {key!r} in {self.path}; keys: {', '.join(self.keys)}") from None

    # ------------------------------------------------------------------------ writers
    def _check_writable(self) -> None:
        if self.mode != "a":
            raise StoreError(f"store {self.path} is open read-only; open it with mode='a' to write")

    def append_episode(self, data: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> int:
        """Append one episode and commit it; returns its index.

        `data`: arrays with the same first-axis length L >= 1 (recorded frames); after the first
        episode the keys, trailing shapes and dtype kinds must match the store. `meta`: `task`
        (str), `variation` (int), `seed` (int), `success` (bool), optionally `scene_id` (str,
        default `scene_id(task, variation, seed)`), `length` (must equal L if given) and extra
        scalar fields (fixed by the first episode).
        """
        self._check_writable()
        arrays = check_episode_data(data, self._n, self._data, self.path)
        L = next(iter(arrays.values())).shape[0]
        row = check_episode_meta(meta, L, self._n, self._meta, self.path)
        n, start = self._n, self.n_frames
        try:
            if n == 0:
                self._reset_layout(arrays, row)
            for k, a in arrays.items():
                dst = self._data[k]
                dst.resize((start + L,) + dst.shape[1:])
                dst[start:start + L] = a
            for k, v in row.items():
                dst = self._meta[k]
                dst.resize((n + 1,))
                dst[n] = v
            commit.commit_value(self._ends_arr, n, start + L)
        except OSError as e:
            commit.rollback(self._data.values(), [*self._meta.values(), self._ends_arr], n, start)
            last = f"episode {n - 1} ({n} complete episodes)" if n else "no episode (it is empty)"
            raise StoreError(f"writing episode {n} to {self.path} failed ({e.strerror or e}); "
                             f"the store remains readable up to {last}") from e
        self._ends = np.append(self._ends, np.int64(start + L))
        self._n = n + 1
        if self._scenes is not None:
            self._scenes.add((row["task"], int(row["variation"]), int(row["seed"])))
        return n

    def _reset_layout(self, arrays: dict[str, np.ndarray], row: dict[str, Any]) -> None:
        """Before the first episode: (re)create the data and meta arrays for its keys."""
        data, meta = self._root["data"], self._root["meta"]
        for k in list(self._data):
            del data[k]
        for k in list(self._meta):
            del meta[f"episode_{k}"]
        self._data, self._meta = {}, {}
        for k, a in arrays.items():
            self._data[k] = create_data_array(data, k, a.shape[1:], a.dtype)
        for k, v in row.items():
            self._meta[k] = create_meta_array(meta, k, v)
        self._root.attrs["data_keys"] = sorted(arrays)
        self._attrs["data_keys"] = sorted(arrays)

    def write_array(self, key: str, array: np.ndarray) -> None:
        """Create or replace data array `key` with `array` (first axis = all `n_frames` frames).

        The new array is written under `_staging/` and then renamed into `data/` (see
        `array_writer`), so readers see the old or the new array, never a half-written one.
        """
        array = np.asarray(array)
        with self.array_writer(key, array.shape[1:], array.dtype) as w:
            w.write(array)

    def array_writer(self, key: str, frame_shape: tuple[int, ...], dtype) -> commit.ArrayWriter:
        """A context manager that streams a replacement for data array `key`, e.g. one episode at a
        time from a re-render stage:

            with store.array_writer("rgb_256", (256, 256, 3), np.uint8) as w:
                for i in range(store.n_episodes):
                    w.write(render(store.episode(i)))

        On a clean exit with exactly `n_frames` rows written the array is swapped in: a rename of
        its directory (local stores; a previous array of that name is moved aside first and deleted
        after). On an exception, nothing changes. A run killed mid-way leaves `_staging/`, which the
        next append-mode open deletes (or, if killed between the two renames, uses to restore the
        old array). Non-local stores are written in place (not atomic).
        """
        self._check_writable()
        if not KEY_RE.match(key) or key.startswith("_"):
            raise StoreError(f"invalid data key {key!r}")
        return commit.ArrayWriter(self, key, tuple(int(s) for s in frame_shape), np.dtype(dtype))

    def set_attrs(self, updates: Mapping[str, Any]) -> None:
        """Merge `updates` into the root attributes (not `format`, `version` or `data_keys`)."""
        self._check_writable()
        bad = {"format", "version", "data_keys"} & set(updates)
        if bad:
            raise StoreError(f"attributes {sorted(bad)} are managed by the store")
        upd = jsonable(dict(updates))
        self._root.attrs.update(upd)
        self._attrs.update(upd)
