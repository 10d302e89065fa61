"""The data-generation stage: successful planner demonstrations (and task-agnostic play episodes) of a
task suite -> one episode store.

Work is one scene `(task, variation, seed)` at a time. Scenes are enumerated in a fixed order
(per task and kind: demo seeds `seed0, seed0+1, ...`, play seeds `pipelines.play.play_seed(seed0, i)`
from a separate range, variations cycling), run by local processes or Ray tasks, and committed to
the store *in submission order* by this (single-writer) process, one episode at a time. So the same
command always writes the same episodes of each task and kind, whatever the number of workers, and
a rerun skips every scene already committed (resume without duplicates). Failed scenes are counted
with their reason and replaced by the next seed, up to `max_attempts_factor` x the episodes
requested. Every episode carries a meta `kind` ("demo" or "play"); a store written before play
episodes existed has none (all demos): demos may still be appended to it, play episodes may not.
"""

from __future__ import annotations

import time
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass, field

import numpy as np
from pydantic import ConfigDict, Field

from pipelines.camera import CameraSpec
from pipelines.config import Config
from pipelines.config import load_config as load_typed_config
from pipelines.episode import EpisodeResult, EpisodeSpec, SceneCache, check_fps, record_episode
from pipelines.play import PLAY_SEED_OFFSET, play_seed
from pipelines.robots import get_robot
from pipelines.store import StoreError, episode_kinds, scene_id
from pipelines.tasks import get_task
from pipelines.workers import OrderedPool, worker_cache

FORMAT_VERSION = 2  # 2: episodes carry `tcp_track` (control-rate TCP trajectory)


