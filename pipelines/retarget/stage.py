"""The retargeting stage: every successful demo of a target store, replayed on a source arm.

Only demos are paired: play and on-policy episodes (meta `kind` "play" / "onpolicy",
`pipelines.episode.KINDS`) are target-arm data for the world model and are skipped, counted in the
summary's `skipped` under their kind (stores without a `kind` hold demos only).

Writes two stores (see `pipelines.pairs` for the second):

* a source store with the target store's layout (its own `rgb`, `state`, `joint_pos`, `eef_pose`,
  `tcp_track`, `sim_state`, ...) plus per-frame verification (`track_pos_err` mm, `track_rot_err`
  deg, `track_contact`) and per-episode meta (`target_episode`, base offset, error statistics);
* a pairs store whose frame map is exact (method `retarget`, confidence 1): source frame k is
  target frame k.

Replays run on workers (`pipelines.workers`) and are committed in target-episode order by this
process: source episode first, then its pair. A failed replay is left out of both and recorded, with
its reason, in the pairs store's `excluded` attribute. A rerun resumes: target episodes already
paired or excluded are skipped, and a source episode whose pair was not written (a run killed
between the two commits) gets its pair first.
"""

from __future__ import annotations

import os
import time
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass, field

import numpy as np
from pydantic import ConfigDict

from pipelines.camera import CameraSpec
from pipelines.config import Config
from pipelines.episode import SceneCache
from pipelines.pairs import append_pair, pairs_attrs
from pipelines.retarget.replay import ReplayResult, ReplaySpec, replay_episode
from pipelines.robots import get_robot
from pipelines.store import EpisodeStore, StoreError, episode_kinds
from pipelines.tasks import get_task
from pipelines.workers import OrderedPool, worker_cache

REQUIRED_KEYS = ("tcp_track",)


class RetargetError(ValueError):
    """Bad input to the retargeting stage (arms, stores, paths); nothing has been written."""


