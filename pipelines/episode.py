"""One episode: build the scene `(task, variation, seed)`, plan, execute and record it (a task
demonstration, or a play episode planned by `pipelines.play`).

Recording happens at `fps` (default 5) while control runs at 20 Hz; only recorded frames are
rendered. Per recorded frame: `rgb`, `state` and `action` (DESIGN.md conventions), `joint_pos`,
`eef_pose` (TCP position + quaternion wxyz), `gripper`, `object_pose`, the flattened MuJoCo
`sim_state` (for exact replay and re-rendering) and `tcp_track`, the control-rate trajectory that
cross-embodiment replay follows: for frame k, the R = CONTROL_HZ / fps control ticks from frame k
to frame k + 1, each as TCP position (m), quaternion wxyz and the gripper command (closing fraction)
that was applied during the control period ending at that tick; shape (N, R, 8). Row 0 of frame k
is the frame's own TCP pose.
"""

from __future__ import annotations

import enum
import zlib
from dataclasses import dataclass, field
from typing import NamedTuple

import mujoco
import numpy as np

from pipelines.actions import actions_from_states
from pipelines.camera import CameraSpec
from pipelines.planner.execute import Timing, run_plan
from pipelines.play import MIN_FRAMES, play_plan
from pipelines.render import FrameRenderer, apply_camera
from pipelines.scene import Scene, build_scene
from pipelines.sim import CONTROL_HZ, Sim
from pipelines.tasks import get_task
from pipelines.tasks.base import Task

SETTLE_S = 0.3  # s of physics after placing objects, before the first frame
TAIL_S = 0.4  # s recorded after the plan ends, so the final state is at rest


def check_fps(fps: int) -> int:
    """Recorded frame rates must divide the control rate."""
    if not isinstance(fps, (int, np.integer)) or fps <= 0 or CONTROL_HZ % fps:
        valid = [f for f in range(1, CONTROL_HZ + 1) if CONTROL_HZ % f == 0]
        raise ValueError(f"fps must divide the {CONTROL_HZ} Hz control rate: one of {valid}, got {fps!r}")
    return int(fps)


class Stream(enum.IntEnum):
    """The random streams of a scene (`scene_rng`), one per purpose. Their numbers are part of the
    recorded data: recording, replay on another arm and closed-loop imitation see the same objects
    and the same camera because they draw them from the same stream, and renumbering a stream
    changes every episode generated since."""

    OBJECTS = 0  # Task.reset: where the objects are (`reset_scene`)
    CAMERA_JITTER = 1  # CameraSpec.jittered: the episode's camera pose (`stage_scene`)
    PLANNER = 2  # run_plan: timing randomisation and IK restarts
    PLAY = 3  # pipelines.play.play_plan: a play episode's segments


def scene_rng(task: str, variation: int, seed: int, stream: Stream) -> np.random.Generator:
    """Random stream `stream` of the scene `(task, variation, seed)`, independent of the robot."""
    return np.random.default_rng([seed, variation, zlib.crc32(task.encode()), int(stream)])


KINDS = ("demo", "play", "onpolicy")
"""Per-episode `kind` of a store (a store without the field holds demos only): a task demonstration, a
task-agnostic play episode (`pipelines.play`), or a closed-loop episode of a world model's own planner
(`demojepa.onpolicy`, `djepa data onpolicy`). Only demos are task supervision: the other kinds always
train and are never held out (`demojepa.data.split_episodes`), and only demos are paired."""


@dataclass(frozen=True)
class EpisodeSpec:
    """What to record. `timing_random` turns on speed scaling and pauses (independent demos); `kind`
    picks a task demonstration or a task-agnostic play episode (`pipelines.play`)."""

    robot: str
    task: str
    variation: int
    seed: int
    fps: int = 5
    camera: CameraSpec = field(default_factory=CameraSpec)
    camera_jitter: float = 0.0
    timing_random: bool = False
    max_seconds: float = 40.0
    kind: str = "demo"  # "demo": the task's own plan, kept only if it solves the task; "play": pipelines.play


