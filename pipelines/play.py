"""Task-agnostic play episodes of the target arm in a task's scenes (DESIGN.md "target play store").

Stage 0 learns its action-conditioned world model from play, not from the evaluation tasks' demos:
the target arm moving about a task's scene and interacting with its objects without solving the task
on purpose. A play episode is built from 3-6 *segments*, the mix drawn from the scene's play stream
(`pipelines.episode.Stream.PLAY`):

* `replay`   (first segment only): a prefix of the task's own plan with every Pose target moved
  by 3-6 cm (never more than 1 cm down) and every gripper fraction redrawn;
* `reach_object` / `reach_free`: a free motion to a random pose near a task object / anywhere in
  the workspace (random yaw, a small tilt), with a random gripper command before it;
* `push`: down beside an object and a straight sweep through where it is, closed gripper;
* `grasp`: open, descend onto an object, close, lift, sometimes release.

Segments are the planner's own steps (`pipelines.planner.plan`); targets near objects are read when
their segment starts (an object another segment moved is found where it lies). This module builds
the plan (`play_plan`); recording is exactly that of demos (`pipelines.episode.record_play_episode`:
same Recorder, arrays, action = state delta). A step that fails (unreachable IK, collision, no
path, time-out) ends the episode early; the episode is kept when it has at least `MIN_FRAMES`
recorded frames. Its `success` is the task's own check at the end.

Play scenes are `(task, variation, seed)` scenes like demos but with seeds from a separate range
(`play_seed`), so a play scene never coincides with a demo scene (evaluation holds demo scenes out).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause, Pose, Step, resolve
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks.base import down_quat
from pipelines.tasks.common import sample_reachable, tip_depth

PLAY_SEED_OFFSET = 1_000_000
"""Play episode i of a run starting at seed0 uses seed `seed0 + PLAY_SEED_OFFSET + i`; demo seeds are
kept below PLAY_SEED_OFFSET (`GenerateConfig.validate`), so play and demo scenes never coincide, in
one run or across runs with different seed0. The one place that defines the play seed range."""

MIN_FRAMES = 8  # recorded frames a play episode needs to be kept
SEGMENTS = (3, 6)  # segments per episode, inclusive
REPLAY_PROB = 0.5  # probability that the first segment is a noisy replay of the task's plan
MIX = {"reach_object": 0.3, "reach_free": 0.2, "push": 0.25, "grasp": 0.25}  # the other segments
NOISE = (0.03, 0.06)  # m, norm of the replay's target perturbation
NOISE_DOWN_MAX = 0.01  # m, most a perturbation moves a target down (towards the table)
WORKSPACE_X, WORKSPACE_Y, WORKSPACE_Z = (-0.20, 0.12), (-0.25, 0.25), (0.05, 0.25)  # m (z above the table)
TILT_MAX = 0.15  # rad, tilt of random reach orientations away from straight down


def play_seed(seed0: int, i: int) -> int:
    """The seed of play episode `i` of a run starting at `seed0` (see `PLAY_SEED_OFFSET`)."""
    return int(seed0) + PLAY_SEED_OFFSET + int(i)


def is_play_seed(seed: int) -> bool:
    return int(seed) >= PLAY_SEED_OFFSET


# ---------------------------------------------------------------------- targets
class _Shifted:
    """A step target moved by `delta` (m, world) when the step starts."""

    def __init__(self, target, delta: np.ndarray):
        self.target, self.delta = target, np.asarray(delta, dtype=float)

    def __call__(self, sim) -> Pose:
        p = resolve(self.target, sim)
        return Pose(p.pos + self.delta, p.quat)


_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def body_top(sim, body: str) -> float:
    """World z (m) of the highest point of `body`'s subtree geoms (bounding-box corners)."""
    m, d = sim.model, sim.data
    top = -np.inf
    for g in sim.body_geoms(body):
        c, h = m.geom_aabb[g][:3], m.geom_aabb[g][3:]
        corners = d.geom_xpos[g] + (c + _CORNERS * h) @ d.geom_xmat[g].reshape(3, 3).T
        top = max(top, float(corners[:, 2].max()))
    return top if np.isfinite(top) else float(sim.body_pos(body)[2])


class _Anchor:
    """Where a body is: its world (x, y) and the height of its top (m), read once, when the first
    step of its segment starts."""

    def __init__(self, body: str):
        self.body, self.pos = body, None

    def __call__(self, sim) -> np.ndarray:
        if self.pos is None:
            self.pos = np.r_[sim.body_pos(self.body)[:2], body_top(sim, self.body)]
        return self.pos.copy()


