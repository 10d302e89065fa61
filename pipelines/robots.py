"""The robot arms, by name, built from robosuite's models.

Each arm comes with its usual gripper and robosuite's default mount. Names are lower case
(`panda`, `sawyer`, `ur5e`, `iiwa`, `kinova3`, `jaco`); `get_robot` raises a `ValueError`
that lists the valid names for anything else.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")


@dataclass(frozen=True)
class RobotSpec:
    """A robot arm of the registry.

    Attributes:
        name: registry name (`panda`, ...).
        model: robosuite robot model class name.
        gripper: robosuite gripper model class name.
        dof: number of arm joints (gripper excluded).
    """

    name: str
    model: str
    gripper: str
    dof: int

    def build(self, idn: int = 0):
        """Return `(robot_model, gripper_model)`: robosuite MJCF models, mount attached."""
        robot_cls, gripper_factory, base_factory = _robosuite_models(self.model)
        robot = robot_cls(idn=idn)
        robot.add_base(base=base_factory(robot.default_base, idn=idn))
        gripper = gripper_factory(self.gripper, idn=f"{idn}_right")
        robot.add_gripper(gripper)
        return robot, gripper

    def home_qpos(self) -> np.ndarray:
        """robosuite's initial joint configuration for this arm (rad), shape (dof,)."""
        robot_cls, _, _ = _robosuite_models(self.model)
        return np.asarray(robot_cls().init_qpos, dtype=np.float64)

    def gripper_ctrl_pattern(self) -> tuple[np.ndarray, np.ndarray]:
        """Normalised actuator commands in [-1, 1] for the fully open and fully closed gripper.

        Taken from robosuite's own `format_action` (driven to saturation, since some grippers
        integrate their command), so the sign conventions are robosuite's.
        """
        _, gripper_factory, _ = _robosuite_models(self.model)
        g = gripper_factory(self.gripper, idn="probe")
        for _ in range(400):
            closed = np.asarray(g.format_action(np.array([1.0])), dtype=np.float64)
        for _ in range(800):
            opened = np.asarray(g.format_action(np.array([-1.0])), dtype=np.float64)
        return opened, closed


ROBOTS: dict[str, RobotSpec] = {
    spec.name: spec
    for spec in (
        RobotSpec("panda", "Panda", "PandaGripper", 7),
        RobotSpec("sawyer", "Sawyer", "RethinkGripper", 7),
        RobotSpec("ur5e", "UR5e", "Robotiq85Gripper", 6),
        RobotSpec("iiwa", "IIWA", "Robotiq140Gripper", 7),
        RobotSpec("kinova3", "Kinova3", "Robotiq85Gripper", 7),
        RobotSpec("jaco", "Jaco", "JacoThreeFingerGripper", 7),
    )
}


def get_robot(name: str) -> RobotSpec:
    """Look up a robot by name; a `ValueError` lists the valid names otherwise."""
    try:
        return ROBOTS[name.lower()]
    except KeyError:
        raise ValueError(f"unknown robot {name!r}; valid robots: {', '.join(ROBOTS)}") from None


def _robosuite_models(model_name: str):
    """Import robosuite's model classes lazily.

    robosuite's import logs warnings about optional parts we do not use (private macro file,
    robosuite_models, whole-body IK); its console handler binds `sys.stderr` at import, so it is
    imported with stderr captured, which silences those messages for the process.
    """
    import contextlib
    import io

    with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        import robosuite.models.robots as robots
        from robosuite.models.bases import robot_base_factory
        from robosuite.models.grippers import gripper_factory
    return getattr(robots, model_name), gripper_factory, robot_base_factory
