"""The episode store: one Zarr v3 group per dataset, in diffusion_policy's replay-buffer layout.

```
<store>.zarr/            attrs: format="djepa-episodes", version, robot, camera, fps, config,
                                package_versions, orientation, data_keys
  data/<key>             time-concatenated arrays, first axis = recorded frames:
                         rgb (N,H,W,3) uint8, state (N,7) float32, action (N,7) float32,
                         joint_pos (N,J), eef_pose (N,7), gripper (N,), object_pose (N,K,7),
                         sim_state (N,S) float64, ...
  meta/episode_ends      int64, cumulative frame counts; episode i is rows [ends[i-1], ends[i])
  meta/episode_<field>   one entry per episode: task (str), variation (int), seed (int),
                         length (int, frames), success (bool), scene_id (str), extra scalars
```

Units follow DESIGN.md: world frame, metres, radians; orientations are unit quaternions in
MuJoCo's (w, x, y, z) order (recorded in the `orientation` attribute); gripper in [0, 1]; the first
axis of every data array counts recorded frames at `attrs["fps"]` frames per second.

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

Strings: meta strings use zarr's variable-length `string` data type (numpy `StringDType`, codec
`vlen-utf8`), which zarr 3.1.6 writes without warnings; fixed-width `<U..` has no Zarr v3 spec and
warns. `meta_table()` returns them as ordinary fixed-width numpy `str` arrays.

Compression: zstd level 3 on whole chunks (rgb: blocks of up to 32 frames, <= 8 MiB). Measured
with `append_episode` on rendered scene frames, 80-frame episodes with state, action, joint_pos
and a 60-D sim_state, 2-core CPU: 128x128 ~2100 frames/s (37 ms per episode), 16x smaller than raw;
256x256 ~900 frames/s, 17x. blosc-lz4 appended no faster (1950 / 640 frames/s) and compressed
only 2.9x / 1.6x: its small blocks miss the frame-to-frame redundancy that zstd finds in a chunk.
Either way writing is far from the bottleneck next to rendering (~75 fps per core).
"""

from __future__ import annotations

import math
import os
import re
import shutil
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import ZstdCodec

FORMAT = "djepa-episodes"
VERSION = 1
ORIENTATION = "quaternion wxyz (MuJoCo)"

REQUIRED_META = ("task", "variation", "seed", "length", "success", "scene_id")
_META_TYPES = {"task": str, "variation": int, "seed": int, "length": int, "success": bool, "scene_id": str}
# Data keys with a fixed dtype (others keep the dtype of the first episode written).
CANONICAL_DTYPES = {"state": np.float32, "action": np.float32, "sim_state": np.float64}
# Keys whose per-frame shape depends on the scene (MuJoCo state size, number of task objects): one
# store holds episodes of several tasks, so these are zero-padded to the largest shape seen, the
# array growing when a larger episode arrives. Episodes record their true size in meta
# (`sim_state_size`, `n_objects`).
PADDED_KEYS = frozenset({"sim_state", "object_pose"})
_PACKAGES = ("demo-jepa", "numpy", "zarr", "mujoco", "robosuite", "mink", "ompl", "av")

_COMPRESSOR = ZstdCodec(level=3)
_IMAGE_CHUNK_BYTES = 8 << 20   # rgb-like arrays: at most 32 frames and ~8 MiB per chunk
_ARRAY_CHUNK_BYTES = 1 << 20   # other data arrays: ~1 MiB per chunk, 64..8192 rows
_META_CHUNK = 4096             # episodes per meta chunk
_ENDS_CHUNK = 65536            # episodes per episode_ends chunk (one chunk in practice)
_STAGING = "_staging"          # root-level group holding arrays being rewritten by write_array
_KEY_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")


class StoreError(ValueError):
    """The path is not a usable episode store, or a write to it failed."""


class StoreMismatchError(StoreError):
    """An existing store was made with a different configuration; `fields` lists what differs."""

    def __init__(self, message: str, fields: list[str]):
        super().__init__(message)
        self.fields = fields


def scene_id(task: str, variation: int, seed: int) -> str:
    """The id of a scene `(task, variation, seed)`, e.g. ``"lift/v0/s3"``."""
    return f"{task}/v{int(variation)}/s{int(seed)}"


