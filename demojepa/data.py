"""Training data read straight from the episode stores (Zarr, `pipelines.store`).

- `split_episodes`: train / validation split by *episode* (= scene): per task a seeded fraction of
  the demos is held out whole, so validation scenes are never trained on; play episodes train.
- `StoreFrames`: frames, states and actions of the chosen episodes, in RAM (`in_memory`) or read
  from the store per window (opened lazily in each loader worker).
- `ClipDataset` (encoder pretraining) and `WindowDataset` (world model): windows of consecutive
  recorded frames that never cross an episode boundary.
- `EpochBatchSampler`: a seeded permutation per epoch, sharded over ranks, that can start from any
  batch of any epoch: the data position a checkpoint records.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from pipelines.store import EpisodeStore


class DataError(ValueError):
    """The store cannot feed this training stage; the message says what is missing."""


@dataclass(frozen=True)
class Split:
    train: list[int]
    val: list[int]


def split_seed(cfg) -> int:
    """The seed of the held-out draw (`split_episodes`): `data.split_seed`, else `run.seed`. A rerun
    with another `run.seed` (initialisation, batch order) and `data.split_seed` = the first run's seed
    holds out the same scenes, so the two are evaluated on the same ones."""
    return cfg.run.seed if cfg.data.split_seed is None else cfg.data.split_seed


def split_episodes(store: EpisodeStore, val_fraction: float, seed: int,
                   train_tasks: tuple[str, ...] | None = None) -> Split:
    """Hold out round(val_fraction * n) demo episodes of each task (at least one when the task has >= 2
    demos and val_fraction > 0); the rest train. Deterministic in `seed`, and the same whatever play
    episodes the store holds: play and on-policy episodes (`kind` play / onpolicy: not task demos,
    `pipelines.episode.KINDS`) always train and are never held out. With `train_tasks` (stage 0: the stage-II tasks; empty or None = every task) the demos of
    other tasks do not train, so those tasks have no task-specific action supervision; their
    held-out demos are still held out (the evaluation's scenes)."""
    meta = store.meta_table()
    tasks = meta.get("task", np.array(["?"] * store.n_episodes))
    kinds = store.kinds()
    rng = np.random.default_rng(seed)
    demo = kinds == "demo"
    train, val = np.flatnonzero(~demo).tolist(), []
    for task in sorted(set(tasks[demo].tolist())):
        eps = np.flatnonzero((tasks == task) & demo)
        eps = eps[rng.permutation(len(eps))]
        k = int(round(val_fraction * len(eps)))
        if val_fraction > 0 and len(eps) >= 2:
            k = min(max(k, 1), len(eps) - 1)
        val += eps[:k].tolist()
        if not train_tasks or task in train_tasks:
            train += eps[k:].tolist()
    return Split(sorted(train), sorted(val))


class StoreFrames:
    """Frames (`key`), state and action rows of some episodes of a store.

    `episodes` are store episode indices; `segments[i] = (global_start, length)` of each. With
    `in_memory` the arrays are read once; otherwise each window reads its rows from the store,
    which each worker process opens for itself."""

    def __init__(self, path: str, episodes: list[int], key: str = "rgb", in_memory: bool = True,
                 need_actions: bool = True):
        self.path, self.key = str(path), key
        with EpisodeStore.open(path) as store:
            if key not in store.keys:
                raise DataError(f"store {path} has no data array {key!r}; keys: {', '.join(store.keys)}")
            for k in ("state",) + (("action",) if need_actions else ()):
                if k not in store.keys:
                    raise DataError(f"store {path} has no {k!r} array (a source store from retargeting or an "
                                    f"import without actions?); this stage trains on a target store with "
                                    f"states and actions")
            slices = [store.episode_slice(e) for e in episodes]
            self.segments = [(sl.start, sl.stop - sl.start) for sl in slices]
            self.frame_shape = tuple(store.frames(key, 0, 1).shape[1:]) if store.n_frames else ()
            self.robot = store.attrs.get("robot")
            self.fps = store.attrs.get("fps")
            self.keys = [key, "state"] + (["action"] if need_actions else [])
            self._mem = None
            if in_memory:
                self._mem = {k: np.concatenate([store.frames(k, s, s + n) for s, n in self.segments])
                             if self.segments else np.zeros((0,)) for k in self.keys}
        self.episodes = list(episodes)
        offsets = np.cumsum([0] + [n for _, n in self.segments])
        self.offsets = offsets           # (E + 1,) first row of each episode in `all_rows` order, then the total
        self._store = None

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_store"] = None
        return d

    def rows(self, k: str, episode: int, start: int, stop: int) -> np.ndarray:
        """Rows [start, stop) of episode number `episode` (position in `episodes`) of array `k`."""
        if self._mem is not None and k in self._mem:
            o = self.offsets[episode]
            return self._mem[k][o + start:o + stop]
        if self._store is None:
            self._store = EpisodeStore.open(self.path)
        g = self.segments[episode][0]
        return self._store.frames(k, g + start, g + stop)

    def all_rows(self, k: str) -> np.ndarray:
        if self._mem is not None and k in self._mem:
            return self._mem[k]
        return np.concatenate([self.rows(k, i, 0, n) for i, (_, n) in enumerate(self.segments)])

    def release(self, k: str) -> None:
        """Drop array `k` from RAM (e.g. frames once their latents are cached); later reads of it go
        to the store."""
        if self._mem is not None:
            self._mem.pop(k, None)

    def windows(self, length: int) -> np.ndarray:
        """(W, 2) (episode position, start) of every window of `length` frames inside one episode."""
        out = [(i, s) for i, (_, n) in enumerate(self.segments) for s in range(n - length + 1)]
        return np.array(out, dtype=np.int64).reshape(-1, 2)


class ClipDataset(Dataset):
    """Clips of `frames` consecutive frames for V-JEPA pretraining; a fraction `image_prob` of them
    (chosen by the sample's seed) is one frame repeated, as the world model will present frames."""

    def __init__(self, source: StoreFrames, frames: int, image_prob: float = 0.0):
        self.source, self.frames, self.image_prob = source, frames, image_prob
        self.index = source.windows(frames)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, item) -> dict:
        i, seed = item if isinstance(item, tuple) else (item, 0)
        ep, s = self.index[i]
        rgb = self.source.rows(self.source.key, ep, s, s + self.frames)
        if self.image_prob > 0 and np.random.default_rng(seed).random() < self.image_prob:
            rgb = np.repeat(rgb[:1], self.frames, axis=0)
        return {"rgb": torch.from_numpy(np.ascontiguousarray(rgb))}


