"""The data-generation stage: successful planner demonstrations of a task suite -> one episode store.

Work is one scene `(task, variation, seed)` at a time. Scenes are enumerated in a fixed order
(per task: seeds `seed0, seed0+1, ...`, variations cycling), run by local processes or Ray tasks,
and committed to the store *in that order* by this (single-writer) process, one episode at a time.
So the same command always writes the same episodes, whatever the number of workers, and a rerun
skips every scene already committed (resume without duplicates). Failed scenes are counted with
their reason and replaced by the next seed, up to `max_attempts_factor` x the episodes requested.
"""

from __future__ import annotations

import time
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass, field

import numpy as np

from pipelines.camera import CameraSpec
from pipelines.episode import EpisodeResult, EpisodeSpec, SceneCache, check_fps, record_episode
from pipelines.robots import get_robot
from pipelines.store import scene_id
from pipelines.tasks import get_task
from pipelines.workers import OrderedPool, worker_cache

FORMAT_VERSION = 2  # 2: episodes carry `tcp_track` (control-rate TCP trajectory)


@dataclass
class GenerateConfig:
    """Everything that defines a generated store (the part that must match to resume is `identity`)."""

    robot: str = "panda"
    tasks: list[str] = field(default_factory=lambda: ["pick_and_lift"])
    episodes: int = 4  # successful episodes per task
    variations: list[int] | None = None  # None = all variations of each task, cycling
    seed0: int = 0
    fps: int = 5
    camera: CameraSpec = field(default_factory=CameraSpec)
    camera_jitter: float = 0.0
    timing_random: bool = False
    max_attempts_factor: float = 3.0

    def validate(self) -> None:
        get_robot(self.robot)
        check_fps(self.fps)
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if not self.tasks:
            raise ValueError("at least one task is required")
        for t in self.tasks:
            task = get_task(t)
            for v in self.variations or []:
                task.check_variation(v)
        if self.camera_jitter < 0:
            raise ValueError(f"camera_jitter must be >= 0, got {self.camera_jitter}")

    def identity(self) -> dict:
        """The settings that change what a frame means; a store is only extended with equal ones."""
        return {
            "robot": self.robot,
            "fps": self.fps,
            "camera": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.camera).items()},
            "camera_jitter": self.camera_jitter,
            "timing_random": self.timing_random,
            "format_version": FORMAT_VERSION,
        }

    def spec(self, task: str, variation: int, seed: int) -> EpisodeSpec:
        return EpisodeSpec(self.robot, task, variation, seed, self.fps, self.camera, self.camera_jitter,
                           self.timing_random)

    def candidates(self, task: str):
        """Scenes of `task` in commit order: (variation, seed) for seed0, seed0 + 1, ..."""
        variations = self.variations or list(range(get_task(task).n_variations))
        limit = int(np.ceil(self.episodes * self.max_attempts_factor)) + 2
        for i in range(limit):
            yield variations[i % len(variations)], self.seed0 + i


def load_config(path: str, **overrides) -> GenerateConfig:
    """Read a generation config from YAML; an unknown or ill-typed field is an error that names it."""
    import yaml

    with open(path) as f:
        raw = yaml.safe_load(f) or {}
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: expected a mapping of GenerateConfig fields")
    raw.update({k: v for k, v in overrides.items() if v is not None})
    allowed = {f.name: f for f in GenerateConfig.__dataclass_fields__.values()}
    for key in raw:
        if key not in allowed:
            raise ValueError(f"{path}: unknown field {key!r}; allowed: {', '.join(allowed)}")
    if "camera" in raw:
        cam = raw["camera"]
        if not isinstance(cam, dict):
            raise ValueError(f"{path}: field 'camera' must be a mapping of CameraSpec fields")
        unknown = set(cam) - set(CameraSpec.__dataclass_fields__)
        if unknown:
            raise ValueError(f"{path}: unknown camera field(s) {sorted(unknown)}; "
                             f"allowed: {', '.join(CameraSpec.__dataclass_fields__)}")
        if "lookat" in cam:
            cam["lookat"] = tuple(cam["lookat"])
        raw["camera"] = CameraSpec(**cam)
    types = {"robot": str, "tasks": list, "episodes": int, "variations": (list, type(None)), "seed0": int,
             "fps": int, "camera_jitter": (int, float), "timing_random": bool, "max_attempts_factor": (int, float)}
    for key, typ in types.items():
        if key in raw and not isinstance(raw[key], typ) or (key in raw and typ is int and isinstance(raw[key], bool)):
            raise ValueError(f"{path}: field {key!r} has the wrong type ({type(raw[key]).__name__})")
    cfg = GenerateConfig(**raw)
    cfg.validate()
    return cfg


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