def episode_kinds(meta: Mapping[str, np.ndarray], n: int) -> np.ndarray:
    """The per-episode `kind` ("demo": a task demonstration, "play": task-agnostic play, see
    `pipelines.play`) of `n` episodes from their `meta_table()`, as a `str` array. Stores written
    before play episodes existed have no `kind` field: all their episodes are demos."""
    if "kind" in meta:
        return np.asarray(meta["kind"][:n], dtype=str)
    return np.full(n, "demo")


def package_versions() -> dict[str, str]:
    """Installed versions of the packages that shape a dataset (absent ones are skipped)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in _PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            pass
    return out


# ---------------------------------------------------------------------------------------- helpers
def _jsonable(x: Any) -> Any:
    """`x` as plain JSON types (tuples -> lists, numpy scalars/arrays -> Python, paths -> str)."""
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    raise TypeError(f"store attribute value {x!r} ({type(x).__name__}) is not JSON-serialisable")


def _diff(a: Any, b: Any, where: str) -> list[str]:
    """Human-readable differences between two JSON values (`a` = store, `b` = requested)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b), key=str):
            if k not in a:
                out.append(f"{where}.{k}: not in store, requested {b[k]!r}")
            elif k not in b:
                out.append(f"{where}.{k}: store has {a[k]!r}, not in request")
            else:
                out.extend(_diff(a[k], b[k], f"{where}.{k}"))
        return out
    if a != b:
        return [f"{where}: store has {a!r}, requested {b!r}"]
    return []


def _is_local(path: str) -> bool:
    return "://" not in path or path.startswith("file://")


def _local_path(path: str) -> Path:
    return Path(path[len("file://"):] if path.startswith("file://") else path)


def _stored_keys(arr: zarr.Array) -> set[str]:
    """Every object key stored under `arr` (chunk keys relative to the array, plus zarr.json)."""
    from zarr.core.sync import sync

    store, prefix = arr.store_path.store, arr.store_path.path + "/"

    async def collect():
        return {k[len(prefix):] async for k in store.list_prefix(prefix)}

    return sync(collect())


def _child_names(group: zarr.Group) -> list[str]:
    """Names of the direct children of `group` on storage, including ones zarr cannot open."""
    from zarr.core.sync import sync

    store, prefix = group.store_path.store, group.store_path.path

    async def collect():
        return sorted([k async for k in store.list_dir(prefix)])

    return [n for n in sync(collect()) if n != "zarr.json" and not n.endswith(".partial")]