@dataclass
class EpisodeResult:
    spec: EpisodeSpec
    success: bool
    reason: str
    data: dict[str, np.ndarray] | None
    seconds_simulated: float = 0.0
    frames: int = 0
    task_success: bool | None = None  # the task's success check at the end (demos: True when kept)


class SceneCache:
    """Compiled scenes and their renderers per `(robot, task, variation)`, reused across seeds.

    Least-recently-used, at most `max_scenes` at a time: a compiled scene with its meshes,
    textures and GL context costs tens of MB, so an unbounded cache over a whole task suite and
    several arms runs a worker out of memory.
    """

    def __init__(self, max_scenes: int = 4):
        import atexit
        from collections import OrderedDict

        self.max_scenes = max_scenes
        self._scenes: OrderedDict[tuple, Scene] = OrderedDict()
        self._renderers: dict[tuple, FrameRenderer] = {}
        atexit.register(self.close)  # free GL contexts before the interpreter tears EGL down

    def close(self) -> None:
        while self._renderers:
            self._renderers.popitem()[1].close()

    def scene(self, robot: str, task: str, variation: int) -> Scene:
        key = (robot, task, variation)
        if key in self._scenes:
            self._scenes.move_to_end(key)
            return self._scenes[key]
        while len(self._scenes) >= self.max_scenes:
            old, _ = self._scenes.popitem(last=False)
            for rkey in [k for k in self._renderers if k[:3] == old]:
                self._renderers.pop(rkey).close()
        self._scenes[key] = build_scene(robot, get_task(task), variation)
        return self._scenes[key]

    def renderer(self, scene: Scene, camera: CameraSpec) -> FrameRenderer:
        """The scene's renderer of `camera`'s frames (one per view size, set up for its views)."""
        view = camera.views()[0]
        key = (scene.robot.name, scene.task_name, scene.variation, view.width, view.height)
        if key not in self._renderers:
            self._renderers[key] = FrameRenderer(scene.model, scene.camera, view.width, view.height)
        return self._renderers[key].for_camera(camera)


def reset_scene(sim: Sim, task, variation: int, seed: int, arm_q: np.ndarray | None = None) -> None:
    """Arm at home (or at `arm_q`, rad), objects from the scene's seed, physics settled."""
    sim.reset_home()
    if arm_q is not None:
        sim.data.qpos[sim.scene.arm_qpos] = arm_q
        sim.command(arm_q)
        mujoco.mj_forward(sim.model, sim.data)
    task.reset(sim, scene_rng(task.name, variation, seed, Stream.OBJECTS))
    sim.settle(SETTLE_S)


def frame_successes(robot: str, task_name: str, variation: int, seed: int, states: np.ndarray,
                    cache: "SceneCache | None" = None) -> np.ndarray:
    """The task's success check on every recorded MuJoCo state of an episode (restored in its scene,
    reset from its seed): per-frame booleans, e.g. robosuite's sparse reward for an export."""
    cache = cache or SceneCache()
    task = get_task(task_name)
    sim = Sim(cache.scene(robot, task_name, variation))
    reset_scene(sim, task, variation, seed)
    out = np.zeros(len(states), dtype=bool)
    for k, flat in enumerate(states):
        sim.set_state(flat)
        out[k] = bool(task.success(sim))
    return out