class WindowDataset(Dataset):
    """Windows of `frames` consecutive frames with their states and actions, for the world model.

    With `latents` (the frozen encoder's layer-normed output for every row of `source`, in order) the
    window carries `h` (T, N, D) instead of frames."""

    def __init__(self, source: StoreFrames, frames: int, latents: torch.Tensor | None = None):
        self.source, self.frames, self.latents = source, frames, latents
        self.index = source.windows(frames)
        if latents is not None and len(latents) != int(source.offsets[-1]):
            raise DataError("latents do not cover the source's frames")

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, item) -> dict:
        i = item[0] if isinstance(item, tuple) else item
        ep, s = self.index[i]
        e = s + self.frames
        out = {"state": torch.from_numpy(self.source.rows("state", ep, s, e).astype(np.float32)),
               "action": torch.from_numpy(self.source.rows("action", ep, s, e).astype(np.float32))}
        if self.latents is not None:
            o = int(self.source.offsets[ep])
            out["h"] = self.latents[o + s:o + e]
        else:
            out["rgb"] = torch.from_numpy(np.ascontiguousarray(self.source.rows(self.source.key, ep, s, e)))
        return out


class EpochBatchSampler(Sampler):
    """Batches of (index, sample seed) from a seeded permutation per epoch.

    Rank `rank` of `world` takes every world-th batch-sized slice. `position = (epoch, batch)` is
    where iteration starts (a resumed run continues with the batch it would have drawn next)."""

    def __init__(self, n: int, batch_size: int, seed: int, rank: int = 0, world: int = 1):
        if n < batch_size * world:
            raise DataError(f"{n} training windows is fewer than one batch ({batch_size} x {world} ranks); "
                            f"make more episodes or lower the batch size")
        self.n, self.batch_size, self.seed, self.rank, self.world = n, batch_size, seed, rank, world
        self.epoch, self.start = 0, 0

    def __len__(self) -> int:
        return self.n // (self.batch_size * self.world)

    def set_position(self, epoch: int, batch: int) -> None:
        self.epoch, self.start = epoch, batch

    def __iter__(self):
        perm = torch.randperm(self.n, generator=torch.Generator().manual_seed(self.seed * 1009 + self.epoch))
        B = self.batch_size
        for b in range(self.start, len(self)):
            j = (b * self.world + self.rank) * B
            idx = perm[j:j + B].tolist()
            yield [(i, (self.seed * 1_000_003 + self.epoch) * 100_003 + i) for i in idx]