def _open_node(group: zarr.Group, name: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return group[name]


def _writable(arr: zarr.Array) -> zarr.Array:
    # zarr 3 skips chunks equal to the fill value by default; verify() checks that every chunk of a
    # committed episode exists, so write them all (all-black frames included).
    return arr.with_config({"write_empty_chunks": True})


def _chunk_rows(tail: tuple[int, ...], itemsize: int) -> int:
    row = max(1, math.prod(tail) * itemsize)
    if len(tail) >= 3:  # images: a block of frames per chunk
        return int(max(1, min(32, _IMAGE_CHUNK_BYTES // row)))
    rows = max(1, _ARRAY_CHUNK_BYTES // row)
    return int(min(8192, max(64, 1 << (rows.bit_length() - 1))))


def _meta_dtype(value: Any):
    if isinstance(value, (bool, np.bool_)):
        return np.dtype(bool)
    if isinstance(value, (int, np.integer)):
        return np.dtype(np.int64)
    if isinstance(value, (float, np.floating)):
        return np.dtype(np.float64)
    if isinstance(value, str):
        return str
    raise StoreError(f"meta values must be str, int, float or bool scalars, got {value!r}")


def _as_scalar(value: Any) -> Any:
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if isinstance(value, np.generic):
        value = value.item()
    return value


def _committed_count(ends: np.ndarray, data_lens: Iterable[int], meta_lens: Iterable[int]) -> int:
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


def _open_root(path: str, mode: str) -> zarr.Group:
    if _is_local(path) and not _local_path(path).exists():
        raise StoreError(f"no episode store at {path}: the path does not exist")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            root = zarr.open_group(path, mode=mode)
    except Exception as e:  # noqa: BLE001 - zarr raises many types for a non-store
        raise StoreError(f"{path} is not a Zarr v3 episode store (cannot open its group: {e})") from e
    fmt = root.attrs.get("format")
    if fmt != FORMAT:
        raise StoreError(f"{path} is a Zarr group but not a djepa episode store (format={fmt!r}, expected {FORMAT!r})")
    ver = root.attrs.get("version")
    if not isinstance(ver, int) or ver > VERSION:
        raise StoreError(f"{path} has store version {ver!r}; this toolkit reads versions <= {VERSION}")
    return root


# ------------------------------------------------------------------------------------ the store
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
        req = _jsonable({k: v for k, v in attrs.items() if k not in ("format", "version")})
        req.setdefault("camera", {})
        req.setdefault("package_versions", package_versions())
        req["orientation"] = ORIENTATION

        local = _is_local(path)
        lp = _local_path(path) if local else None
        exists = lp.exists() if local else _zarr_exists(path)
        if exists:
            if local and not lp.is_dir():
                raise StoreError(f"cannot create a store at {path}: it exists and is not a directory")
            is_zarr = (lp / "zarr.json").exists() if local else True
            if local and not is_zarr and any(lp.iterdir()):
                raise StoreError(f"cannot create a store at {path}: a non-empty directory that is not a Zarr "
                                 "store is there (it is not deleted, even with --overwrite)")
            if is_zarr and not overwrite:
                try:
                    old = _open_root(path, "r")
                except StoreError as e:
                    raise StoreError(f"{e}; pass --overwrite to replace it") from e
                old_attrs = dict(old.attrs)
                diffs = []
                for k in ("robot", "fps"):
                    diffs += _diff(old_attrs.get(k), req[k], k)
                diffs += _diff(old_attrs.get("config"), req["config"], "config")
                if diffs:
                    raise StoreMismatchError(
                        f"store {path} was made with a different configuration ({'; '.join(diffs)}); "
                        "pass --overwrite to replace it, or write to another path",
                        [d.split(":", 1)[0] for d in diffs])
                return cls.open(path, mode="a")
            if is_zarr and overwrite:
                fd = _lock(path) if local else None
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
            root = zarr.open_group(path, mode="w")
            root.create_group("data")
            meta = root.create_group("meta")
            meta.create_array("episode_ends", shape=(0,), dtype=np.int64, chunks=(_ENDS_CHUNK,),
                              compressors=[_COMPRESSOR], fill_value=0)
            # The format marker goes last: a create killed half-way is not mistaken for a store.
            root.attrs.update({"format": FORMAT, "version": VERSION, **req, "data_keys": []})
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
        root = _open_root(path, "r" if mode == "r" else "r+")
        if mode == "r":
            return cls(path, root, mode)
        fd = _lock(path) if _is_local(path) else None
        try:
            _recover(path, root)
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
            data, meta = _open_node(root, "data"), _open_node(root, "meta")
            ends_arr = _open_node(meta, "episode_ends")
        except Exception as e:  # noqa: BLE001
            raise StoreError(f"{self.path} is damaged: cannot open data/, meta/ or meta/episode_ends ({e}); "
                             "`djepa data inspect` lists the damage") from e
        self._data: dict[str, zarr.Array] = {}
        for name in _child_names(data):
            try:
                node = _open_node(data, name)
            except Exception:  # noqa: BLE001 - damaged array: verify() reports it
                continue
            if isinstance(node, zarr.Array):
                self._data[name] = node
        self._meta: dict[str, zarr.Array] = {}
        for name in _child_names(meta):
            if not name.startswith("episode_") or name == "episode_ends":
                continue
            try:
                node = _open_node(meta, name)
            except Exception:  # noqa: BLE001
                continue
            if isinstance(node, zarr.Array):
                self._meta[name[len("episode_"):]] = node
        self._ends_arr = ends_arr
        ends = np.asarray(ends_arr[:], dtype=np.int64)
        self._n = _committed_count(ends, (a.shape[0] for a in self._data.values()),
                                   (a.shape[0] for a in self._meta.values()))
        self._ends = ends[: self._n].copy()
        self._scenes: set[tuple[str, int, int]] | None = None
        # read mode: per key, (frames it was listed at, row-chunk indices without a chunk file)
        self._missing: dict[str, tuple[int, set[int]]] = {}
        if self.mode == "a":
            self._data = {k: _writable(a) for k, a in self._data.items()}
            self._meta = {k: _writable(a) for k, a in self._meta.items()}
            self._ends_arr = _writable(ends_arr)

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
                self._missing[key] = (self.n_frames, set(_missing_row_chunks(a, self.n_frames)))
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
        """Per-episode kind, "demo" or "play" (`str` array of length `n_episodes`); see `episode_kinds`."""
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
        {task: {"episodes": n, "success": fraction, "demo": n, "play": n}}, path."""
        t = self.meta_table()
        tasks: dict[str, dict] = {}
        if self._n and "task" in t:
            succ = t.get("success", np.zeros(self._n, bool)).astype(bool)
            kinds = episode_kinds(t, self._n)
            for name in sorted(set(t["task"].tolist())):
                m = t["task"] == name
                tasks[name] = {"episodes": int(m.sum()), "success": float(succ[m].mean()),
                               "demo": int((m & (kinds == "demo")).sum()), "play": int((m & (kinds == "play")).sum())}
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
        arrays = self._validate_data(data)
        L = next(iter(arrays.values())).shape[0]
        row = self._validate_meta(meta, L)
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
            _commit_value(self._ends_arr, n, start + L)
        except OSError as e:
            self._rollback(n, start)
            last = f"episode {n - 1} ({n} complete episodes)" if n else "no episode (it is empty)"
            raise StoreError(f"writing episode {n} to {self.path} failed ({e.strerror or e}); "
                             f"the store remains readable up to {last}") from e
        self._ends = np.append(self._ends, np.int64(start + L))
        self._n = n + 1
        if self._scenes is not None:
            self._scenes.add((row["task"], int(row["variation"]), int(row["seed"])))
        return n

    def _validate_data(self, data: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        if not data:
            raise StoreError("an episode needs at least one data array")
        arrays = {}
        for k, v in data.items():
            if not isinstance(k, str) or not _KEY_RE.match(k) or k.startswith("_"):
                raise StoreError(f"invalid data key {k!r}: use letters, digits, '_', '.', '-'")
            a = np.asarray(v)
            if a.ndim < 1:
                raise StoreError(f"data[{k!r}] must have a frame axis, got a scalar")
            if a.dtype.kind not in "biuf":
                raise StoreError(f"data[{k!r}] must be numeric or bool, got dtype {a.dtype}")
            if k.startswith("rgb") and (a.dtype != np.uint8 or a.ndim != 4 or a.shape[-1] != 3):
                raise StoreError(f"data[{k!r}] must be (L, H, W, 3) uint8, got {a.shape} {a.dtype}")
            arrays[k] = a
        lens = {k: a.shape[0] for k, a in arrays.items()}
        if len(set(lens.values())) != 1:
            raise StoreError(f"data arrays of one episode must have the same length, got {lens}")
        if next(iter(lens.values())) < 1:
            raise StoreError("an episode needs at least one frame")
        if self._n == 0:
            return {k: a.astype(CANONICAL_DTYPES.get(k, a.dtype), copy=False) for k, a in arrays.items()}
        missing, extra = sorted(set(self._data) - set(arrays)), sorted(set(arrays) - set(self._data))
        if missing or extra:
            raise StoreError(f"episode keys do not match the store {self.path}: missing {missing}, extra {extra}")
        out = {}
        for k, a in arrays.items():
            dst = self._data[k]
            if k in PADDED_KEYS and a.ndim == dst.ndim and a.shape[1:] != dst.shape[1:]:
                tail = tuple(max(x, y) for x, y in zip(a.shape[1:], dst.shape[1:]))
                if tail != dst.shape[1:]:
                    dst.resize((dst.shape[0],) + tail)  # earlier rows read back zero-padded
                a = np.pad(a, [(0, 0)] + [(0, t - x) for t, x in zip(tail, a.shape[1:])])
            if a.shape[1:] != dst.shape[1:]:
                raise StoreError(f"data[{k!r}] has frame shape {a.shape[1:]}, the store has {dst.shape[1:]}")
            if not np.can_cast(a.dtype, dst.dtype, casting="same_kind"):
                raise StoreError(f"data[{k!r}] has dtype {a.dtype}, which does not cast to the store's {dst.dtype}")
            out[k] = a.astype(dst.dtype, copy=False)
        return out

    def _validate_meta(self, meta: Mapping[str, Any], L: int) -> dict[str, Any]:
        row = {str(k): _as_scalar(v) for k, v in meta.items()}
        for k in ("task", "variation", "seed", "success"):
            if k not in row:
                raise StoreError(f"episode meta needs {k!r} (got {sorted(row)})")
        if "length" in row and int(row["length"]) != L:
            raise StoreError(f"meta length {row['length']} does not match the {L} frames of the episode")
        row["length"] = L
        row.setdefault("scene_id", scene_id(row["task"], row["variation"], row["seed"]))
        for k, typ in _META_TYPES.items():
            v = row[k]
            ok = isinstance(v, bool) if typ is bool else (
                isinstance(v, int) and not isinstance(v, bool) if typ is int else isinstance(v, str))
            if not ok:
                raise StoreError(f"meta {k!r} must be {typ.__name__}, got {v!r}")
        if not row["task"]:
            raise StoreError("meta 'task' must be a non-empty string")
        for k, v in row.items():
            if k == "ends" or not _KEY_RE.match(k):
                raise StoreError(f"invalid meta field name {k!r}")
            _meta_dtype(v)  # scalar check
        if self._n:
            missing, extra = sorted(set(self._meta) - set(row)), sorted(set(row) - set(self._meta))
            if missing or extra:
                raise StoreError(f"episode meta fields do not match the store {self.path}: "
                                 f"missing {missing}, extra {extra}")
            for k, v in row.items():
                dt = self._meta[k].dtype
                if dt.kind == "T":
                    if not isinstance(v, str):
                        raise StoreError(f"meta {k!r} must be a string, got {v!r}")
                elif not np.can_cast(np.asarray(v).dtype, dt, casting="same_kind"):
                    raise StoreError(f"meta {k!r}={v!r} does not fit the store's {dt} field")
        return row

    def _reset_layout(self, arrays: dict[str, np.ndarray], row: dict[str, Any]) -> None:
        """Before the first episode: (re)create the data and meta arrays for its keys."""
        data, meta = self._root["data"], self._root["meta"]
        for k in list(self._data):
            del data[k]
        for k in list(self._meta):
            del meta[f"episode_{k}"]
        self._data, self._meta = {}, {}
        for k, a in arrays.items():
            tail = a.shape[1:]
            self._data[k] = _writable(data.create_array(
                k, shape=(0,) + tail, dtype=a.dtype, chunks=(_chunk_rows(tail, a.dtype.itemsize),) + tail,
                compressors=[_COMPRESSOR], fill_value=0))
        for k, v in row.items():
            self._meta[k] = _writable(meta.create_array(
                f"episode_{k}", shape=(0,), dtype=_meta_dtype(v), chunks=(_META_CHUNK,), compressors=[_COMPRESSOR]))
        self._root.attrs["data_keys"] = sorted(arrays)
        self._attrs["data_keys"] = sorted(arrays)

    def _rollback(self, n: int, start: int) -> None:
        """Best effort after a failed write: cut every array back to the committed size."""
        for a in self._data.values():
            try:
                if a.shape[0] > start:
                    a.resize((start,) + a.shape[1:])
            except Exception:  # noqa: BLE001 - the disk may still be full; readers ignore the rows
                pass
        for a in list(self._meta.values()) + [self._ends_arr]:
            try:
                if a.shape[0] > n:
                    a.resize((n,))
            except Exception:  # noqa: BLE001
                pass

    def write_array(self, key: str, array: np.ndarray) -> None:
        """Create or replace data array `key` with `array` (first axis = all `n_frames` frames).

        The new array is written under `_staging/` and then renamed into `data/` (see
        `array_writer`), so readers see the old or the new array, never a half-written one.
        """
        array = np.asarray(array)
        with self.array_writer(key, array.shape[1:], array.dtype) as w:
            w.write(array)

    def array_writer(self, key: str, frame_shape: tuple[int, ...], dtype) -> "ArrayWriter":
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
        if not _KEY_RE.match(key) or key.startswith("_"):
            raise StoreError(f"invalid data key {key!r}")
        return ArrayWriter(self, key, tuple(int(s) for s in frame_shape), np.dtype(dtype))

    def set_attrs(self, updates: Mapping[str, Any]) -> None:
        """Merge `updates` into the root attributes (not `format`, `version` or `data_keys`)."""
        self._check_writable()
        bad = {"format", "version", "data_keys"} & set(updates)
        if bad:
            raise StoreError(f"attributes {sorted(bad)} are managed by the store")
        upd = _jsonable(dict(updates))
        self._root.attrs.update(upd)
        self._attrs.update(upd)


class ArrayWriter:
    """Streams rows of a replacement data array; see `EpisodeStore.array_writer`."""

    def __init__(self, store: EpisodeStore, key: str, frame_shape: tuple[int, ...], dtype: np.dtype):
        if key.startswith("rgb") and (dtype != np.uint8 or len(frame_shape) != 3 or frame_shape[-1] != 3):
            raise StoreError(f"data[{key!r}] must be (N, H, W, 3) uint8, got frames {frame_shape} {dtype}")
        self.store, self.key, self.frame_shape, self.dtype = store, key, frame_shape, dtype
        self.rows = 0
        self._local = _is_local(store.path)
        self._arr: zarr.Array | None = None

    def __enter__(self) -> "ArrayWriter":
        st = self.store
        parent = st._root.require_group(_STAGING) if self._local else st._root["data"]
        name = self.key
        if name in parent:
            del parent[name]
        rows = _chunk_rows(self.frame_shape, self.dtype.itemsize)
        self._arr = _writable(parent.create_array(
            name, shape=(0,) + self.frame_shape, dtype=self.dtype, chunks=(rows,) + self.frame_shape,
            compressors=[_COMPRESSOR], fill_value=0))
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
            shutil.rmtree(_local_path(st.path) / _STAGING / self.key, ignore_errors=True)
            _drop_empty_staging(_local_path(st.path))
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
            base = _local_path(st.path)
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


# ------------------------------------------------------------------------ low-level operations
def _drop_empty_staging(base: Path) -> None:
    staging = base / _STAGING
    if staging.exists() and set(os.listdir(staging)) <= {"zarr.json"}:
        shutil.rmtree(staging, ignore_errors=True)


def _zarr_exists(path: str) -> bool:
    try:
        zarr.open_group(path, mode="r")
        return True
    except Exception:  # noqa: BLE001
        return False


def _lock(path: str) -> int:
    """Take the exclusive writer lock on a local store directory; returns the fd to close."""
    from pipelines.locking import DirectoryBusy, lock_directory

    try:
        return lock_directory(_local_path(path), "store")
    except DirectoryBusy:
        raise StoreError(f"store {path} is open for writing by another process (one writer per store)") from None
    except OSError as e:
        raise StoreError(f"cannot open {path} for writing: {e.strerror}") from e


def _commit_value(ends: zarr.Array, n: int, value: int) -> None:
    """Set `ends[n] = value` and grow `ends` to n + 1 entries as one atomic metadata replace."""
    try:
        from zarr.core.array import Array, AsyncArray

        aa = ends._async_array
        view = Array(AsyncArray(aa.metadata.update_shape((n + 1,)), aa.store_path, config=aa.config))
    except (ImportError, AttributeError, TypeError):  # other zarr versions: two steps, see _recover
        view = None
    if view is not None:
        view[n] = value          # into the chunk, beyond the visible shape: invisible to readers
        ends.resize((n + 1,))    # the commit
    else:
        ends.resize((n + 1,))
        ends[n] = value


def _recover(path: str, root: zarr.Group) -> None:
    """Append-mode open: undo whatever a killed writer left beyond the last committed episode."""
    local = _is_local(path)
    if local:
        base = _local_path(path)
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
        meta, data = _open_node(root, "meta"), _open_node(root, "data")
    except Exception:  # noqa: BLE001 - damaged: _diagnose says how
        meta = data = None
    if meta is not None and data is not None and _first_episode_pending(meta):  # no commit yet: the first append rebuilds the layout
        for g in (data, meta):
            for name in _child_names(g):
                if name != "episode_ends":
                    _delete_child(g, name, path)
        ends_arr = meta["episode_ends"]
        if ends_arr.shape[0]:
            ends_arr.resize((0,))
        return
    problems = _diagnose(root, path, decode=False, committed_only=True)
    if problems:
        raise StoreError(f"store {path} is damaged and cannot be appended to: {'; '.join(problems)}. "
                         "It can still be opened read-only; pass --overwrite to start again")
    ends_arr = meta["episode_ends"]
    ends = np.asarray(ends_arr[:], dtype=np.int64)
    if len(ends) >= 1 and int(ends[-1]) <= (int(ends[-2]) if len(ends) >= 2 else 0):
        ends_arr.resize((len(ends) - 1,))       # a two-step commit interrupted between its steps
        ends = ends[:-1]
    n, end = len(ends), int(ends[-1]) if len(ends) else 0
    for name in _child_names(data):
        a = _open_node(data, name)
        if a.shape[0] > end:
            a.resize((end,) + a.shape[1:])
    for name in _child_names(meta):
        if name != "episode_ends":
            a = _open_node(meta, name)
            if a.shape[0] > n:
                a.resize((n,))


def _first_episode_pending(meta: zarr.Group) -> bool:
    try:
        ends = np.asarray(_open_node(meta, "episode_ends")[:])
    except Exception:  # noqa: BLE001 - damaged: let _diagnose say so
        return False
    return len(ends) == 0 or (len(ends) == 1 and int(ends[0]) <= 0)


def _delete_child(group: zarr.Group, name: str, path: str) -> None:
    if _is_local(path):
        shutil.rmtree(_local_path(path) / group.path / name, ignore_errors=True)
    else:
        del group[name]


def verify_store(path: str | os.PathLike, deep: bool = False) -> list[str]:
    """`EpisodeStore.verify` for a path, including stores too damaged to open."""
    path = os.fspath(path)
    try:
        root = _open_root(path, "r")
    except StoreError as e:
        return [str(e)]
    return _diagnose(root, path, decode=True, deep=deep)


def _diagnose(root: zarr.Group, path: str, decode: bool, deep: bool = False,
              committed_only: bool = False) -> list[str]:
    """Problems of the store under `root`. `committed_only` ignores a trailing interrupted commit."""
    problems: list[str] = []
    groups = {}
    for g in ("data", "meta"):
        try:
            node = _open_node(root, g)
        except Exception as e:  # noqa: BLE001
            problems.append(f"group {g}/ is missing or its zarr.json is unreadable ({type(e).__name__}: {e})")
            continue
        if not isinstance(node, zarr.Group):
            problems.append(f"{g} is not a group")
            continue
        groups[g] = node
    if "meta" not in groups:
        return problems
    try:
        ends_arr = _open_node(groups["meta"], "episode_ends")
        ends = np.asarray(ends_arr[:])
    except Exception as e:  # noqa: BLE001
        problems.append(f"meta/episode_ends is missing or unreadable ({type(e).__name__}: {e})")
        return problems
    if ends.ndim != 1 or ends.dtype.kind not in "iu":
        problems.append(f"meta/episode_ends must be 1-D integers, found shape {ends.shape} dtype {ends.dtype}")
        return problems
    ends = ends.astype(np.int64)
    if committed_only and len(ends) and int(ends[-1]) <= (int(ends[-2]) if len(ends) >= 2 else 0):
        ends = ends[:-1]
    if len(ends) and ends[0] <= 0:
        problems.append(f"meta/episode_ends[0] = {ends[0]} (must be >= 1)")
    bad = np.flatnonzero(np.diff(ends) <= 0)
    if len(bad):
        i = int(bad[0]) + 1
        problems.append(f"meta/episode_ends is not strictly increasing: episode_ends[{i}] = {ends[i]} "
                        f"<= episode_ends[{i - 1}] = {ends[i - 1]} ({len(bad)} such places)")
    n, last = len(ends), int(ends[-1]) if len(ends) else 0
    first = int(ends[-2]) if n >= 2 else 0
    if problems:
        first = last  # ends are unreliable: only check lengths against the last value
    problems += _check_chunks(ends_arr, "meta/episode_ends", len(ends), 0, 0, False)

    expected_keys = root.attrs.get("data_keys", [])
    present = set()
    if "data" in groups:
        for name in _child_names(groups["data"]):
            label = f"data/{name}"
            try:
                a = _open_node(groups["data"], name)
            except Exception as e:  # noqa: BLE001
                problems.append(f"{label}/zarr.json is missing or corrupt ({type(e).__name__}: {e})")
                present.add(name)
                continue
            present.add(name)
            if not isinstance(a, zarr.Array):
                problems.append(f"{label} is not an array")
                continue
            if a.shape[0] < last:
                problems.append(f"{label} has {a.shape[0]} frames but episode_ends[-1] = {last} (truncated array)")
                continue
            problems += _check_chunks(a, label, last, first, last, decode, deep)
    for k in expected_keys if n else []:  # before the first commit the layout is rebuilt anyway
        if k not in present:
            problems.append(f"data/{k} is missing (listed in the store's data_keys)")

    fields = set()
    for name in _child_names(groups["meta"]):
        if name == "episode_ends" or not name.startswith("episode_"):
            continue
        label = f"meta/{name}"
        try:
            a = _open_node(groups["meta"], name)
        except Exception as e:  # noqa: BLE001
            problems.append(f"{label}/zarr.json is missing or corrupt ({type(e).__name__}: {e})")
            fields.add(name[len("episode_"):])
            continue
        fields.add(name[len("episode_"):])
        if a.shape[0] < n:
            problems.append(f"{label} has {a.shape[0]} entries but the store has {n} episodes")
            continue
        problems += _check_chunks(a, label, n, 0, n, decode, True)
    if n:
        for f in REQUIRED_META:
            if f not in fields:
                problems.append(f"meta/episode_{f} is missing")
    return problems


def _missing_row_chunks(a: zarr.Array, rows: int) -> list[int]:
    """Indices `i` of the chunks along axis 0 covering rows [0, rows) of which some chunk file is
    not stored (one listing of the array's keys)."""
    grid = [range(math.ceil(s / c)) for s, c in zip(a.shape[1:], a.chunks[1:])]
    coords_tail = [()]
    for g in grid:
        coords_tail = [t + (j,) for t in coords_tail for j in g]
    stored = _stored_keys(a)
    return [i for i in range(math.ceil(rows / a.chunks[0]))
            if any(a.metadata.encode_chunk_key((i,) + t) not in stored for t in coords_tail)]


def _check_chunks(a: zarr.Array, label: str, rows: int, lo: int, hi: int, decode: bool,
                  deep: bool = False) -> list[str]:
    """Every chunk covering rows [0, rows) exists; those covering [lo, hi) (all with `deep`) decode."""
    c0 = a.chunks[0]
    try:
        missing = _missing_row_chunks(a, rows)
    except Exception as e:  # noqa: BLE001
        return [f"{label}: cannot list its chunks ({e})"]
    out = []
    if missing:
        out.append(f"{label}: {len(missing)} chunk file(s) missing, covering rows from {missing[0] * c0} "
                   f"(chunk indices {missing[:5]}{'...' if len(missing) > 5 else ''})")
    if decode:
        start = 0 if deep else lo
        for i in range(start // c0, math.ceil(hi / c0)):
            s = slice(max(start, i * c0), min(hi, (i + 1) * c0))
            try:
                a[s]
            except Exception as e:  # noqa: BLE001
                out.append(f"{label}: chunk {i} (rows {s.start}..{s.stop - 1}) fails to decode "
                           f"({type(e).__name__}: {e})")
    return out


__all__ = [
    "EpisodeStore", "ArrayWriter", "StoreError", "StoreMismatchError", "scene_id", "verify_store",
    "package_versions", "FORMAT", "VERSION", "ORIENTATION", "REQUIRED_META",
]
