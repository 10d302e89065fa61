"""The episode store's layout: one Zarr v3 group per dataset, in diffusion_policy's replay-buffer layout.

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

Strings: meta strings use zarr's variable-length `string` data type (numpy `StringDType`, codec
`vlen-utf8`), which zarr 3.1.6 writes without warnings; fixed-width `<U..` has no Zarr v3 spec and
warns. `meta_table()` returns them as ordinary fixed-width numpy `str` arrays.

Compression: zstd level 3 on whole chunks (rgb: blocks of up to 32 frames, <= 8 MiB). Measured
with `append_episode` on rendered scene frames, 80-frame episodes with state, action, joint_pos
and a 60-D sim_state, 2-core CPU: 128x128 ~2100 frames/s (37 ms per episode), 16x smaller than raw;
256x256 ~900 frames/s, 17x. blosc-lz4 appended no faster (1950 / 640 frames/s) and compressed
only 2.9x / 1.6x: its small blocks miss the frame-to-frame redundancy that zstd finds in a chunk.
Either way writing is far from the bottleneck next to rendering (~75 fps per core).

This module holds those rules as code: the format constants, the errors, the scene id and episode
kind, the chunk and dtype rules, the checks of one episode's data and meta against the layout
(`check_episode_data`, `check_episode_meta`), and the helpers that open and list the Zarr nodes.
"""

from __future__ import annotations

import math
import os
import re
import warnings
from collections.abc import Mapping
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
KEY_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")  # data keys and meta field names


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


# ------------------------------------------------------------------------------ attrs and paths
def jsonable(x: Any) -> Any:
    """`x` as plain JSON types (tuples -> lists, numpy scalars/arrays -> Python, paths -> str)."""
    if isinstance(x, Mapping):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    raise TypeError(f"store attribute value {x!r} ({type(x).__name__}) is not JSON-serialisable")


def json_diff(a: Any, b: Any, where: str) -> list[str]:
    """Human-readable differences between two JSON values (`a` = store, `b` = requested)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b), key=str):
            if k not in a:
                out.append(f"{where}.{k}: not in store, requested {b[k]!r}")
            elif k not in b:
                out.append(f"{where}.{k}: store has {a[k]!r}, not in request")
            else:
                out.extend(json_diff(a[k], b[k], f"{where}.{k}"))
        return out
    if a != b:
        return [f"{where}: store has {a!r}, requested {b!r}"]
    return []


def is_local(path: str) -> bool:
    """Whether `path` is a local directory (no URL scheme, or `file://`)."""
    return "://" not in path or path.startswith("file://")


def local_path(path: str) -> Path:
    """The directory of a local store path (`file://` stripped)."""
    return Path(path[len("file://"):] if path.startswith("file://") else path)


# ------------------------------------------------------------------------------ zarr nodes
def list_storage(store, prefix: str, children: bool) -> list[str]:
    """The keys stored under `prefix` in the zarr `store`, listed from storage (with `children`: the
    names of its direct children only), including nodes zarr cannot open."""
    # zarr's public API has no synchronous listing: `Store.list_prefix` / `list_dir` are async
    # iterators, and a store may be bound to zarr's own event loop (an fsspec session), so running
    # them on a fresh loop (`asyncio.run`) is not equivalent. `zarr.core.sync.sync` runs them on that
    # loop, as zarr's synchronous `Array` and `Group` do; it is private API (zarr.core is documented
    # as private), kept to this one function.
    from zarr.core.sync import sync

    async def collect():
        return [k async for k in (store.list_dir(prefix) if children else store.list_prefix(prefix))]

    return sync(collect())


def child_names(group: zarr.Group) -> list[str]:
    """Names of the direct children of `group` on storage, including ones zarr cannot open."""
    names = sorted(list_storage(group.store_path.store, group.store_path.path, children=True))
    return [n for n in names if n != "zarr.json" and not n.endswith(".partial")]


def open_node(group: zarr.Group, name: str):
    """`group[name]`, without zarr's warnings."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return group[name]


def writable(arr: zarr.Array) -> zarr.Array:
    # zarr 3 skips chunks equal to the fill value by default; verify() checks that every chunk of a
    # committed episode exists, so write them all (all-black frames included).
    return arr.with_config({"write_empty_chunks": True})


def zarr_exists(path: str) -> bool:
    """Whether a Zarr group opens at `path`."""
    try:
        zarr.open_group(path, mode="r")
        return True
    except Exception:  # noqa: BLE001
        return False


def open_root(path: str, mode: str) -> zarr.Group:
    """The root group of the episode store at `path`; `StoreError` if it is none (or a newer version)."""
    if is_local(path) and not local_path(path).exists():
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