class PairWindows(Dataset):
    """Stage-1 samples from paired episodes, on precomputed latents.

    `h_t`, `h_s`: layer-normed latents of the target / source rows; `pairs`: per pair
    (first target row, first source row, frame_map) with frame_map[k] = the source frame (within
    its episode) matching target frame k. Sample (pair, k), k in [0, L - 1 - n]:
    z^t_k, z^s_i with i = frame_map[clip(k + delta, 0, L - 1)], delta ~ U{-r..r} (temporal
    perturbation, drawn from the sample's seed), z^s_j with j = frame_map[k + n], goal z^t_{k+n};
    with target `states` / `actions` rows also the window k..k+n (latents, states, actions)."""

    def __init__(self, h_t: torch.Tensor, h_s: torch.Tensor, pairs: list[tuple[int, int, np.ndarray]],
                 n: int, r: int = 0, states: torch.Tensor | None = None, actions: torch.Tensor | None = None):
        self.h_t, self.h_s, self.pairs, self.n, self.r = h_t, h_s, pairs, n, r
        self.states, self.actions = states, actions
        self.index = np.array([(p, k) for p, (_, _, fm) in enumerate(pairs) for k in range(len(fm) - n)],
                              dtype=np.int64).reshape(-1, 2)

    def __len__(self) -> int:
        return len(self.index)

    def source_index(self, p: int, k: int, delta: int) -> tuple[int, int]:
        """(i, j): the perturbed current and the future source frame of target frame k of pair p."""
        fm = self.pairs[p][2]
        return int(fm[min(max(k + delta, 0), len(fm) - 1)]), int(fm[k + self.n])

    def __getitem__(self, item) -> dict:
        i, seed = item if isinstance(item, tuple) else (item, None)
        p, k = (int(x) for x in self.index[i])
        delta = int(np.random.default_rng(seed).integers(-self.r, self.r + 1)) if self.r and seed is not None else 0
        t0, s0, _ = self.pairs[p]
        si, sj = self.source_index(p, k, delta)
        out = {"z_t": self.h_t[t0 + k], "z_s": self.h_s[s0 + si], "z_sn": self.h_s[s0 + sj],
               "goal": self.h_t[t0 + k + self.n], "pair": p, "k": k, "delta": delta}
        if self.states is not None:     # stage 2: the target window k..k+n with its states and actions
            w = slice(t0 + k, t0 + k + self.n + 1)
            out.update(h=self.h_t[w], state=self.states[w], action=self.actions[w])
        return out


