"""The robot arms, by name: robosuite's single-arm robots, and arms users bring.

Built-in (`ROBOTS`): every single-arm manipulator robosuite ships, each with its usual gripper and
robosuite's default mount: `panda`, `sawyer`, `ur5e`, `iiwa`, `kinova3`, `jaco`, `xarm7`, `spotarm`
(robosuite's Spot arm on its default fixed mount; the legged Spot it rides in robosuite is not
supported, see `NOT_SUPPORTED`). A user arm (an MJCF file plus a short spec, `pipelines.arms`) is
registered by `register_robot(path)`, by naming spec files in the `DJEPA_ROBOTS` environment
variable (`os.pathsep`-separated; child processes inherit it, and `register_robot` adds to it), or
by a Python entry point of the group `demojepa.robots` (a spec path, dict or `RobotSpec`, or a
callable returning one or a list of them). `get_robot` finds all of them; anything else is a
`ValueError` that lists the valid names.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from pipelines.arms import UserArm, load_user_arm, quiet_robosuite

os.environ.setdefault("MUJOCO_GL", "egl")

ENV_VAR = "DJEPA_ROBOTS"
ENTRY_POINT_GROUP = "demojepa.robots"
GRIP_SITE = "gripper0_right_grip_site"


@dataclass(frozen=True)
class RobotSpec:
    """A robot arm of the registry.

    Attributes:
        name: registry name (`panda`, ...).
        model: robosuite robot model class name (a user arm's: its generated class's).
        gripper: robosuite gripper model class name.
        dof: number of arm joints (gripper excluded).
        home: home joint angles (rad) when not robosuite's `init_qpos`.
        table_x: robot base x (m) relative to the table's near edge, when not robosuite's.
        tcp: `(body, pos, quat)`: where the tool-centre point (the gripper's grip site) goes, when
            not where robosuite's gripper has it.
        source: `robosuite`, or the user spec it came from.
        notes: what the arm cannot do (measured; `djepa robots` shows it).
        arm: the user arm spec (`pipelines.arms.UserArm`), None for robosuite's arms.
    """

    name: str
    model: str
    gripper: str
    dof: int
    home: tuple[float, ...] | None = None
    table_x: float | None = None
    tcp: tuple[str, tuple[float, float, float], tuple[float, float, float, float]] | None = None
    source: str = "robosuite"
    notes: str = ""
    arm: UserArm | None = None

    def _model_class(self):
        robot_cls, _, _ = _robosuite_models(self.model)
        return self.arm.model_class() if self.arm is not None else robot_cls

    def build(self, idn: int = 0):
        """Return `(robot_model, gripper_model)`: robosuite MJCF models, mount attached."""
        _, gripper_factory, base_factory = _robosuite_models(self.model)
        robot = self._model_class()(idn=idn)
        robot.add_base(base=base_factory(robot.default_base, idn=idn))
        gripper = gripper_factory(self.gripper, idn=f"{idn}_right")
        robot.add_gripper(gripper)
        if self.tcp is not None:
            _move_site(robot.worldbody, GRIP_SITE, *self.tcp)
        elif self.arm is not None and self.arm.tool_site:
            _move_site_to(robot.worldbody, GRIP_SITE, f"{robot.naming_prefix}{self.arm.tool_site}")
        return robot, gripper

    def table_base(self, robot_model, table_length: float) -> np.ndarray:
        """World (x, y, z) of the robot base in the table arena (robosuite's `base_xpos_offset`)."""
        if self.table_x is None:
            return np.asarray(robot_model.base_xpos_offset["table"](table_length), dtype=np.float64)
        return np.array([self.table_x - table_length / 2, 0.0, 0.0])

    def home_qpos(self) -> np.ndarray:
        """The arm's home joint configuration (rad), shape (dof,): robosuite's `init_qpos` unless
        the spec sets its own."""
        if self.home is not None:
            return np.asarray(self.home, dtype=np.float64)
        return np.asarray(self._model_class()().init_qpos, dtype=np.float64)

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

    def describe(self) -> dict:
        """One row of `djepa robots`."""
        return {"name": self.name, "dof": self.dof, "gripper": self.gripper, "model": self.model,
                "source": self.source, "notes": self.notes}


# robosuite's Spot arm: its BDGripper's grip site sits at the wrist with z pointing back along the
# arm; our TCP is a point between the jaws, 2 cm in from their tips, z along the approach and y along
# the jaw's closing direction like the other grippers'. Home: wrist turned 90 deg so that the jaw
# closes along world y (as every arm's at yaw 0) and the TCP raised clear of the reach marker box.
SPOT_TCP = ("gripper0_right_right_gripper", (0.216, 0.0, -0.014), (0.5, 0.5, 0.5, 0.5))
SPOT_HOME = (-0.034, -1.57, 1.716, 0.0, 1.425, 1.537)  # rad; TCP at (-0.20, 0.00, 1.05) m, pointing down

# Notes: what an arm cannot do, from benchmarks/bench_planner.py (20 seeds a task unless said) and
# bench_retarget.py (3 Panda episodes a task) runs; README.md has the figures.
XARM7_NOTES = ("every task plans (17-20/20); replaying the Panda's slide_block_to_target fails (0/3): its "
               "fingertips reach 3.5 cm past the grip site (Panda's 0.9 cm), too low for the Panda's push path")
SPOT_NOTES = ("its shoulder sits 11 cm above the table and its TCP 22 cm past the wrist: top-down poses high "
              "over the table's far half are out of reach (basketball_in_hoop 0/20, stack 1/20, "
              "put_rubbish_in_bin 3/20: ik_failed); with its one hinged jaw, grasp tasks often end unsolved "
              "(lift 11/20, pick_and_lift 7/20, phone_on_base 0/20) and the cup grasp stops 3 cm short "
              "(pick_up_cup 0/20); reach, push_button, close_drawer 19-20/20")

ROBOTS: dict[str, RobotSpec] = {
    spec.name: spec
    for spec in (
        RobotSpec("panda", "Panda", "PandaGripper", 7),
        RobotSpec("sawyer", "Sawyer", "RethinkGripper", 7),
        RobotSpec("ur5e", "UR5e", "Robotiq85Gripper", 6, notes="door 0/20: the handle is out of reach from its mount"),
        RobotSpec("iiwa", "IIWA", "Robotiq140Gripper", 7),
        RobotSpec("kinova3", "Kinova3", "Robotiq85Gripper", 7, notes="door fails (10-seed run)"),
        RobotSpec("jaco", "Jaco", "JacoThreeFingerGripper", 7,
                  notes="its three-finger hand loses small objects (pick_and_lift 3/10, pick_up_cup 2/10)"),
        RobotSpec("xarm7", "XArm7", "XArm7Gripper", 7, notes=XARM7_NOTES),
        RobotSpec("spotarm", "SpotArm", "BDGripper", 6, home=SPOT_HOME, table_x=-0.16, tcp=SPOT_TCP, notes=SPOT_NOTES),
    )
}

# robosuite's single-arm robots that are not in ROBOTS: `djepa robots` rows, the notes saying why.
NOT_SUPPORTED: dict[str, dict] = {
    "spotwitharm": {
        "name": "spotwitharm", "dof": 6, "gripper": "BDGripper", "model": "SpotWithArm", "source": "robosuite",
        "notes": "SpotWithArm / SpotWithArmFloating: the Spot arm on Spot's legged (or floating) body, which "
                 "would have to stand and balance beside the table; the scenes are fixed-base table scenes, "
                 "so the same arm and gripper are offered on a fixed mount as `spotarm`",
    },
}

_USER: dict[str, RobotSpec] = {}
_LOADED: set[str] = set()  # spec files (from DJEPA_ROBOTS) and entry points already registered


def load_robot_spec(spec) -> RobotSpec:
    """The `RobotSpec` of a user arm spec (a YAML file's path or a dict; see `pipelines.arms`).
    Not registered; a `ValueError` names any problem with the spec or its MJCF."""
    arm = spec if isinstance(spec, UserArm) else load_user_arm(spec)
    return RobotSpec(arm.name, f"UserArm_{arm.name}", arm.gripper, arm.dof, source=arm.source, arm=arm)


def register_robot(spec, export: bool = True) -> RobotSpec:
    """Register a user arm (spec path, dict or `RobotSpec`) so that `get_robot` finds it. A spec
    file is also added to `DJEPA_ROBOTS` (`export`), so that worker processes find it too."""
    robot = spec if isinstance(spec, RobotSpec) else load_robot_spec(spec)
    if robot.name in ROBOTS:
        raise ValueError(f"robot spec {robot.source}: name {robot.name!r} is a built-in arm's; choose another")
    _USER[robot.name] = robot
    if export and robot.arm is not None and robot.arm.source != "<dict>":
        path = os.path.abspath(robot.arm.source)
        paths = [p for p in os.environ.get(ENV_VAR, "").split(os.pathsep) if p]
        if path not in paths:
            os.environ[ENV_VAR] = os.pathsep.join(paths + [path])
        _LOADED.add(path)
    return robot


def all_robots() -> dict[str, RobotSpec]:
    """Every arm `get_robot` knows: the built-in ones, then the registered user arms."""
    _load_user_robots()
    return {**ROBOTS, **_USER}


def get_robot(name: str) -> RobotSpec:
    """Look up a robot by name; a `ValueError` lists the valid names otherwise."""
    key = name.lower()
    if key in ROBOTS:
        return ROBOTS[key]
    robots = all_robots()
    if key in robots:
        return robots[key]
    why = f" ({NOT_SUPPORTED[key]['notes']})" if key in NOT_SUPPORTED else ""
    raise ValueError(f"unknown robot {name!r}{why}; valid robots: {', '.join(robots)}") from None


def _load_user_robots() -> None:
    """Register the spec files named in DJEPA_ROBOTS and the `demojepa.robots` entry points not yet seen."""
    for path in os.environ.get(ENV_VAR, "").split(os.pathsep):
        if path and os.path.abspath(path) not in _LOADED:
            register_robot(path, export=False)
            _LOADED.add(os.path.abspath(path))
    if ENTRY_POINT_GROUP in _LOADED:  # the installed plugins are read once a process
        return
    _LOADED.add(ENTRY_POINT_GROUP)
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            found = ep.load()
            found = found() if callable(found) and not isinstance(found, RobotSpec) else found
        except Exception as e:  # a broken third-party plugin: one clear line
            raise ValueError(f"entry point {ep.name!r} ({ENTRY_POINT_GROUP}): {type(e).__name__}: {e}") from None
        for spec in found if isinstance(found, (list, tuple)) else [found]:
            register_robot(spec, export=False)


def _move_site(worldbody: ET.Element, site: str, body: str, pos, quat) -> None:
    """Move the site named `site` into `body` at `pos` / `quat` (wxyz) in that body's frame."""
    element, parent = _find_with_parent(worldbody, "site", site)
    target, _ = _find_with_parent(worldbody, "body", body)
    parent.remove(element)
    for key in ("pos", "quat", "euler", "axisangle", "xyaxes", "zaxis"):
        element.attrib.pop(key, None)
    element.set("pos", " ".join(f"{v:g}" for v in pos))
    element.set("quat", " ".join(f"{v:g}" for v in quat))
    target.append(element)


def _move_site_to(worldbody: ET.Element, site: str, reference: str) -> None:
    """Move the site named `site` onto the site `reference` (same body, position and orientation)."""
    element, parent = _find_with_parent(worldbody, "site", site)
    ref, ref_body = _find_with_parent(worldbody, "site", reference)
    parent.remove(element)
    for key in ("pos", "quat", "euler", "axisangle", "xyaxes", "zaxis"):
        element.attrib.pop(key, None)
        if ref.get(key) is not None:
            element.set(key, ref.get(key))
    ref_body.append(element)


def _find_with_parent(root: ET.Element, tag: str, name: str) -> tuple[ET.Element, ET.Element]:
    for parent in root.iter():
        for child in parent:
            if child.tag == tag and child.get("name") == name:
                return child, parent
    raise ValueError(f"no {tag} named {name!r} in the robot model")


def _robosuite_models(model_name: str):
    """robosuite's robot model class `model_name` (None if robosuite has none of that name: a user
    arm's), gripper factory and base factory, imported lazily and quietly."""
    with quiet_robosuite():
        import robosuite.models.robots as robots
        from robosuite.models.bases import robot_base_factory
        from robosuite.models.grippers import gripper_factory
    return getattr(robots, model_name, None), gripper_factory, robot_base_factory