class Recorder:
    """Collects the recorded frames of an episode (every `every`-th control period)."""

    def __init__(self, sim: Sim, renderer: FrameRenderer | None, objects: tuple[str, ...], every: int):
        self.sim, self.renderer, self.objects, self.every = sim, renderer, objects, every
        self.ticks = 0
        self.track: list[np.ndarray] = []  # one row per control tick, from tick 0
        self.frames: dict[str, list] = {k: [] for k in
                                         ("rgb", "state", "joint_pos", "eef_pose", "gripper", "object_pose", "sim_state")}

    def record(self) -> None:
        sim, f = self.sim, self.frames
        sim.refresh()
        if self.ticks == 0 and not self.track:
            self.track_tick(fresh=True)
        if self.renderer is not None:
            f["rgb"].append(self.renderer.render(sim.data).copy())
        f["state"].append(sim.state())
        f["joint_pos"].append(sim.arm_q())
        f["eef_pose"].append(sim.eef_pose())
        f["gripper"].append(sim.gripper_fraction())
        f["object_pose"].append(sim.body_poses(list(self.objects)) if self.objects else np.zeros((0, 7)))
        f["sim_state"].append(sim.get_state())

    def track_tick(self, fresh: bool = False) -> None:
        """Append the control-rate row (TCP pose at this tick, gripper command of the period ending
        here); `fresh`: the kinematics were just recomputed (a recorded tick)."""
        sim = self.sim
        if not fresh:
            mujoco.mj_kinematics(sim.model, sim.data)
        self.track.append(np.concatenate([sim.eef_pose(), [sim.gripper_command]]))

    def on_control(self, sim: Sim) -> None:
        self.ticks += 1
        recorded = self.ticks % self.every == 0
        if recorded:
            self.record()
        self.track_tick(fresh=recorded)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.asarray(v) for k, v in self.frames.items() if len(v)}
        out["state"] = out["state"].astype(np.float32)
        out["action"] = actions_from_states(out["state"]).astype(np.float32)
        for k in ("joint_pos", "eef_pose", "gripper", "object_pose"):
            out[k] = out[k].astype(np.float32)
        out["tcp_track"] = self.track_array(len(out["state"]))
        return out

    def track_array(self, n_frames: int) -> np.ndarray:
        """The control-rate rows grouped per recorded frame, (n_frames, every, 8) float64; ticks past
        the last control period repeat the last row."""
        rows = np.asarray(self.track, dtype=np.float64)
        need = n_frames * self.every
        if len(rows) < need:
            rows = np.concatenate([rows, np.repeat(rows[-1:], need - len(rows), axis=0)])
        return rows[:need].reshape(n_frames, self.every, 8)


class StagedScene(NamedTuple):
    """A scene as an episode starts (`stage_scene`)."""

    task: Task
    sim: Sim
    camera: CameraSpec  # the episode's (jittered) camera, applied to the scene
    renderer: FrameRenderer | None  # of that camera; None when not rendering


def stage_scene(robot: str, task: str, variation: int, seed: int, camera: CameraSpec, camera_jitter: float = 0.0,
                *, cache: SceneCache | None = None, render: bool = True,
                arm_q: np.ndarray | None = None) -> StagedScene:
    """The scene `(robot, task, variation)` as an episode of seed `seed` starts: a new `Sim` of the
    cached scene reset from the seed (`reset_scene`: arm at home, or at `arm_q` rad; objects from
    `Stream.OBJECTS`), `camera` jittered by `camera_jitter` from `Stream.CAMERA_JITTER` and applied,
    and with `render` the cache's renderer of that camera.

    Recording (`start_episode`), replay on another arm (`pipelines.retarget.replay`) and closed-loop
    imitation (`demojepa.target_arm.TargetArm`) all start here, so one `(task, variation, seed, camera,
    camera_jitter)` gives the same objects and the same picture framing on every arm."""
    cache = cache or SceneCache()
    task_obj = get_task(task)
    scene = cache.scene(robot, task, variation)
    sim = Sim(scene)
    reset_scene(sim, task_obj, variation, seed, arm_q)
    camera = camera.jittered(scene_rng(task, variation, seed, Stream.CAMERA_JITTER), camera_jitter)
    apply_camera(scene.model, sim.data, scene.camera, camera)
    renderer = cache.renderer(scene, camera) if render else None
    return StagedScene(task_obj, sim, camera, renderer)


def start_episode(spec: EpisodeSpec, cache: SceneCache | None = None, render: bool = True) -> StagedScene:
    """The scene of `spec` staged for recording (`stage_scene`)."""
    return stage_scene(spec.robot, spec.task, spec.variation, spec.seed, spec.camera, spec.camera_jitter,
                       cache=cache, render=render)


