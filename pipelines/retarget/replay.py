"""Replay one target-arm episode on a source arm in the same scene, and verify the replay.

Given the target's control-rate TCP trajectory (`tcp_track`, see `pipelines.episode`):

1. Map it into the source arm's grip-site poses through the two tool frames (`calibration`), so the
   source grasps where the target grasped; the gripper command (closing fraction) carries over as is.
2. Place the source base: solve the whole trajectory kinematically with the tracker
   (`pipelines.ik.IKTracker`) at the arm's default place; if any pose stays out of reach, try nearby base offsets
   (`BASE_OFFSETS`) and keep the first that reaches every pose.
3. Reset the scene from the same seed with the source arm at the IK solution of the first pose, and
   run the physics: during every control period the joint servo targets ramp (first-order hold,
   `Sim.step_ramp`) along the IK trajectory `lead` ticks ahead (the critically damped 6 Hz servos
   lag by kv/kp = 53 ms, about one period), so objects are moved by the source arm's own contacts. Frames are rendered from the same camera (same jitter) at the
   same recorded ticks, so source frame k shows the moment of target frame k.
4. Verify: per-frame tool-pose error against the target (mm, degrees), the task's own success check,
   and a position-error threshold. Frames where the hand pushes on something it is not holding (a
   drawer front, a button, a lid, the table) are flagged in `track_contact`: there the two hands'
   shapes, not the tracking, decide where the TCP stops (a Sawyer hand is wider than a Panda hand,
   so it meets a drawer front ~2 cm earlier), so the threshold applies to the other frames and the
   task's success check judges the pushes.

Everything is in the world frame (m, rad, quaternions wxyz).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipelines.camera import CameraSpec
from pipelines.episode import Recorder, SceneCache, reset_scene, stage_scene
from pipelines.ik import IKSolver, IKTracker, solve_with_restarts
from pipelines.planner.kinematics import Kinematics
from pipelines.planner.plan import Pose
from pipelines.retarget.calibration import measured_tool_frame, pose_error, tool_frame
from pipelines.scene import set_base_offset
from pipelines.sim import CONTROL_HZ, Sim
from pipelines.tasks import get_task

REACH_TOL = 0.003  # m, kinematic residual above which a pose counts as out of reach
# Base offsets (m, world x-y) tried in order when a pose is out of reach at the default place.
BASE_OFFSETS = ((0.0, 0.0), (0.05, 0.0), (-0.05, 0.0), (0.0, 0.05), (0.0, -0.05), (0.10, 0.0),
                (0.05, 0.05), (0.05, -0.05), (-0.10, 0.0), (0.15, 0.0))


@dataclass
class ReplaySpec:
    """One replay. `tcp_track` is the target episode's (N, R, 8) control-rate track."""

    source: str
    target: str
    task: str
    variation: int
    seed: int
    target_episode: int
    tcp_track: np.ndarray
    fps: int = 5
    camera: CameraSpec = field(default_factory=CameraSpec)
    camera_jitter: float = 0.0
    max_pos_err_mm: float = 20.0
    lead: int = 1
    base_search: bool = True


@dataclass
class ReplayResult:
    spec: ReplaySpec
    success: bool
    reason: str
    data: dict[str, np.ndarray] | None = None
    base_offset: tuple[float, float] = (0.0, 0.0)
    ik_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pos_err_mm: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rot_err_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    seconds_simulated: float = 0.0

    @property
    def frames(self) -> int:
        return 0 if self.data is None else len(self.data["state"])

    def stats(self) -> dict:
        """Per-episode figures (mm, degrees, ms) for the store's meta and the benchmark."""
        p, r = self.pos_err_mm, self.rot_err_deg
        if not len(p):
            return {}
        return {"pos_err_median_mm": float(np.median(p)), "pos_err_p95_mm": float(np.percentile(p, 95)),
                "pos_err_max_mm": float(p.max()), "rot_err_median_deg": float(np.median(r)),
                "rot_err_p95_deg": float(np.percentile(r, 95)), "rot_err_max_deg": float(r.max()),
                "ik_ms_median": float(np.median(self.ik_ms)) if len(self.ik_ms) else 0.0}


def pushing(sim: Sim, pickable: dict[int, str]) -> bool:
    """Whether the gripper touches a body outside the robot that it is not holding (a grasp = a
    free body touched by two gripper bodies while closing; `pickable` maps free body ids to names)."""
    m, d, scene = sim.model, sim.data, sim.scene
    grip = set(int(g) for g in scene.gripper_geoms)
    robot = set(int(b) for b in scene.robot_bodies)
    for c in d.contact[: d.ncon]:
        g1, g2 = int(c.geom1), int(c.geom2)
        if (g1 in grip) == (g2 in grip):
            continue
        other = int(m.geom_bodyid[g2 if g1 in grip else g1])
        if other in robot:
            continue
        if other in pickable and sim.is_grasping(pickable[other]):
            continue
        return True
    return False


def pickable_bodies(sim: Sim) -> dict[int, str]:
    """Bodies with a free joint of their own (objects that can be picked up), id -> name."""
    import mujoco

    m = sim.model
    return {int(m.jnt_bodyid[j]): m.body(int(m.jnt_bodyid[j])).name
            for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE}