# ------------------------------------------------------------------------------ chunks and dtypes
def _chunk_rows(tail: tuple[int, ...], itemsize: int) -> int:
    """Rows per chunk of a data array with frames of shape `tail` and `itemsize` bytes per value."""
    row = max(1, math.prod(tail) * itemsize)
    if len(tail) >= 3:  # images: a block of frames per chunk
        return int(max(1, min(32, _IMAGE_CHUNK_BYTES // row)))
    rows = max(1, _ARRAY_CHUNK_BYTES // row)
    return int(min(8192, max(64, 1 << (rows.bit_length() - 1))))


def _meta_dtype(value: Any):
    """The dtype of a meta field holding values like `value` (a str, int, float or bool scalar)."""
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


# ------------------------------------------------------------------------------ creating the arrays
def create_empty_layout(path: str, attrs: Mapping[str, Any]) -> None:
    """Write an empty store at `path`: groups data/ and meta/, an empty meta/episode_ends and the root
    attributes `attrs` with `format`, `version` and no `data_keys`."""
    root = zarr.open_group(path, mode="w")
    root.create_group("data")
    meta = root.create_group("meta")
    meta.create_array("episode_ends", shape=(0,), dtype=np.int64, chunks=(_ENDS_CHUNK,),
                      compressors=[_COMPRESSOR], fill_value=0)
    # The format marker goes last: a create killed half-way is not mistaken for a store.
    root.attrs.update({"format": FORMAT, "version": VERSION, **attrs, "data_keys": []})


def create_data_array(group: zarr.Group, name: str, frame_shape: tuple[int, ...], dtype) -> zarr.Array:
    """A new, empty, writable data array `name` in `group`: frames of `frame_shape` and `dtype`,
    blocks of frames per chunk."""
    rows = _chunk_rows(frame_shape, np.dtype(dtype).itemsize)
    return writable(group.create_array(
        name, shape=(0,) + frame_shape, dtype=dtype, chunks=(rows,) + frame_shape,
        compressors=[_COMPRESSOR], fill_value=0))


def create_meta_array(group: zarr.Group, field: str, value: Any) -> zarr.Array:
    """A new, empty, writable per-episode array `episode_<field>` in `group` for values like `value`."""
    return writable(group.create_array(
        f"episode_{field}", shape=(0,), dtype=_meta_dtype(value), chunks=(_META_CHUNK,), compressors=[_COMPRESSOR]))


# ------------------------------------------------------------------------------ one episode's checks
def check_episode_data(data: Mapping[str, np.ndarray], n: int, stored: Mapping[str, zarr.Array],
                       path: str) -> dict[str, np.ndarray]:
    """The data arrays of an episode for a store at `path` with `n` committed episodes and data
    arrays `stored`, cast to the store's dtypes (to `CANONICAL_DTYPES` for the first episode);
    raises `StoreError` on a bad key, dtype or shape. A `PADDED_KEYS` array is zero-padded to the
    larger frame shape, and a stored one grows to it."""
    if not data:
        raise StoreError("an episode needs at least one data array")
    arrays = {}
    for k, v in data.items():
        if not isinstance(k, str) or not KEY_RE.match(k) or k.startswith("_"):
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
    if n == 0:
        return {k: a.astype(CANONICAL_DTYPES.get(k, a.dtype), copy=False) for k, a in arrays.items()}
    missing, extra = sorted(set(stored) - set(arrays)), sorted(set(arrays) - set(stored))
    if missing or extra:
        raise StoreError(f"episode keys do not match the store {path}: missing {missing}, extra {extra}")
    out = {}
    for k, a in arrays.items():
        dst = stored[k]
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


def check_episode_meta(meta: Mapping[str, Any], L: int, n: int, stored: Mapping[str, zarr.Array],
                       path: str) -> dict[str, Any]:
    """The meta row of an episode of `L` frames for a store at `path` with `n` committed episodes and
    meta fields `stored` (name without `episode_` -> array): scalars, with `length` and a default
    `scene_id` filled in; raises `StoreError` on a missing, mistyped or unknown field."""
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
        if k == "ends" or not KEY_RE.match(k):
            raise StoreError(f"invalid meta field name {k!r}")
        _meta_dtype(v)  # scalar check
    if n:
        missing, extra = sorted(set(stored) - set(row)), sorted(set(row) - set(stored))
        if missing or extra:
            raise StoreError(f"episode meta fields do not match the store {path}: "
                             f"missing {missing}, extra {extra}")
        for k, v in row.items():
            dt = stored[k].dtype
            if dt.kind == "T":
                if not isinstance(v, str):
                    raise StoreError(f"meta {k!r} must be a string, got {v!r}")
            elif not np.can_cast(np.asarray(v).dtype, dt, casting="same_kind"):
                raise StoreError(f"meta {k!r}={v!r} does not fit the store's {dt} field")
    return row
