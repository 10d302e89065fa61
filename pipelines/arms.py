"""An arm a user brings: their own MJCF file plus a short spec, built as a robosuite `ManipulatorModel`.

The spec is a YAML file (or the same keys as a dict):

    name: myarm                 # registry name (lower case; must not be a built-in arm's)
    mjcf: myarm.xml             # the arm's MJCF, relative to the spec file
    joints: [j1, j2, ...]       # arm joints in order (default: every hinge/slide joint of the file)
    home: [0.0, 0.3, ...]       # home joint angles, rad, one per joint
    gripper: PandaGripper       # a robosuite gripper model name
    gripper_mount: right_hand   # the body the gripper mounts on (default robosuite's `right_hand`)
    mount: RethinkMount         # a robosuite base (default RethinkMount)
    tool_site: tool             # optional: a site of the arm MJCF to use as the tool-centre point
                                # (default: the gripper's own grip site)
    torque: 60                  # optional: torque limit(s), N m, a number or one per joint

The MJCF is read the way robosuite reads its own arms: angles in radians, one root body in
`<worldbody>` (it becomes `robot0_base`), collision geoms in group 0 and visuals in group 1 (an arm
with no group-1 geom gets a visual copy of each of its geoms). Its arm actuators, of any kind or
none, become torque motors (limits from `torque`, else each actuator's `forcerange`, a motor's
`ctrlrange`, else `DEFAULT_TORQUE`): the scene turns those into its joint position servos, as for
robosuite's arms. Any problem with the spec or the file is a `ValueError` naming it.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import io
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DEFAULT_TORQUE = 50.0  # N m, arm joint torque limit when neither the spec nor the MJCF gives one
KEYS = {"name", "mjcf", "joints", "home", "gripper", "gripper_mount", "mount", "tool_site", "torque"}


@dataclass(frozen=True)
class UserArm:
    """A validated user arm spec (see the module docstring); `source` is the spec file (or `<dict>`)."""

    name: str
    mjcf: str
    joints: tuple[str, ...]
    home: tuple[float, ...]
    gripper: str
    gripper_mount: str = "right_hand"
    mount: str = "RethinkMount"
    tool_site: str | None = None
    torque: tuple[float, ...] | None = None
    source: str = "<dict>"

    @property
    def dof(self) -> int:
        return len(self.joints)

    def model_class(self) -> type:
        """The robosuite `ManipulatorModel` subclass of this arm (one per spec, cached)."""
        return _model_class(self)


def load_user_arm(spec: str | Path | dict) -> UserArm:
    """Read and check a spec (a YAML file's path or a dict); a `ValueError` names any problem."""
    if isinstance(spec, dict):
        raw, where, base = dict(spec), "<dict>", Path.cwd()
    else:
        path = Path(spec).expanduser()
        where = str(path)
        if not path.is_file():
            raise ValueError(f"robot spec {where}: no such file")
        import yaml

        try:
            raw = yaml.safe_load(path.read_text())
        except yaml.YAMLError as e:
            raise ValueError(f"robot spec {where}: not valid YAML ({str(e).splitlines()[0]})") from None
        if not isinstance(raw, dict):
            raise ValueError(f"robot spec {where}: expected a mapping of keys (name, mjcf, home, gripper, ...)")
        base = path.resolve().parent

    def bad(msg: str) -> ValueError:
        return ValueError(f"robot spec {where}: {msg}")

    unknown = set(raw) - KEYS
    if unknown:
        raise bad(f"unknown key(s) {', '.join(sorted(unknown))}; valid keys: {', '.join(sorted(KEYS))}")
    for key in ("name", "mjcf", "home", "gripper"):
        if raw.get(key) in (None, ""):
            raise bad(f"missing {key!r}")
    name = str(raw["name"]).lower()
    mjcf = Path(str(raw["mjcf"])).expanduser()
    mjcf = mjcf if mjcf.is_absolute() else base / mjcf
    if not mjcf.is_file():
        raise bad(f"mjcf {str(raw['mjcf'])!r}: no such file ({mjcf})")
    info = _read_mjcf(mjcf, bad)
    joints = tuple(str(j) for j in raw.get("joints") or info["joints"])
    missing = [j for j in joints if j not in info["joints"]]
    if missing:
        raise bad(f"joint(s) {', '.join(missing)} not in {mjcf.name} (its joints: {', '.join(info['joints'])})")
    extra = [j for j in info["joints"] if j not in joints]
    if extra:
        raise bad(f"{mjcf.name} has joints the spec does not list ({', '.join(extra)}): an arm MJCF holds the arm only")
    home = _floats(raw["home"], "home", bad)
    if len(home) != len(joints):
        raise bad(f"'home' has {len(home)} angles for {len(joints)} joints")
    torque = None if raw.get("torque") is None else _floats(raw["torque"], "torque", bad)
    if torque is not None and len(torque) not in (1, len(joints)):
        raise bad(f"'torque' needs one value or {len(joints)}, got {len(torque)}")
    mount_body = str(raw.get("gripper_mount") or "right_hand")
    if mount_body not in info["bodies"]:
        raise bad(f"gripper_mount body {mount_body!r} not in {mjcf.name}")
    tool = raw.get("tool_site")
    if tool is not None and str(tool) not in info["sites"]:
        raise bad(f"tool_site {tool!r} not in {mjcf.name} (its sites: {', '.join(info['sites']) or 'none'})")
    gripper, mount = str(raw["gripper"]), str(raw.get("mount") or "RethinkMount")
    _check_robosuite_names(gripper, mount, bad)
    return UserArm(name=name, mjcf=str(mjcf), joints=joints, home=home, gripper=gripper, gripper_mount=mount_body,
                   mount=mount, tool_site=None if tool is None else str(tool),
                   torque=None if torque is None else tuple(torque), source=where)


def _floats(value, key: str, bad) -> tuple[float, ...]:
    values = value if isinstance(value, (list, tuple)) else [value]
    try:
        return tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise bad(f"{key!r} must be numbers, got {value!r}") from None


def _read_mjcf(path: Path, bad) -> dict:
    """Names of the file's arm joints, bodies and sites; the file must compile in MuJoCo."""
    import mujoco

    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise bad(f"mjcf {path.name}: not valid XML ({e})") from None
    compiler = root.find("compiler")
    if compiler is not None and compiler.get("angle", "radian") != "radian":
        raise bad(f"mjcf {path.name}: angles must be in radians (compiler angle=\"radian\"), as robosuite reads them")
    world = root.find("worldbody")
    if world is None or len(world.findall("body")) != 1:
        raise bad(f"mjcf {path.name}: <worldbody> must hold exactly one root body (the arm's base)")
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as e:
        raise bad(f"mjcf {path.name}: MuJoCo cannot compile it ({str(e).splitlines()[0]})") from None
    name = lambda obj, i: mujoco.mj_id2name(model, obj, i) or ""  # noqa: E731
    kinds = (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
    if any(model.jnt_type[j] not in kinds for j in range(model.njnt)):
        raise bad(f"mjcf {path.name}: only hinge and slide joints (a fixed base, no free joint)")
    return {"joints": [name(mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)],
            "bodies": {name(mujoco.mjtObj.mjOBJ_BODY, b) for b in range(model.nbody)},
            "sites": [name(mujoco.mjtObj.mjOBJ_SITE, s) for s in range(model.nsite) if name(mujoco.mjtObj.mjOBJ_SITE, s)]}


def _check_robosuite_names(gripper: str, mount: str, bad) -> None:
    with quiet_robosuite():
        from robosuite.models.bases import BASE_MAPPING, MountModel
        from robosuite.models.grippers import GRIPPER_MAPPING
    if gripper not in GRIPPER_MAPPING:
        raise bad(f"unknown gripper {gripper!r}; robosuite's grippers: {', '.join(g for g in GRIPPER_MAPPING if g)}")
    mounts = [m for m, cls in BASE_MAPPING.items() if issubclass(cls, MountModel)]
    if mount not in mounts:
        raise bad(f"mount {mount!r} is not one of robosuite's fixed mounts: {', '.join(mounts)}")


@contextlib.contextmanager
def quiet_robosuite():
    """Import robosuite inside this block. Its import logs warnings about optional parts we do not
    use (private macro file, robosuite_models, whole-body IK); its console handler binds `sys.stderr`
    at import, so importing it with stderr captured silences those messages for the process."""
    with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        yield


@functools.lru_cache(maxsize=None)
def _model_class(arm: UserArm) -> type:
    from robosuite.models.robots.manipulators.manipulator_model import ManipulatorModel

    class UserArmModel(ManipulatorModel):
        arms = ["right"]

        def __init__(self, idn=0):
            super().__init__(arm.mjcf, idn=idn)
            _adapt(self, arm)

        @property
        def _eef_name(self):
            return {"right": arm.gripper_mount}

        default_base = property(lambda self: arm.mount)
        default_gripper = property(lambda self: {"right": arm.gripper})
        default_controller_config = property(lambda self: {"right": "default_panda"})
        init_qpos = property(lambda self: np.array(arm.home, dtype=np.float64))
        base_xpos_offset = property(lambda self: {"bins": (-0.5, -0.1, 0), "empty": (-0.6, 0, 0),
                                                  "table": lambda length: (-0.16 - length / 2, 0, 0)})
        top_offset = property(lambda self: np.array((0, 0, 1.0)))
        _horizontal_radius = property(lambda self: 0.5)
        arm_type = property(lambda self: "single")

    # robosuite registers every model class by its name: one name per user arm
    UserArmModel.__name__ = UserArmModel.__qualname__ = f"UserArm_{arm.name}"
    return UserArmModel


def _adapt(model, arm: UserArm) -> None:
    """Make a freshly loaded user MJCF look like robosuite's arms (names already prefixed)."""
    prefix = model.naming_prefix
    root = model._elements["root_body"]
    root.set("name", f"{prefix}base")  # the scene and planner know the arm's base as robot0_base
    model._root_body = "base"
    model._joints = list(arm.joints)
    joints = {f"{prefix}{j}": i for i, j in enumerate(arm.joints)}
    limits = arm.torque if arm.torque is None or len(arm.torque) > 1 else arm.torque * arm.dof
    driven = set()
    for act in list(model.actuator):
        j = act.get("joint")
        if j not in joints:
            continue
        model.actuator.remove(act)
        if j in driven:
            continue
        driven.add(j)
        torque = limits[joints[j]] if limits else _torque_of(act)
        model.actuator.append(_motor(act.get("name") or f"{j}_motor", j, torque))
    for j in joints:
        if j not in driven:
            model.actuator.append(_motor(f"{j}_motor", j, limits[joints[j]] if limits else DEFAULT_TORQUE))
    model._actuators = [a.get("name")[len(prefix):] for a in model.actuator]
    geoms = list(model.worldbody.iter("geom"))
    if not any(g.get("group") == "1" for g in geoms):
        for body in model.worldbody.iter("body"):
            for g in [g for g in body if g.tag == "geom" and g.get("group", "0") == "0"]:
                vis = copy.deepcopy(g)
                vis.attrib.pop("name", None)
                vis.set("group", "1")
                vis.set("contype", "0")
                vis.set("conaffinity", "0")
                body.append(vis)


def _torque_of(act: ET.Element) -> float:
    for key in ("forcerange", "actuatorfrcrange") + (("ctrlrange",) if act.tag == "motor" else ()):
        if act.get(key):
            lo, hi = (float(v) for v in act.get(key).split())
            gear = float((act.get("gear") or "1").split()[0]) if key == "ctrlrange" else 1.0
            return max(abs(lo), abs(hi)) * abs(gear)
    return DEFAULT_TORQUE


def _motor(name: str, joint: str, torque: float) -> ET.Element:
    return ET.Element("motor", name=name, joint=joint, ctrllimited="true", ctrlrange=f"{-torque:g} {torque:g}")