def target_poses(spec: ReplaySpec, cache: SceneCache) -> tuple[np.ndarray, np.ndarray, int]:
    """The target's tool poses (T, 7) and gripper commands (T,) at control ticks 0 .. T-1, where
    tick T-1 is the last recorded frame, and R (ticks per frame)."""
    track = np.asarray(spec.tcp_track, dtype=np.float64)
    n, R = track.shape[:2]
    flat = track.reshape(-1, 8)[: (n - 1) * R + 1]
    tf_t = measured_tool_frame(spec.target) or tool_frame(Sim(cache.scene(spec.target, spec.task, spec.variation)))
    return tf_t.site_to_tool(flat[:, :7]), flat[:, 7].copy(), R


def plan_joint_track(sim: Sim, task, spec: ReplaySpec, site: np.ndarray):
    """Base offset and joint trajectory (T, dof) reaching every grip-site pose of `site` kinematically,
    or (None, reason). Leaves the scene at the chosen base offset."""
    scene = sim.scene
    offsets = BASE_OFFSETS if spec.base_search else BASE_OFFSETS[:1]
    best = np.inf  # smallest worst-case residual over the offsets tried
    ik_s: list[float] = []
    for offset in offsets:
        set_base_offset(scene, offset)
        reset_scene(sim, task, spec.variation, spec.seed)
        kin = Kinematics(scene, sim.data.qpos.copy())
        q0 = solve_with_restarts(IKSolver(scene), Pose(site[0, :3], site[0, 3:]), scene.home_qpos,
                                 sim.data.qpos, np.random.default_rng(0),
                                 accept=lambda q: not kin.in_collision(q))
        if q0 is None:
            continue
        tracker = IKTracker(scene)
        tracker.reset(sim.data.qpos, q0)
        qs, residual = [q0], 0.0
        for pose in site[1:]:
            q, pos_err, _ = tracker.step(pose)
            qs.append(q)
            residual = max(residual, pos_err)
            if residual > REACH_TOL:
                break
        ik_s += tracker.solve_seconds
        if residual <= REACH_TOL:
            return offset, np.asarray(qs), np.asarray(ik_s) * 1e3
        best = min(best, residual)
    set_base_offset(scene, (0.0, 0.0))
    what = "no collision-free IK for the first pose" if not np.isfinite(best) else f"{best * 1e3:.0f}mm short"
    return None, f"unreachable:{what}", np.asarray(ik_s) * 1e3


def replay_episode(spec: ReplaySpec, cache: SceneCache | None = None, render: bool = True) -> ReplayResult:
    """Replay `spec` on the source arm; a failure comes back with its reason, never as an exception
    from the physics (divergence is a failed replay)."""
    cache = cache or SceneCache()
    task = get_task(spec.task)
    tool_t, grip, R = target_poses(spec, cache)
    if R != CONTROL_HZ // spec.fps:
        return ReplayResult(spec, False, f"bad_track:{R} ticks per frame at {spec.fps} fps")
    scene = cache.scene(spec.source, spec.task, spec.variation)
    sim = Sim(scene)
    tf_s = tool_frame(sim)
    site = tf_s.tool_to_site(tool_t)

    offset, qs, ik_ms = plan_joint_track(sim, task, spec, site)
    if offset is None:
        return ReplayResult(spec, False, qs, ik_ms=ik_ms)
    try:
        return _run(spec, cache, tf_s, tool_t, grip, qs, R, offset, ik_ms, render)
    except Exception as e:  # noqa: BLE001 - e.g. a physics divergence: the replay failed, the run goes on
        return ReplayResult(spec, False, f"replay_error:{type(e).__name__}:{e}", base_offset=offset, ik_ms=ik_ms)
    finally:
        set_base_offset(scene, (0.0, 0.0))


def _run(spec, cache, tf_s, tool_t, grip, qs, R, offset, ik_ms, render) -> ReplayResult:
    # the cached source scene, still at the base offset that plan_joint_track chose
    task, sim, camera, renderer = stage_scene(spec.source, spec.task, spec.variation, spec.seed, spec.camera,
                                              spec.camera_jitter, cache=cache, render=render, arm_q=qs[0])
    sim.command(qs[0], grip[0])
    pickable = pickable_bodies(sim)
    recorder = Recorder(sim, renderer, task.objects, R)
    recorder.record()
    contact = [False]
    t0, T = sim.time, len(qs)
    for t in range(T - 1):
        sim.command(qs[min(t + spec.lead, T - 1)], grip[t + 1])
        sim.step_ramp(qs[min(t + spec.lead, T - 1)], qs[min(t + 1 + spec.lead, T - 1)])
        recorder.on_control(sim)
        if (t + 1) % R == 0:
            contact.append(pushing(sim, pickable))
        if not np.isfinite(sim.data.qpos).all():
            return ReplayResult(spec, False, "diverged", base_offset=offset, ik_ms=ik_ms)
    data = recorder.arrays()
    pos_err, rot_err = pose_error(tf_s.site_to_tool(data["eef_pose"].astype(np.float64)), tool_t[::R])
    result = ReplayResult(spec, False, "", None, offset, ik_ms, pos_err, rot_err, sim.time - t0)
    contact = np.asarray(contact, dtype=bool)
    free = pos_err[~contact]
    if not task.success(sim):
        result.reason = "task_not_solved"
    elif len(free) and free.max() > spec.max_pos_err_mm:
        result.reason = f"tracking_error:{free.max():.0f}mm"
    else:
        result.success = True
        data["camera_pose"] = np.tile(np.concatenate([camera.position(), camera.quat_wxyz()]), (len(pos_err), 1))
        data["track_pos_err"] = pos_err.astype(np.float32)
        data["track_rot_err"] = rot_err.astype(np.float32)
        data["track_contact"] = contact
        result.data = data
    return result