def record_tail(sim: Sim, recorder: Recorder) -> None:
    """`TAIL_S` s with the last commands held after the plan ends, recorded (the final state at rest)."""
    for _ in range(int(TAIL_S * CONTROL_HZ)):
        sim.step()
        recorder.on_control(sim)


def episode_arrays(recorder: Recorder, camera: CameraSpec) -> dict[str, np.ndarray]:
    """The recorded arrays of an episode plus the per-frame `camera_pose` (position + quaternion wxyz)."""
    data = recorder.arrays()
    data["camera_pose"] = np.tile(np.concatenate([camera.position(), camera.quat_wxyz()]), (len(data["state"]), 1))
    return data


def record_episode(spec: EpisodeSpec, cache: SceneCache | None = None, render: bool = True) -> EpisodeResult:
    """Plan and execute one demonstration, recording it; failures come back with a reason.

    A play spec (`spec.kind == "play"`) is recorded by `record_play_episode`."""
    if spec.kind == "play":
        return record_play_episode(spec, cache, render)
    if spec.kind != "demo":
        raise ValueError(f"episode kind must be one of {KINDS}, got {spec.kind!r}")
    task, sim, camera, renderer = start_episode(spec, cache, render)
    if task.success(sim):
        return EpisodeResult(spec, False, "success_at_start", None)

    recorder = Recorder(sim, renderer, task.objects, CONTROL_HZ // spec.fps)
    recorder.record()
    plan_rng = scene_rng(spec.task, spec.variation, spec.seed, Stream.PLANNER)
    timing = Timing.randomized(plan_rng) if spec.timing_random else Timing()
    t0 = sim.time
    try:
        steps = task.plan(sim)
    except Exception as e:  # a plan that cannot be built for this scene is a failed episode
        return EpisodeResult(spec, False, f"plan_error:{type(e).__name__}:{e}", None)
    result = run_plan(sim, steps, rng=plan_rng, timing=timing, on_control=recorder.on_control,
                      max_seconds=spec.max_seconds)
    if not result.ok:
        return EpisodeResult(spec, False, result.reason, None, sim.time - t0)
    record_tail(sim, recorder)
    if not task.success(sim):
        return EpisodeResult(spec, False, "task_not_solved", None, sim.time - t0)
    data = episode_arrays(recorder, camera)
    return EpisodeResult(spec, True, "", data, sim.time - t0, len(data["state"]), task_success=True)


def record_play_episode(spec: EpisodeSpec, cache: SceneCache | None = None, render: bool = True) -> EpisodeResult:
    """Build (`pipelines.play.play_plan`), execute and record one play episode of the scene of `spec`
    (`spec.kind == "play"`).

    Kept (`success=True` on the result: the episode is usable) when it has at least MIN_FRAMES frames;
    `reason` is then "" if the whole plan ran, else the failure that ended it early; `task_success` is
    the task's check at the end. Too short: `success=False`, reason `too_short:<why it ended>`."""
    task, sim, camera, renderer = start_episode(spec, cache, render)
    recorder = Recorder(sim, renderer, task.objects, CONTROL_HZ // spec.fps)
    recorder.record()
    play_rng = scene_rng(spec.task, spec.variation, spec.seed, Stream.PLAY)
    plan_rng = scene_rng(spec.task, spec.variation, spec.seed, Stream.PLANNER)
    timing = Timing.randomized(plan_rng) if spec.timing_random else Timing()
    t0 = sim.time
    steps, _ = play_plan(sim, task, play_rng)
    result = run_plan(sim, steps, rng=plan_rng, timing=timing, on_control=recorder.on_control,
                      max_seconds=spec.max_seconds)
    record_tail(sim, recorder)
    n = len(recorder.frames["state"])
    if n < MIN_FRAMES:
        return EpisodeResult(spec, False, f"too_short:{result.reason}", None, sim.time - t0, n)
    data = episode_arrays(recorder, camera)
    return EpisodeResult(spec, True, result.reason, data, sim.time - t0, n, task_success=bool(task.success(sim)))
