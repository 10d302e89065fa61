"""Damage detection for episode stores: what `EpisodeStore.verify`, `verify_store` and
`djepa data inspect` report.

`diagnose` checks the groups and every array's zarr.json, that `episode_ends` is positive and
strictly increasing, that every data array and meta field covers the committed episodes, that every
chunk of the committed rows exists, and (with `decode`) that chunks decode. Append-mode opens use it
to refuse a damaged store (`pipelines.store.commit.recover`); readers use `missing_row_chunks` to
refuse rows whose chunk file is gone rather than read them as the fill value.
"""

from __future__ import annotations

import math
import os

import numpy as np
import zarr

from pipelines.store.layout import REQUIRED_META, StoreError, child_names, list_storage, open_node, open_root


def verify_store(path: str | os.PathLike, deep: bool = False) -> list[str]:
    """`EpisodeStore.verify` for a path, including stores too damaged to open."""
    path = os.fspath(path)
    try:
        root = open_root(path, "r")
    except StoreError as e:
        return [str(e)]
    return diagnose(root, path, decode=True, deep=deep)


def diagnose(root: zarr.Group, path: str, decode: bool, deep: bool = False,
             committed_only: bool = False) -> list[str]:
    """Problems of the store under `root`. `committed_only` ignores a trailing interrupted commit."""
    problems: list[str] = []
    groups = {}
    for g in ("data", "meta"):
        try:
            node = open_node(root, g)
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
        ends_arr = open_node(groups["meta"], "episode_ends")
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
        for name in child_names(groups["data"]):
            label = f"data/{name}"
            try:
                a = open_node(groups["data"], name)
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
    for name in child_names(groups["meta"]):
        if name == "episode_ends" or not name.startswith("episode_"):
            continue
        label = f"meta/{name}"
        try:
            a = open_node(groups["meta"], name)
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


def _stored_keys(arr: zarr.Array) -> set[str]:
    """Every object key stored under `arr` (chunk keys relative to the array, plus zarr.json)."""
    prefix = arr.store_path.path + "/"
    return {k[len(prefix):] for k in list_storage(arr.store_path.store, prefix, children=False)}


def missing_row_chunks(a: zarr.Array, rows: int) -> list[int]:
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
        missing = missing_row_chunks(a, rows)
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
