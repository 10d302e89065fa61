"""Closed-loop execution of a task plan on the simulated arm.

Every step is planned from the arm's *measured* configuration when the step starts (targets given
as callables are evaluated then too), turned into joint targets at the control rate, and tracked by
the arm's joint servos. `on_control(sim)` runs after every control period, which is where a
recorder picks the frames it keeps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipelines.ik import IKSolver, solve_with_restarts
from pipelines.planner.kinematics import Kinematics
from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause, Pose, Step, resolve
from pipelines.planner.rrt import plan_path
from pipelines.planner.trajectory import cartesian_line, time_parameterize
from pipelines.sim import CONTROL_HZ

JOINT_VMAX = 1.0  # rad/s, nominal joint speed limit of plans
SETTLE_TOL = 0.01  # rad, joint error accepted at the end of a motion
SETTLE_MAX = 1.0  # s, longest wait for the servos to converge
REACH_TOL = 0.02  # m, TCP error accepted at the end of a motion
LINEAR_CONTACT_DEPTH = 0.003  # m, penetration tolerated along straight-line moves (grazing contact)


@dataclass(frozen=True)
class Timing:
    """Timing randomisation so that independent demos of one task are not time-aligned.

    `speed_scale` multiplies every speed (joint and Cartesian); before each step a pause of
    U(pause_min, pause_max) s is inserted with probability `pause_prob`.
    """

    speed_scale: float = 1.0
    pause_prob: float = 0.0
    pause_min: float = 0.2
    pause_max: float = 0.8

    @staticmethod
    def randomized(rng: np.random.Generator, speed_range=(0.7, 1.3), pause_prob: float = 0.3) -> "Timing":
        return Timing(speed_scale=float(rng.uniform(*speed_range)), pause_prob=pause_prob)


@dataclass
class PlanResult:
    ok: bool
    reason: str = ""
    steps_done: int = 0
    control_steps: int = 0
    log: list[str] = field(default_factory=list)


class PlanFailure(Exception):
    pass


class Executor:
    """Runs plan steps on a `Sim`, re-planning each step from the measured state."""

    def __init__(self, sim, rng: np.random.Generator, timing: Timing, on_control=None, max_seconds: float = 60.0):
        self.sim = sim
        self.rng = rng
        self.timing = timing
        self.on_control = on_control
        self.max_control_steps = int(max_seconds * CONTROL_HZ)
        self.kin = Kinematics(sim.scene)
        self.ik = IKSolver(sim.scene)
        self.vmax = np.full(sim.scene.robot.dof, JOINT_VMAX * timing.speed_scale)
        self.count = 0
        self.q_cmd = sim.arm_q()

    # ------------------------------------------------------------------ low level
    def tick(self, q_target: np.ndarray) -> None:
        self.q_cmd = q_target
        self.sim.command(q_target)
        self.sim.step()
        self.count += 1
        if self.on_control is not None:
            self.on_control(self.sim)
        if self.count > self.max_control_steps:
            raise PlanFailure("timeout")

    def hold(self, seconds: float) -> None:
        for _ in range(int(round(seconds * CONTROL_HZ))):
            self.tick(self.q_cmd)

    def settle(self) -> None:
        """Hold the last target until the joints converge (or SETTLE_MAX elapses)."""
        for _ in range(int(SETTLE_MAX * CONTROL_HZ)):
            if np.abs(self.sim.arm_q() - self.q_cmd).max() < SETTLE_TOL:
                return
            self.tick(self.q_cmd)

    def follow(self, targets: np.ndarray) -> None:
        for q in targets:
            self.tick(q)
        self.settle()

    # ------------------------------------------------------------------ steps
    def run_step(self, step: Step) -> None:
        if self.timing.pause_prob > 0 and self.rng.random() < self.timing.pause_prob:
            self.hold(self.rng.uniform(self.timing.pause_min, self.timing.pause_max))
        if isinstance(step, MoveFree):
            self.move_free(resolve(step.target, self.sim), step.label)
        elif isinstance(step, MoveLinear):
            self.move_linear(resolve(step.target, self.sim), step)
        elif isinstance(step, Grip):
            self.sim.command(self.q_cmd, step.fraction)
            self.hold(step.duration / self.timing.speed_scale)
            if step.expect and not self.sim.is_grasping(step.expect):
                raise PlanFailure(f"grasp_failed:{step.label}")
        elif isinstance(step, Pause):
            self.hold(step.duration)
        else:
            raise TypeError(f"unknown plan step {step!r}")

    def _prepare_checker(self, contact_ok: tuple[str, ...] = ()) -> None:
        d = self.sim.data
        self.kin.snapshot(d.qpos, d.mocap_pos, d.mocap_quat)
        allowed = set()
        for body in contact_ok:
            allowed.update(int(g) for g in self.sim.body_geoms(body))
        # A held object moves with the gripper: never count gripper-object contacts as collisions.
        grip = set(int(g) for g in self.sim.scene.gripper_geoms)
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if g1 in grip and g2 not in self.kin.checked_geoms:
                allowed.add(g2)
            elif g2 in grip and g1 not in self.kin.checked_geoms:
                allowed.add(g1)
        self.kin.allow(allowed)

    def move_free(self, target: Pose, label: str) -> None:
        self._prepare_checker()
        q0 = self.sim.arm_q()
        q_goal = solve_with_restarts(
            self.ik, target, q0, self.sim.data.qpos, self.rng, accept=lambda q: not self.kin.in_collision(q)
        )
        if q_goal is None:
            raise PlanFailure(f"ik_failed:{label}")
        path = plan_path(self.kin, q0, q_goal, self.rng)
        if path is None:
            raise PlanFailure(f"no_path:{label}")
        self.follow(time_parameterize(path, self.vmax, CONTROL_HZ))
        self._check_reached(target, label)

    def move_linear(self, target: Pose, step: MoveLinear) -> None:
        self._prepare_checker(step.contact_ok)
        pos, quat = self.sim.tcp_pose()
        poses = cartesian_line(Pose(pos, quat), target, step.speed * self.timing.speed_scale, CONTROL_HZ)
        q = self.sim.arm_q()
        qpos = self.sim.data.qpos.copy()
        targets = []
        for pose in poses:
            q_next = self.ik.solve(pose, q, qpos, iters=40, posture=q)
            if q_next is None:
                raise PlanFailure(f"ik_failed:{step.label}")
            if self.kin.in_collision(q_next, depth=LINEAR_CONTACT_DEPTH):
                raise PlanFailure(f"collision:{step.label}")
            targets.append(q_next)
            q = q_next
        self.follow(np.asarray(targets))
        self._check_reached(target, step.label)

    def _check_reached(self, target: Pose, label: str) -> None:
        pos, _ = self.sim.tcp_pose()
        err = float(np.linalg.norm(pos - target.pos))
        if err > REACH_TOL:
            raise PlanFailure(f"not_reached:{label}:{err * 100:.1f}cm")


def run_plan(
    sim,
    steps: list[Step],
    *,
    rng: np.random.Generator | None = None,
    timing: Timing | None = None,
    on_control=None,
    max_seconds: float = 60.0,
) -> PlanResult:
    """Execute `steps` in closed loop; returns whether every step completed, and why not."""
    ex = Executor(sim, rng or np.random.default_rng(0), timing or Timing(), on_control, max_seconds)
    for i, step in enumerate(steps):
        try:
            ex.run_step(step)
        except PlanFailure as e:
            return PlanResult(False, str(e), i, ex.count)
    return PlanResult(True, "", len(steps), ex.count)
