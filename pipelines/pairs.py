"""The pairs store: frame-level correspondence between episodes of a source store and a target store.

A pairs store is an episode store (same Zarr layout, commit protocol and resume rules, see
`pipelines.store`) in which one "episode" is one pair, as long as its *target* episode:

```
<pairs>.zarr/            attrs: kind="pairs", method ("retarget" | "gtcc"), source_store, target_store
                                (paths relative to the pairs store's parent directory, or absolute),
                                source_robot, target_robot, fps, config, excluded (target episodes
                                that were tried and left out, with the reason)
  data/frame_map         int64: for target frame k of the pair, the index of the matching frame
                         *within* the source episode
  data/confidence        float32 in [0, 1] (1 for exact maps)
  meta/episode_*         per pair: task, variation, seed, source_episode, target_episode, scene_id
```

Stage 1 training reads pairs the same way whatever made them (exact retargeted replay, or an
estimated alignment of independent demonstrations).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipelines.store import EpisodeStore, StoreError

KIND = "pairs"
METHODS = ("retarget", "gtcc")


class PairsError(StoreError):
    """A pairs store that is not one, or that does not match the stores it points at."""


def store_ref(pairs_path: str | os.PathLike, store_path: str | os.PathLike) -> str:
    """How a pairs store records another store's path: relative to the pairs store's parent
    directory (so a directory of stores can be moved as a whole)."""
    parent = Path(os.path.abspath(pairs_path)).parent
    return os.path.relpath(os.path.abspath(store_path), parent)


def resolve_ref(pairs_path: str | os.PathLike, ref: str) -> str:
    if os.path.isabs(ref):
        return ref
    return os.path.normpath(os.path.join(Path(os.path.abspath(pairs_path)).parent, ref))


def pairs_attrs(pairs_path, *, method: str, source_store, target_store, source_robot: str, target_robot: str,
                fps: int, config: dict, camera: dict | None = None) -> dict:
    if method not in METHODS:
        raise PairsError(f"unknown pairing method {method!r}; valid: {', '.join(METHODS)}")
    return {
        "kind": KIND, "method": method, "robot": source_robot, "fps": fps,
        "source_robot": source_robot, "target_robot": target_robot,
        "source_store": store_ref(pairs_path, source_store), "target_store": store_ref(pairs_path, target_store),
        "config": {"method": method, "source_robot": source_robot, "target_robot": target_robot, **config},
        "camera": camera or {}, "excluded": [],
    }


def append_pair(store: EpisodeStore, *, task: str, variation: int, seed: int, source_episode: int,
                target_episode: int, frame_map: np.ndarray, confidence: np.ndarray,
                extra_data: dict[str, np.ndarray] | None = None, **extra) -> int:
    """Append one pair (one row per target frame) and commit it; `extra_data` adds per-frame arrays
    (e.g. GTCC's `progress`), `extra` per-pair meta scalars."""
    frame_map = np.asarray(frame_map, dtype=np.int64)
    confidence = np.asarray(confidence, dtype=np.float32)
    if frame_map.ndim != 1 or frame_map.shape != confidence.shape:
        raise PairsError(f"frame_map and confidence must be equal-length vectors, got {frame_map.shape} "
                         f"and {confidence.shape}")
    if len(frame_map) and (frame_map.min() < 0 or np.any(np.diff(frame_map) < 0)):
        raise PairsError("frame_map must be non-negative and monotone (non-decreasing)")
    return store.append_episode(
        {"frame_map": frame_map, "confidence": confidence, **(extra_data or {})},
        {"task": task, "variation": int(variation), "seed": int(seed), "success": True,
         "source_episode": int(source_episode), "target_episode": int(target_episode), **extra})


def is_pairs(store: EpisodeStore) -> bool:
    return store.attrs.get("kind") == KIND


@dataclass
class Pairs:
    """A pairs store opened together with the two stores it points at."""

    store: EpisodeStore
    source: EpisodeStore
    target: EpisodeStore

    @property
    def n_pairs(self) -> int:
        return self.store.n_episodes

    def pair(self, i: int) -> dict:
        """Pair `i`: meta fields, `frame_map`, `confidence`."""
        if not 0 <= i < self.n_pairs:
            raise PairsError(f"pair must be in 0..{self.n_pairs - 1}, got {i}")
        meta = {k: v[i].item() for k, v in self.store.meta_table().items()}
        return {**meta, **self.store.episode(i)}

    def frames(self, i: int, key: str = "rgb") -> tuple[np.ndarray, np.ndarray]:
        """(source frames matched to each target frame, target frames) of pair `i`, equal length."""
        p = self.pair(i)
        for name, s in (("source", self.source), ("target", self.target)):
            if key not in s.keys:
                raise PairsError(f"the {name} store has no {key!r} key; keys: {', '.join(s.keys)}")
        ss, ts = self.source.episode_slice(p["source_episode"]), self.target.episode_slice(p["target_episode"])
        src = self.source.frames(key, ss.start, ss.stop)
        tgt = self.target.frames(key, ts.start, ts.stop)
        return src[p["frame_map"]], tgt


def open_pairs(path: str | os.PathLike) -> Pairs:
    """Open a pairs store and the source and target stores it points at, checking that they exist
    and match it (robots, every pair's episode indices, tasks and lengths)."""
    path = os.fspath(path)
    store = EpisodeStore.open(path, mode="r")
    if not is_pairs(store):
        raise PairsError(f"{path} is an episode store, not a pairs store (no kind='pairs' attribute)")
    a = store.attrs
    opened = {}
    for side in ("source", "target"):
        ref = a.get(f"{side}_store")
        if not ref:
            raise PairsError(f"pairs store {path} does not name its {side} store")
        p = resolve_ref(path, ref)
        if not os.path.exists(p):
            raise PairsError(f"the {side} store of {path} does not exist: {p}")
        s = EpisodeStore.open(p, mode="r")
        if s.attrs.get("robot") != a.get(f"{side}_robot"):
            raise PairsError(f"the {side} store {p} holds robot {s.attrs.get('robot')!r}, the pairs store "
                             f"expects {a.get(f'{side}_robot')!r}")
        opened[side] = s
    problems = check_pairs(store, opened["source"], opened["target"])
    if problems:
        raise PairsError(f"pairs store {path} does not match its stores: " + "; ".join(problems[:5]))
    return Pairs(store, opened["source"], opened["target"])


def check_pairs(store: EpisodeStore, source: EpisodeStore, target: EpisodeStore) -> list[str]:
    """One line per pair that does not fit the source/target stores (empty = consistent)."""
    if not store.n_episodes:
        return []
    m, sm, tm = store.meta_table(), source.meta_table(), target.meta_table()
    lengths = m["length"]
    fmap = store.frames("frame_map")
    ends = store.episode_ends
    out = []
    for i in range(store.n_episodes):
        se, te = int(m["source_episode"][i]), int(m["target_episode"][i])
        if not (0 <= se < source.n_episodes and 0 <= te < target.n_episodes):
            out.append(f"pair {i}: episodes source {se} / target {te} are not in the stores "
                       f"({source.n_episodes} / {target.n_episodes} episodes)")
            continue
        if str(sm["task"][se]) != str(m["task"][i]) or str(tm["task"][te]) != str(m["task"][i]):
            out.append(f"pair {i}: task {m['task'][i]!r} does not match the episodes' tasks")
        if int(lengths[i]) != int(tm["length"][te]):
            out.append(f"pair {i}: {lengths[i]} frames, target episode {te} has {tm['length'][te]}")
        start = int(ends[i - 1]) if i else 0
        top = int(fmap[start:int(ends[i])].max())
        if top >= int(sm["length"][se]):
            out.append(f"pair {i}: frame_map reaches source frame {top}, episode {se} has {sm['length'][se]}")
    return out


def pairs_summary(path: str | os.PathLike, store: EpisodeStore) -> dict:
    """What `djepa data inspect` reports for a pairs store, with the problems found."""
    a = store.attrs
    out = {"pairs": store.n_episodes, "method": a.get("method"),
           "source_store": resolve_ref(path, a.get("source_store", "")),
           "target_store": resolve_ref(path, a.get("target_store", "")),
           "source_robot": a.get("source_robot"), "target_robot": a.get("target_robot"),
           "excluded": len(a.get("excluded", []))}
    try:
        open_pairs(path)
        out["pair_problems"] = []
    except StoreError as e:
        out["pair_problems"] = [str(e)]
    return out


def inspect_store(path: str | os.PathLike, deep: bool = True) -> dict:
    """`djepa data inspect`: a store's summary (and a pairs store's pair figures), with `healthy` and
    the `problems` found (layout, metadata, episode_ends, chunk files; with `deep`, every chunk
    decodes; for pairs, that the pairs match their stores)."""
    s = EpisodeStore.open(str(path), mode="r")
    summary = s.summary()
    problems = s.verify(deep=deep)
    if is_pairs(s):
        summary.update(pairs_summary(str(path), s))
        problems = problems + summary["pair_problems"]
    return {**summary, "healthy": not problems, "problems": problems}
