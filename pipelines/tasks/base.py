"""The task interface: scene objects, seeded initial state, success check and waypoint plan.

A scene is `(task, variation, seed)`. The variation picks discrete scene parameters (colours, sizes,
target positions) and so the compiled model; the seed randomises the initial object state. Both are
independent of the robot, so the same scene id gives every arm the same initial object state.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from scipy.spatial.transform import Rotation

from pipelines.planner.plan import Pose, Step
from pipelines.scene import TABLE_TOP_Z

# A palette for colour variations (RGBA).
COLOURS = {
    "red": (0.85, 0.15, 0.15, 1),
    "green": (0.15, 0.7, 0.25, 1),
    "blue": (0.15, 0.35, 0.85, 1),
    "yellow": (0.9, 0.8, 0.15, 1),
    "purple": (0.6, 0.25, 0.75, 1),
    "orange": (0.95, 0.5, 0.1, 1),
    "cyan": (0.1, 0.75, 0.8, 1),
    "white": (0.9, 0.9, 0.9, 1),
}


def rgba(name: str) -> str:
    return " ".join(f"{c:g}" for c in COLOURS[name])


class Task(ABC):
    """Base class of every task. Subclasses set `name`, `description`, `variations` and implement
    `mjcf`, `reset`, `success` and `plan`.

    Attributes:
        name: registry name.
        description: one line, including the success condition.
        variations: list of dicts of scene parameters, indexed by the variation id.
        origin: "djepa" for our tasks, "robosuite" for tasks mirroring robosuite's environments.
        objects: body names whose poses are recorded every frame.
    """

    name: str = ""
    description: str = ""
    variations: list[dict] = [{}]
    origin: str = "djepa"
    objects: tuple[str, ...] = ()

    # ---------------------------------------------------------------- to implement
    @abstractmethod
    def mjcf(self, variation: int) -> str:
        """A `<mujoco>` snippet with the task's `<asset>` and `<worldbody>` (and any `<contact>`,
        `<equality>`...) to merge into the scene. World frame, metres; the table top is at
        z = TABLE_TOP_Z, centred at x = y = 0; the robot base sits at about x = -0.61.

        Geom groups: put task geoms in the default group 0 -- they are rendered, collide, and
        carry mass (robosuite's compiler takes inertia from group 0 only, so a group-1 geom has no
        mass). robosuite's own collision geoms are moved to a hidden group by `scene.py`.
        Purely visual geoms: group 1 with contype="0" conaffinity="0"."""

    @abstractmethod
    def reset(self, sim, rng: np.random.Generator) -> None:
        """Randomise the initial object state (poses, joint values) from `rng`. Called with the arm
        at home; must not depend on the robot."""

    @abstractmethod
    def success(self, sim) -> bool:
        """The task's own success check, reading the simulator state."""

    @abstractmethod
    def plan(self, sim) -> list[Step]:
        """The waypoint plan for the current scene (pre-grasp, grasp, lift, place, push, ...)."""

    # ---------------------------------------------------------------- provided
    @property
    def n_variations(self) -> int:
        return len(self.variations)

    def check_variation(self, variation: int) -> None:
        if not (isinstance(variation, (int, np.integer)) and 0 <= variation < self.n_variations):
            raise ValueError(
                f"task {self.name!r} has variations 0..{self.n_variations - 1}, got {variation!r}"
            )

    def params(self, variation: int) -> dict:
        self.check_variation(variation)
        return self.variations[variation]

    def describe(self) -> dict:
        return {
            "name": self.name,
            "origin": self.origin,
            "variations": self.n_variations,
            "variation_params": self.variations,
            "success": self.description,
        }


# -------------------------------------------------------------------- helpers for plans
def down_quat(sim, yaw: float = 0.0) -> np.ndarray:
    """A TCP orientation (wxyz) pointing straight down, rotated by `yaw` rad about world z.

    yaw = 0 is the robot's home grasp orientation (fingers closing along world y for every arm).
    """
    R0 = home_down_rotation(sim)
    R = Rotation.from_euler("z", yaw).as_matrix() @ R0
    q = Rotation.from_matrix(R).as_quat()  # xyzw
    return np.array([q[3], q[0], q[1], q[2]])


def home_down_rotation(sim) -> np.ndarray:
    """The home TCP rotation snapped to the nearest rotation whose approach axis is world -z."""
    cached = sim.scene.info.get("down_rotation")
    if cached is not None:
        return cached
    from pipelines.planner.kinematics import tcp_rotation_at

    R = tcp_rotation_at(sim.scene, sim.scene.home_qpos)
    x = R[:, 0].copy()
    x[2] = 0.0
    x /= np.linalg.norm(x)
    z = np.array([0.0, 0.0, -1.0])
    y = np.cross(z, x)
    R0 = np.stack([x, y, z], axis=1)
    sim.scene.info["down_rotation"] = R0
    return R0


def grasp_pose(sim, pos, yaw: float = 0.0) -> Pose:
    """Top-down TCP pose at `pos` (m, world) with gripper yaw `yaw` (rad)."""
    return Pose(pos, down_quat(sim, yaw))


def symmetric_yaw(yaw: float, period: float = np.pi / 2) -> float:
    """Fold an object yaw into (-period/2, period/2] (for grasping objects with symmetric faces)."""
    return float((yaw + period / 2) % period - period / 2)


def table_z(height: float = 0.0) -> float:
    """World z of a point `height` m above the table top."""
    return TABLE_TOP_Z + height