# ---------------------------------------------------------------------- workers
def run_one(spec: EpisodeSpec) -> EpisodeResult:
    """Entry point of a worker (also used in-process and by Ray); scenes are cached per process."""
    return record_episode(spec, worker_cache("scenes", SceneCache))


def _failed(spec: EpisodeSpec, reason: str) -> EpisodeResult:
    return EpisodeResult(spec, False, reason, None)


# ---------------------------------------------------------------------- the stage
@dataclass
class GenerateSummary:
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

    def to_dict(self) -> dict:
        d = asdict(self)
        d["episodes_per_min"] = sum(self.written.values()) / max(self.wall_s, 1e-9) * 60
        d["frames_per_s"] = self.frames_written / max(self.wall_s, 1e-9)
        d["complete"] = all(self.existing[t] + self.written[t] >= self.requested[t] for t in self.requested)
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
    """Generate `cfg.episodes` successful episodes per task into the store at `out`.

    `progress(event: dict)` is called after every finished scene with running counts.
    """
    from pipelines.store import EpisodeStore

    cfg.validate()
    store = EpisodeStore.create(out, store_attrs(cfg), overwrite=overwrite)
    meta = store.meta_table()
    done_ids = set(store.scene_ids())
    existing = Counter(str(t) for t in meta.get("task", [])) if store.n_episodes else Counter()
    need = {t: max(0, cfg.episodes - existing[t]) for t in cfg.tasks}

    # Candidate queue per task, in commit order, skipping committed scenes.
    queues = {t: [(v, s) for v, s in cfg.candidates(t) if scene_id(t, v, s) not in done_ids] for t in cfg.tasks}
    pending = Counter()  # submitted, not yet committed, per task
    written, failures = Counter(), defaultdict(Counter)
    attempts = frames = 0
    t_start = time.perf_counter()
    pool = OrderedPool(run_one, _failed, workers=workers, ray_address=ray_address)

    def submit_more():
        nonlocal attempts
        progressed = True
        while pool.in_flight < pool.capacity and progressed:
            progressed = False
            for t in cfg.tasks:
                if pool.in_flight >= pool.capacity:
                    break
                if written[t] + pending[t] < need[t] and queues[t]:
                    v, s = queues[t].pop(0)
                    pool.submit(cfg.spec(t, v, s))
                    pending[t] += 1
                    attempts += 1
                    progressed = True

    try:
        submit_more()
        while pool.pending:
            for _, _, r in pool.ready():  # in submission order
                t = r.spec.task
                pending[t] -= 1
                if r.success and written[t] < need[t]:
                    store.append_episode(r.data, _episode_meta(r))
                    written[t] += 1
                    frames += r.frames
                elif not r.success:
                    failures[t][r.reason.split(":")[0]] += 1
                if progress:
                    progress({"task": t, "success": r.success, "reason": r.reason, "written": sum(written.values()),
                              "requested": sum(need.values()), "attempts": attempts, "frames": frames,
                              "elapsed": time.perf_counter() - t_start})
                submit_more()
    finally:
        pool.close()
        store.close()

    return GenerateSummary(
        store=str(out),
        robot=cfg.robot,
        requested={t: cfg.episodes for t in cfg.tasks},
        written=dict((t, written[t]) for t in cfg.tasks),
        existing=dict((t, existing[t]) for t in cfg.tasks),
        failures={t: dict(c) for t, c in failures.items()},
        attempts=attempts,
        frames_written=frames,
        wall_s=time.perf_counter() - t_start,
        workers=workers,
    )


def _episode_meta(r: EpisodeResult) -> dict:
    s = r.spec
    return {
        "task": s.task,
        "variation": s.variation,
        "seed": s.seed,
        "length": r.frames,
        "success": True,
        "scene_id": scene_id(s.task, s.variation, s.seed),
        "duration_s": r.seconds_simulated,
        "sim_state_size": int(r.data["sim_state"].shape[1]),
        "n_objects": int(r.data["object_pose"].shape[1]),
    }