class _Near:
    """A TCP pose at `anchor + offset` (m); `z` (world, m), when given, replaces the height, and never
    goes below `z_min`."""

    def __init__(self, anchor: _Anchor, offset, quat, z: float | None = None, z_min: float = -np.inf):
        self.anchor, self.offset, self.quat, self.z, self.z_min = anchor, np.asarray(offset, float), quat, z, z_min

    def __call__(self, sim) -> Pose:
        pos = self.anchor(sim) + self.offset
        if self.z is not None:
            pos[2] = self.z
        pos[2] = max(pos[2], self.z_min)
        return Pose(pos, self.quat)


# ---------------------------------------------------------------------- segments
def _perturb(rng: np.random.Generator) -> np.ndarray:
    d = rng.normal(size=3)
    d *= rng.uniform(*NOISE) / np.linalg.norm(d)
    d[2] = max(d[2], -NOISE_DOWN_MAX)
    return d


def noisy_replay(steps: list[Step], rng: np.random.Generator, objects: tuple[str, ...]) -> list[Step]:
    """The task's plan `steps` with every Pose target moved by 3-6 cm (at most 1 cm down), every
    gripper fraction redrawn uniformly in [0, 1] (no grasp expected), contact allowed with `objects`."""
    out: list[Step] = []
    for s in steps:
        if isinstance(s, MoveFree):
            out.append(MoveFree(_Shifted(s.target, _perturb(rng)), label=f"play-{s.label}"))
        elif isinstance(s, MoveLinear):
            out.append(MoveLinear(_Shifted(s.target, _perturb(rng)), speed=s.speed, label=f"play-{s.label}",
                                  contact_ok=tuple(dict.fromkeys(s.contact_ok + objects))))
        elif isinstance(s, Grip):
            out.append(Grip(float(rng.uniform(0.0, 1.0)), s.duration, label=f"play-{s.label}"))
        else:
            out.append(s)
    return out


def _random_quat(sim, rng: np.random.Generator) -> np.ndarray:
    """Straight down with a random yaw in [-pi/2, pi/2], tilted by up to TILT_MAX about a random
    horizontal axis (wxyz)."""
    w, x, y, z = down_quat(sim, float(rng.uniform(-np.pi / 2, np.pi / 2)))
    axis = np.r_[rng.normal(size=2), 0.0]
    tilt = Rotation.from_rotvec(axis / np.linalg.norm(axis) * rng.uniform(0.0, TILT_MAX))
    q = (tilt * Rotation.from_quat([x, y, z, w])).as_quat()
    return np.array([q[3], q[0], q[1], q[2]])


def _maybe_grip(rng: np.random.Generator) -> list[Step]:
    if rng.random() < 0.5:
        return [Grip(float(rng.choice([0.0, 1.0, rng.uniform()])), float(rng.uniform(0.3, 0.6)), label="play-grip")]
    return []


def reach_object(sim, rng: np.random.Generator, body: str) -> list[Step]:
    """A free move to a random pose 4-15 cm above the top of `body`, within 6 cm of it horizontally."""
    off = np.r_[rng.uniform(-0.06, 0.06, size=2), rng.uniform(0.04, 0.15)]
    z_min = TABLE_TOP_Z + 0.04
    return _maybe_grip(rng) + [MoveFree(_Near(_Anchor(body), off, _random_quat(sim, rng), z_min=z_min),
                                        label="play-reach-object")]


def reach_free(sim, rng: np.random.Generator) -> list[Step]:
    """A free move to a random pose in the workspace box (within every arm's reach)."""
    xy = sample_reachable(rng, WORKSPACE_X, WORKSPACE_Y)
    pos = np.r_[xy, TABLE_TOP_Z + rng.uniform(*WORKSPACE_Z)]
    return _maybe_grip(rng) + [MoveFree(Pose(pos, _random_quat(sim, rng)), label="play-reach-free")]