class RetargetConfig(Config):
    """Settings of a retargeting run (all of them are part of the output stores' identity). Field
    types are checked on construction and assignment; `check()` checks the arms, tasks and ranges."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    source: str = "sawyer"
    target: str | None = None  # None: the target store's robot
    max_pos_err_mm: float = 20.0  # tracking threshold on frames where the hand pushes on nothing
    lead: int = 1  # control ticks the joint command runs ahead of the pose (servo lag)
    base_search: bool = True
    tasks: list[str] | None = None  # None: every task of the target store

    def check(self) -> "RetargetConfig":
        try:
            get_robot(self.source)
            if self.target is not None:
                get_robot(self.target)
            for t in self.tasks or []:
                get_task(t)
        except ValueError as e:
            raise RetargetError(str(e)) from None
        if self.target is not None and self.source.lower() == self.target.lower():
            raise RetargetError(f"source and target arm are both {self.source!r}: retargeting needs two different arms")
        if not self.max_pos_err_mm > 0:
            raise RetargetError(f"max_pos_err_mm must be > 0, got {self.max_pos_err_mm}")
        if not 0 <= self.lead <= 4:
            raise RetargetError(f"lead must be 0..4 control ticks, got {self.lead}")
        return self

    def identity(self) -> dict:
        return {"source": self.source, "target": self.target, "max_pos_err_mm": float(self.max_pos_err_mm),
                "lead": self.lead, "base_search": self.base_search}


def open_target(path: str, cfg: RetargetConfig) -> EpisodeStore:
    """Open and check the target store; fills `cfg.target` from it."""
    if not os.path.exists(path):
        raise RetargetError(f"target store {path} does not exist")
    try:
        store = EpisodeStore.open(path, mode="r")
    except StoreError as e:
        raise RetargetError(str(e)) from None
    if store.attrs.get("kind") == "pairs":
        raise RetargetError(f"{path} is a pairs store; pass the target arm's episode store")
    robot = store.attrs.get("robot")
    if cfg.target is None:
        cfg.target = robot
    elif robot != cfg.target.lower():
        raise RetargetError(f"--tgt is {cfg.target!r} but the store {path} was recorded by {robot!r}")
    cfg.target = cfg.target.lower()
    cfg.source = cfg.source.lower()
    cfg.check()
    if store.n_episodes == 0:
        raise RetargetError(f"target store {path} holds no episodes")
    missing = [k for k in REQUIRED_KEYS if k not in store.keys]
    if missing:
        raise RetargetError(f"target store {path} lacks {missing} (the control-rate TCP trajectory that replay "
                            "follows); regenerate it with this version of `djepa data generate`")
    if cfg.tasks:   # a filter that selects nothing is a mistake, not an empty success
        have = set(store.meta_table()["task"].tolist())
        absent = [t for t in cfg.tasks if t not in have]
        if absent:
            raise RetargetError(f"target store {path} has no episodes of task(s) {absent}; its tasks: "
                                f"{', '.join(sorted(have))}")
    return store


def check_paths(target: str, out: str, pairs: str) -> None:
    paths = {os.path.abspath(p) for p in (target, out, pairs)}
    if len(paths) < 3:
        raise RetargetError("--store, --out and --pairs must be three different paths")


def source_attrs(target: EpisodeStore, cfg: RetargetConfig) -> dict:
    a = target.attrs
    config = dict(a.get("config", {}))
    config.update(robot=cfg.source, retarget=cfg.identity(), target_config=a.get("config", {}))
    return {**{k: v for k, v in a.items() if k not in ("format", "version", "data_keys", "package_versions")},
            "robot": cfg.source, "gripper": get_robot(cfg.source).gripper, "config": config,
            "retargeted_from": {"robot": cfg.target}}


# ---------------------------------------------------------------------- workers
def run_replay(spec: ReplaySpec) -> ReplayResult:
    """Entry point of a worker (also used in-process and by Ray); scenes are cached per process."""
    return replay_episode(spec, worker_cache("scenes", SceneCache))


def _failed(spec: ReplaySpec, reason: str) -> ReplayResult:
    return ReplayResult(spec, False, reason)


# ---------------------------------------------------------------------- the stage
@dataclass
class RetargetSummary:
    source_store: str
    pairs_store: str
    source: str
    target: str
    attempted: dict[str, int] = field(default_factory=dict)
    paired: dict[str, int] = field(default_factory=dict)
    existing: int = 0
    excluded: dict[str, dict[str, int]] = field(default_factory=dict)
    skipped: dict[str, dict[str, int]] = field(default_factory=dict)  # per task, by reason ("play")
    tracking: dict[str, dict[str, float]] = field(default_factory=dict)
    frames_written: int = 0
    wall_s: float = 0.0
    workers: int = 1

    def to_dict(self) -> dict:
        d = asdict(self)
        n = sum(self.paired.values())
        d["episodes_per_min"] = n / max(self.wall_s, 1e-9) * 60
        tried = sum(self.attempted.values())
        d["replay_success"] = n / tried if tried else None
        return d


def _tracking_stats(pos: list[np.ndarray], rot: list[np.ndarray], ik: list[np.ndarray]) -> dict:
    p, r = np.concatenate(pos), np.concatenate(rot)
    k = np.concatenate(ik) if ik else np.zeros(1)
    return {"pos_mm_median": float(np.median(p)), "pos_mm_p95": float(np.percentile(p, 95)),
            "pos_mm_max": float(p.max()), "rot_deg_median": float(np.median(r)),
            "rot_deg_p95": float(np.percentile(r, 95)), "rot_deg_max": float(r.max()),
            "ik_ms_median": float(np.median(k)), "frames": int(len(p))}


def retarget(cfg: RetargetConfig, target_path: str, out: str, pairs_path: str, *, workers: int = 1,
             ray_address: str | None = None, overwrite: bool = False, progress=None) -> RetargetSummary:
    """Replay the target store's successful episodes on `cfg.source` into `out` and `pairs_path`.

    `progress(event: dict)` is called after every committed (or excluded) target episode.
    """
    target = open_target(target_path, cfg)
    check_paths(target_path, out, pairs_path)
    tmeta = target.meta_table()
    if target.n_episodes and not (episode_kinds(tmeta, target.n_episodes) == "demo").any():
        target.close()
        raise RetargetError(f"target store {target_path} holds play episodes only: retargeting pairs demos "
                            f"(generate some with `djepa data generate --episodes N`)")
    camera = CameraSpec.from_attrs(target.attrs["camera"])
    tcfg = target.attrs.get("config", {})
    fps = int(target.attrs["fps"])
    # the workers first: a cluster that cannot be reached fails before any store is created
    pool = OrderedPool(run_replay, _failed, workers=workers, ray_address=ray_address)
    try:
        source = EpisodeStore.create(out, source_attrs(target, cfg), overwrite=overwrite)
    except BaseException:
        pool.close()
        raise
    try:
        pairs = EpisodeStore.create(pairs_path, pairs_attrs(
            pairs_path, method="retarget", source_store=out, target_store=target_path, source_robot=cfg.source,
            target_robot=cfg.target, fps=fps, config={"retarget": cfg.identity(), "target_config": tcfg},
            camera=target.attrs.get("camera")), overwrite=overwrite)
    except BaseException:
        source.close()
        pool.close()
        raise
    summary = RetargetSummary(out, pairs_path, cfg.source, cfg.target, workers=workers)
    t_start = time.perf_counter()
    try:
        excluded = list(pairs.attrs.get("excluded", []))
        paired = set(pairs.meta_table().get("target_episode", np.zeros(0, int)).tolist())
        smeta = source.meta_table()
        # A run killed between a source episode's commit and its pair's: write the pair now.
        for s_idx, t_idx in enumerate(smeta.get("target_episode", np.zeros(0, int)).tolist()):
            if t_idx not in paired:
                _append_pair(pairs, tmeta, int(t_idx), s_idx, int(smeta["length"][s_idx]))
                paired.add(t_idx)
        summary.existing = len(paired)
        done = paired | {int(e["target_episode"]) for e in excluded}
        tasks = set(cfg.tasks) if cfg.tasks else None
        kinds = episode_kinds(tmeta, target.n_episodes)
        selected = [i for i in range(target.n_episodes) if tasks is None or str(tmeta["task"][i]) in tasks]
        skipped = defaultdict(Counter)
        for i in selected:
            if kinds[i] != "demo":
                skipped[str(tmeta["task"][i])][str(kinds[i])] += 1
        summary.skipped = {t: dict(c) for t, c in skipped.items()}
        todo = [i for i in selected if kinds[i] == "demo" and bool(tmeta["success"][i]) and i not in done]
        jitter = float(tcfg.get("camera_jitter", 0.0))

        def spec(i: int) -> ReplaySpec:
            sl = target.episode_slice(i)
            return ReplaySpec(cfg.source, cfg.target, str(tmeta["task"][i]), int(tmeta["variation"][i]),
                              int(tmeta["seed"][i]), i, target.frames("tcp_track", sl.start, sl.stop), fps, camera,
                              jitter, cfg.max_pos_err_mm, cfg.lead, cfg.base_search)

        attempted, paired_n, excl = Counter(), Counter(), defaultdict(Counter)
        pos, rot, ik = defaultdict(list), defaultdict(list), defaultdict(list)
        queue = list(todo)
        while queue or pool.pending:
            while queue and pool.in_flight < pool.capacity:
                pool.submit(spec(queue.pop(0)))
            for _, sp, r in pool.ready():
                attempted[sp.task] += 1
                if r.success:
                    s_idx = source.append_episode(r.data, _source_meta(r))
                    _append_pair(pairs, tmeta, sp.target_episode, s_idx, r.frames)
                    paired_n[sp.task] += 1
                    summary.frames_written += r.frames
                    pos[sp.task].append(r.pos_err_mm)
                    rot[sp.task].append(r.rot_err_deg)
                    ik[sp.task].append(r.ik_ms)
                else:
                    excl[sp.task][r.reason.split(":")[0]] += 1
                    excluded.append({"target_episode": sp.target_episode, "task": sp.task, "reason": r.reason})
                    pairs.set_attrs({"excluded": excluded})
                if progress:
                    progress({"task": sp.task, "success": r.success, "reason": r.reason,
                              "done": sum(attempted.values()), "total": len(todo),
                              "paired": sum(paired_n.values()), "frames": summary.frames_written,
                              "elapsed": time.perf_counter() - t_start})
                if queue and pool.in_flight < pool.capacity:
                    pool.submit(spec(queue.pop(0)))
    finally:
        pool.close()
        source.close()
        pairs.close()
    summary.attempted, summary.paired = dict(attempted), dict(paired_n)
    summary.excluded = {t: dict(c) for t, c in excl.items()}
    summary.tracking = {t: _tracking_stats(pos[t], rot[t], ik[t]) for t in pos}
    summary.wall_s = time.perf_counter() - t_start
    return summary


def _append_pair(pairs: EpisodeStore, tmeta: dict, t_idx: int, s_idx: int, length: int) -> None:
    if int(tmeta["length"][t_idx]) != length:
        raise StoreError(f"source episode {s_idx} has {length} frames, its target episode {t_idx} "
                         f"{tmeta['length'][t_idx]}: the stores do not match")
    append_pair(pairs, task=str(tmeta["task"][t_idx]), variation=int(tmeta["variation"][t_idx]),
                seed=int(tmeta["seed"][t_idx]), source_episode=s_idx, target_episode=t_idx,
                frame_map=np.arange(length), confidence=np.ones(length))


def _source_meta(r: ReplayResult) -> dict:
    s = r.spec
    return {"task": s.task, "variation": s.variation, "seed": s.seed, "success": True,
            "target_episode": s.target_episode, "base_dx": r.base_offset[0], "base_dy": r.base_offset[1],
            "duration_s": r.seconds_simulated, "sim_state_size": int(r.data["sim_state"].shape[1]),
            "n_objects": int(r.data["object_pose"].shape[1]), **r.stats()}