class GenerateConfig(Config):
    """Everything that defines a generated store (the part that must match to resume is `identity`).
    Field types are checked on construction and assignment; `check()` checks the rest against the
    registries (robot, tasks, variations) and the seed ranges."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    robot: str = "panda"
    tasks: list[str] = Field(default_factory=lambda: ["pick_and_lift"])
    episodes: int = 4  # successful episodes per task
    play: int = 0  # play episodes per task (pipelines.play), in addition to the demos
    variations: list[int] | None = None  # None = all variations of each task, cycling
    seed0: int = 0
    fps: int = 5
    camera: CameraSpec = Field(default_factory=CameraSpec)
    camera_jitter: float = 0.0
    timing_random: bool = False
    max_attempts_factor: float = 3.0

    def check(self) -> "GenerateConfig":
        get_robot(self.robot)
        check_fps(self.fps)
        if self.episodes < 0:
            raise ValueError(f"episodes must be >= 0, got {self.episodes}")
        if self.play < 0:
            raise ValueError(f"play must be >= 0, got {self.play}")
        if self.episodes + self.play < 1:
            raise ValueError("nothing to generate: ask for at least one demo (--episodes) or play episode (--play)")
        if self.seed0 < 0:
            raise ValueError(f"seed0 must be >= 0, got {self.seed0}")
        if self.seed0 + self._limit(self.episodes) > PLAY_SEED_OFFSET:
            raise ValueError(f"demo seeds must stay below {PLAY_SEED_OFFSET} (the play seed range): "
                             f"seed0 {self.seed0} with {self.episodes} episodes reaches beyond it")
        if not self.tasks:
            raise ValueError("at least one task is required")
        for t in self.tasks:
            task = get_task(t)
            for v in self.variations or []:
                task.check_variation(v)
        if self.camera_jitter < 0:
            raise ValueError(f"camera_jitter must be >= 0, got {self.camera_jitter}")
        return self

    def identity(self) -> dict:
        """The settings that change what a frame means; a store is only extended with equal ones."""
        return {
            "robot": self.robot,
            "fps": self.fps,
            "camera": self.camera.as_dict(),
            "camera_jitter": self.camera_jitter,
            "timing_random": self.timing_random,
            "format_version": FORMAT_VERSION,
        }

    def spec(self, task: str, variation: int, seed: int, kind: str = "demo") -> EpisodeSpec:
        return EpisodeSpec(self.robot, task, variation, seed, self.fps, self.camera, self.camera_jitter,
                           self.timing_random, kind=kind)

    def requested(self, kind: str) -> int:
        """Episodes per task of `kind` ("demo" or "play")."""
        return self.episodes if kind == "demo" else self.play

    def _limit(self, n: int) -> int:
        """Scenes tried at most for `n` episodes."""
        return int(np.ceil(n * self.max_attempts_factor)) + 2 if n else 0

    def candidates(self, task: str, kind: str = "demo"):
        """Scenes of `task` in commit order: (variation, seed) for seeds seed0, seed0 + 1, ... (demos)
        or play_seed(seed0, 0), play_seed(seed0, 1), ... (play)."""
        variations = self.variations or list(range(get_task(task).n_variations))
        for i in range(self._limit(self.requested(kind))):
            seed = self.seed0 + i if kind == "demo" else play_seed(self.seed0, i)
            yield variations[i % len(variations)], seed


def load_config(path: str, **overrides) -> GenerateConfig:
    """A generation config from YAML (fields of `GenerateConfig`; `camera` a mapping of CameraSpec
    fields), `overrides` that are not None applied on top; an unknown or ill-typed field is an
    error that names it."""
    given = {k: v for k, v in overrides.items() if v is not None}
    return load_typed_config(GenerateConfig, path, given).check()


def store_attrs(cfg: GenerateConfig) -> dict:
    return {
        "format": "djepa-episodes",
        "version": FORMAT_VERSION,
        "robot": cfg.robot,
        "gripper": get_robot(cfg.robot).gripper,
        "fps": cfg.fps,
        "control_hz": 20,
        "camera": cfg.camera.to_attrs(),
        "config": cfg.identity(),
        "conventions": {
            "frame": "world, metres",
            "orientation": "quaternion wxyz (MuJoCo order) in eef_pose/object_pose; extrinsic xyz Euler in state",
            "state": "[x, y, z, roll, pitch, yaw, gripper], gripper 0 open .. 1 closed",
            "action": "[dxyz, rpy(R_{k+1} R_k^T), dgripper] between consecutive recorded frames; last frame 0",
        },
    }


def _is_legacy(store) -> bool:
    """A store written before episodes had a `kind`: its episodes are demos, and its meta fields (fixed
    by its first episode) have no room for `kind`, so only demos (without it) can be appended."""
    return store.n_episodes > 0 and "kind" not in store.meta_table()


def _legacy_error(out: str) -> StoreError:
    return StoreError(f"{out} was written before play episodes existed (its episodes have no 'kind'); "
                      "write play episodes to a new store (another --out)")


def check_store(cfg: GenerateConfig, out: str) -> None:
    """Refuse, before any work, to append play episodes to a store written before play existed."""
    from pipelines.store import EpisodeStore

    if not cfg.play:
        return
    try:
        store = EpisodeStore.open(str(out), mode="r")
    except Exception:  # noqa: BLE001 - no store yet, or not an episode store: `generate` handles it
        return
    try:
        if _is_legacy(store):
            raise _legacy_error(out)
    finally:
        store.close()


# ---------------------------------------------------------------------- workers
def run_one(spec: EpisodeSpec) -> EpisodeResult:
    """Entry point of a worker (also used in-process and by Ray); scenes are cached per process."""
    return record_episode(spec, worker_cache("scenes", SceneCache))


def _failed(spec: EpisodeSpec, reason: str) -> EpisodeResult:
    return EpisodeResult(spec, False, reason, None)


# ---------------------------------------------------------------------- the stage
@dataclass
class GenerateSummary:
    """Per task: demos (`requested`, `written`, `existing`, `failures` by reason) and play episodes
    (`play_*`; `play_failures`: play scenes dropped, too short; `play_truncated`: play episodes kept
    that a failed step ended early, by reason). `frames_written` counts both kinds."""

    store: str
    robot: str
    requested: dict[str, int]
    written: dict[str, int]
    existing: dict[str, int]
    failures: dict[str, dict[str, int]]
    attempts: int
    frames_written: int
    wall_s: float
    workers: int
    play_requested: dict[str, int] = field(default_factory=dict)
    play_written: dict[str, int] = field(default_factory=dict)
    play_existing: dict[str, int] = field(default_factory=dict)
    play_failures: dict[str, dict[str, int]] = field(default_factory=dict)
    play_truncated: dict[str, dict[str, int]] = field(default_factory=dict)
    play_frames_written: int = 0

    def to_dict(self) -> dict:
        d = asdict(self)
        wall = max(self.wall_s, 1e-9)
        n_play = sum(self.play_written.values())
        d["episodes_per_min"] = (sum(self.written.values()) + n_play) / wall * 60  # demos and play
        d["frames_per_s"] = self.frames_written / wall
        d["play_frames_per_episode"] = self.play_frames_written / n_play if n_play else None
        d["complete"] = (all(self.existing[t] + self.written[t] >= self.requested[t] for t in self.requested)
                         and all(self.play_existing[t] + self.play_written[t] >= self.play_requested[t]
                                 for t in self.play_requested))
        return d


def generate(
    cfg: GenerateConfig,
    out: str,
    *,
    workers: int = 1,
    ray_address: str | None = None,
    overwrite: bool = False,
    progress=None,
) -> GenerateSummary:
    """Generate `cfg.episodes` successful demos and `cfg.play` play episodes per task into the store
    at `out`.

    `progress(event: dict)` is called after every finished scene with running counts.
    """
    from pipelines.store import EpisodeStore

    cfg.check()
    pool = OrderedPool(run_one, _failed, workers=workers, ray_address=ray_address)   # before the store: an
    try:                                                                            # unreachable cluster writes nothing
        store = EpisodeStore.create(out, store_attrs(cfg), overwrite=overwrite)
    except BaseException:
        pool.close()
        raise
    meta = store.meta_table()
    legacy = _is_legacy(store)
    if legacy and cfg.play:
        store.close()
        pool.close()
        raise _legacy_error(out)
    kinds = episode_kinds(meta, store.n_episodes)
    existing = Counter(zip(meta.get("task", np.array([], dtype=str)).tolist(), kinds.tolist()))
    done_ids = set(store.scene_ids())
    # Streams of work: (task, kind), demos first; each in commit order, skipping committed scenes.
    streams = [(t, k) for k in ("demo", "play") for t in cfg.tasks]
    need = {st: max(0, cfg.requested(st[1]) - existing[st]) for st in streams}
    queues = {(t, k): [(v, s) for v, s in cfg.candidates(t, k) if scene_id(t, v, s) not in done_ids]
              for t, k in streams}
    pending = Counter()  # submitted, not yet committed, per stream
    written, failures, truncated = Counter(), defaultdict(Counter), defaultdict(Counter)
    attempts = frames = play_frames = 0
    t_start = time.perf_counter()

    def submit_more():
        nonlocal attempts
        progressed = True
        while pool.in_flight < pool.capacity and progressed:
            progressed = False
            for st in streams:
                if pool.in_flight >= pool.capacity:
                    break
                if written[st] + pending[st] < need[st] and queues[st]:
                    v, s = queues[st].pop(0)
                    pool.submit(cfg.spec(st[0], v, s, st[1]))
                    pending[st] += 1
                    attempts += 1
                    progressed = True

    try:
        submit_more()
        while pool.pending:
            for _, _, r in pool.ready():  # in submission order
                st = (t, kind) = (r.spec.task, r.spec.kind)
                pending[st] -= 1
                if r.success and written[st] < need[st]:
                    store.append_episode(r.data, episode_meta(r, with_kind=not legacy))
                    written[st] += 1
                    frames += r.frames
                    if kind == "play":
                        play_frames += r.frames
                        if r.reason:
                            truncated[t][r.reason.split(":")[0]] += 1
                elif not r.success:
                    failures[st][r.reason.split(":")[0]] += 1
                if progress:
                    progress({"task": t, "kind": kind, "success": r.success, "reason": r.reason,
                              "written": sum(written.values()), "requested": sum(need.values()),
                              "attempts": attempts, "frames": frames, "elapsed": time.perf_counter() - t_start})
                submit_more()
    finally:
        pool.close()
        store.close()

    def per_task(counter, kind):
        return {t: counter[(t, kind)] for t in cfg.tasks}

    return GenerateSummary(
        store=str(out),
        robot=cfg.robot,
        requested={t: cfg.episodes for t in cfg.tasks},
        written=per_task(written, "demo"),
        existing=per_task(existing, "demo"),
        failures={t: dict(c) for (t, k), c in failures.items() if k == "demo"},
        attempts=attempts,
        frames_written=frames,
        wall_s=time.perf_counter() - t_start,
        workers=workers,
        play_requested={t: cfg.play for t in cfg.tasks},
        play_written=per_task(written, "play"),
        play_existing=per_task(existing, "play"),
        play_failures={t: dict(c) for (t, k), c in failures.items() if k == "play"},
        play_truncated={t: dict(c) for t, c in truncated.items()},
        play_frames_written=play_frames,
    )


def episode_meta(r: EpisodeResult, with_kind: bool = True) -> dict:
    """Per-episode meta of a recorded episode (also the world model's own, `demojepa.onpolicy`);
    `with_kind=False` for stores written before episodes had a `kind`."""
    s = r.spec
    meta = {
        "task": s.task,
        "variation": s.variation,
        "seed": s.seed,
        "length": r.frames,
        # demos are kept only when they solve the task; play (and onpolicy) reports the task's check at its end
        "success": True if s.kind == "demo" else bool(r.task_success),
        "scene_id": scene_id(s.task, s.variation, s.seed),
        "duration_s": r.seconds_simulated,
        "sim_state_size": int(r.data["sim_state"].shape[1]),
        "n_objects": int(r.data["object_pose"].shape[1]),
    }
    if with_kind:
        meta["kind"] = s.kind
    return meta