def push(sim, rng: np.random.Generator, body: str, objects: tuple[str, ...]) -> list[Step]:
    """Closed gripper down 7-10 cm beside `body`, a straight sweep through its position to 0-5 cm past
    it, fingertips 1-2.5 cm above the table, then up."""
    heading = rng.uniform(-np.pi, np.pi)
    d = np.array([np.cos(heading), np.sin(heading), 0.0])
    z = TABLE_TOP_Z + tip_depth(sim) + rng.uniform(0.01, 0.025)
    quat = down_quat(sim, float(rng.uniform(-np.pi / 2, np.pi / 2)))
    anchor = _Anchor(body)
    start, end = -d * rng.uniform(0.07, 0.10), d * rng.uniform(0.0, 0.05)
    return [
        Grip(1.0, 0.4, label="play-close"),
        MoveFree(_Near(anchor, start, quat, z=z + 0.08), label="play-above-push"),
        MoveLinear(_Near(anchor, start, quat, z=z), speed=0.06, label="play-push-down"),
        MoveLinear(_Near(anchor, end, quat, z=z), speed=float(rng.uniform(0.04, 0.08)), label="play-push",
                   contact_ok=objects),
        MoveLinear(_Near(anchor, end, quat, z=z + 0.06), speed=0.08, label="play-push-up", contact_ok=objects),
    ]


def grasp(sim, rng: np.random.Generator, body: str, objects: tuple[str, ...]) -> list[Step]:
    """Open, 10 cm above a point within 2 cm of `body`, descend to 1-3 cm below its top (never lower
    than the open fingertips allow), close, lift 6-15 cm, release half the time."""
    anchor = _Anchor(body)
    off = np.r_[rng.uniform(-0.02, 0.02, size=2), -rng.uniform(0.01, 0.03)]
    z_min = TABLE_TOP_Z + tip_depth(sim, closed=False) + 0.008
    quat = down_quat(sim, float(rng.uniform(-np.pi / 2, np.pi / 2)))
    at = _Near(anchor, off, quat, z_min=z_min)
    lift = float(rng.uniform(0.06, 0.15))
    steps: list[Step] = [
        Grip(0.0, 0.4, label="play-open"),
        MoveFree(_Shifted(at, (0.0, 0.0, 0.10)), label="play-above-grasp"),
        MoveLinear(at, speed=0.06, label="play-descend", contact_ok=objects),
        Grip(1.0, 0.6, label="play-close"),
        MoveLinear(_Shifted(at, (0.0, 0.0, lift)), speed=0.08, label="play-lift", contact_ok=objects),
    ]
    if rng.random() < 0.5:
        steps.append(Grip(0.0, 0.4, label="play-release"))
    return steps


def _movable(sim, objects: tuple[str, ...]) -> list[str]:
    """Task objects with mass (things a push or a grasp can move); all objects if none has."""
    m = sim.model
    heavy = [b for b in objects if m.body_subtreemass[sim.body_id(b)] > 0]
    return heavy or list(objects)


def play_plan(sim, task, rng: np.random.Generator) -> tuple[list[Step], list[str]]:
    """A play plan for the scene in `sim` (at its initial state): `(steps, segment names)`.

    3-6 segments drawn from `rng` (see the module docstring): a noisy replay of a prefix of the task's
    plan first with probability REPLAY_PROB (when the task can plan this scene), then reaches, pushes
    and grasp attempts mixed as MIX says, with a short pause after a segment now and then."""
    objects = tuple(task.objects)
    movable = _movable(sim, objects)
    n = int(rng.integers(SEGMENTS[0], SEGMENTS[1] + 1))
    steps: list[Step] = []
    names: list[str] = []
    if rng.random() < REPLAY_PROB:
        try:
            own = list(task.plan(sim))
        except Exception:  # noqa: BLE001 - a scene the task cannot plan still gets play
            own = []
        if own:
            k = int(rng.integers((len(own) + 1) // 2, len(own) + 1))
            steps += noisy_replay(own[:k], rng, objects)
            names.append("replay")
    kinds, p = list(MIX), np.array(list(MIX.values()))
    while len(names) < n:
        kind = str(rng.choice(kinds, p=p / p.sum()))
        if kind == "reach_object":
            steps += reach_object(sim, rng, str(rng.choice(objects)))
        elif kind == "reach_free":
            steps += reach_free(sim, rng)
        elif kind == "push":
            steps += push(sim, rng, str(rng.choice(movable)), objects)
        else:
            steps += grasp(sim, rng, str(rng.choice(movable)), objects)
        names.append(kind)
        if rng.random() < 0.3:
            steps.append(Pause(float(rng.uniform(0.2, 0.8)), label="play-pause"))
    return steps, names