class PolicyWindows(Dataset):
    """Action-policy samples (DP, Demo-DP) from paired episodes, on precomputed latents.

    Sample (pair, k) for every target frame k of the pair: the target latents of frames
    k-F+1..k (`obs_hist` (F, N, D), the first frame repeated before the episode's start; with target
    `frames` (rows as `h_t`'s) those frames instead, (F, H, W, 3) uint8), the state
    `s_k` and the recorded action chunk a_k..a_{k+H-1} (H, 7; zero past the episode's end, which is
    "stay": an action is the state delta to the next frame). With `with_goal` (Demo-DP) also z^t_k
    and the source latents of `PairWindows` (temporal perturbation r; the future source frame clamped
    to the episode's last), or, once `precompute_goals` ran, the predictor's goal itself."""

    def __init__(self, h_t: torch.Tensor, h_s: torch.Tensor, pairs: list[tuple[int, int, np.ndarray]],
                 states: torch.Tensor, actions: torch.Tensor, horizon: int, obs_frames: int, n: int, r: int = 0,
                 with_goal: bool = True, frames: torch.Tensor | None = None, tasks: list[str] | None = None):
        self.h_t, self.h_s, self.pairs, self.states, self.actions = h_t, h_s, pairs, states, actions
        self.frames, self.goals = frames, None
        self.extras: dict[str, torch.Tensor] = {}   # per-sample tensors of an adapter (XSkill, VPP), by name
        self.tasks = list(tasks) if tasks is not None else [""] * len(pairs)   # each pair's task
        self.horizon, self.obs_frames, self.n, self.r, self.with_goal = horizon, obs_frames, n, r, with_goal
        self.index = np.array([(p, k) for p, (_, _, fm) in enumerate(pairs) for k in range(len(fm))],
                              dtype=np.int64).reshape(-1, 2)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, item) -> dict:
        i, seed = item if isinstance(item, tuple) else (item, None)
        p, k = (int(x) for x in self.index[i])
        t0, s0, fm = self.pairs[p]
        L = len(fm)
        hist = [t0 + max(k - j, 0) for j in range(self.obs_frames - 1, -1, -1)]
        chunk = torch.zeros(self.horizon, self.actions.shape[1])
        m = min(self.horizon, L - k)
        chunk[:m] = self.actions[t0 + k:t0 + k + m]
        obs = self.frames if self.frames is not None else self.h_t
        out = {"obs_hist": obs[hist], "state": self.states[t0 + k], "actions": chunk,
               **{name: t[i] for name, t in self.extras.items()}}
        if self.with_goal:
            delta = int(np.random.default_rng(seed).integers(-self.r, self.r + 1)) if self.r and seed is not None else 0
            if self.goals is not None:
                out["goal"] = self.goals[i, delta + self.r]
            else:
                out.update(self.goal_inputs(i, delta))
        return out

    def target_rows(self) -> np.ndarray:
        """Each sample's target row (an index into `h_t`, `states`, ...)."""
        starts = np.array([t0 for t0, _, _ in self.pairs], dtype=np.int64)
        return starts[self.index[:, 0]] + self.index[:, 1]

    def goal_inputs(self, i: int, delta: int) -> dict:
        """The Dreamer Predictor's inputs for sample i under perturbation delta."""
        p, k = (int(x) for x in self.index[i])
        t0, s0, fm = self.pairs[p]
        L = len(fm)
        si, sj = int(fm[min(max(k + delta, 0), L - 1)]), int(fm[min(k + self.n, L - 1)])
        return {"z_t": self.h_t[t0 + k], "z_s": self.h_s[s0 + si], "z_sn": self.h_s[s0 + sj]}

    @torch.no_grad()
    def precompute_goals(self, predictor, batch: int = 256) -> None:
        """The frozen predictor's goal of every sample under every perturbation -r..r, once
        (`goals` (samples, 2r + 1, N, D)): a Demo-DP step then costs what a DP step does."""
        out, dev = [], next(predictor.parameters()).device
        for d in range(-self.r, self.r + 1):
            goals = []
            for s in range(0, len(self), batch):
                rows = [self.goal_inputs(i, d) for i in range(s, min(s + batch, len(self)))]
                x = {k: torch.stack([r[k] for r in rows]).to(dev) for k in ("z_t", "z_s", "z_sn")}
                goals.append(predictor(x["z_t"], x["z_s"], x["z_sn"]).float().cpu())
            out.append(torch.cat(goals))
        self.goals = torch.stack(out, dim=1)
