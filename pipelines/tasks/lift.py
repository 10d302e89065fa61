"""robosuite's Lift: pick the cube up off the table.

Mirrors `robosuite/environments/manipulation/lift.py` of robosuite 1.5.2:

- object (`Lift._load_model`, l. 311): `BoxObject(name="cube", size_min=[0.020]*3,
  size_max=[0.022]*3, rgba=[1, 0, 0, 1], material=redwood)` with the `WoodRed` texture. We build
  the same robosuite object; its size, which robosuite draws per model load, is fixed by the
  variation (half-sizes inside [0.020, 0.022] m), as is its wood texture.
- placement (l. 325-336): `UniformRandomSampler(x_range=[-0.03, 0.03], y_range=[-0.03, 0.03],
  rotation=None, reference_pos=table_offset, z_offset=0.01)`, `table_offset = (0, 0, 0.8)` (l. 183):
  x, y uniform within 3 cm of the table centre, yaw uniform in [0, 2 pi), the cube's bottom 1 cm
  above the table top (it drops onto the table while settling, as in robosuite).
- success (`Lift._check_success`, l. 433-444): `cube_height > table_height + 0.04`, i.e. the cube
  body's z above the table top (0.8 = our TABLE_TOP_Z) plus 4 cm.

The table differs (ours is 0.9 x 1.2 m, robosuite's 0.8 x 0.8 m), so the robot base is 5 cm further
back (x = -0.61 instead of -0.56); object ranges are kept relative to the table centre, as robosuite
defines them.

This module also holds helpers shared by this package's task modules: robosuite objects as MJCF
snippets, robosuite's exact contact and grasp checks (`_check_grasp`), MJCF geom builders, planar
placement within every arm's reach, the gripper's fingertip offset, and a top-down pick.
"""

from __future__ import annotations

import logging
import warnings
import xml.etree.ElementTree as ET

import numpy as np

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, grasp_pose, symmetric_yaw

# ---------------------------------------------------------------------------- robosuite helpers


def rs_import():
    """Import robosuite's object models quietly (its import logs warnings)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
        from robosuite.models import objects
        from robosuite.utils import mjcf_utils
    return objects, mjcf_utils


def wood(texture: str, name: str):
    """robosuite's `CustomMaterial` for a textured cube, with the attributes of Lift / Stack."""
    _, mjcf_utils = rs_import()
    return mjcf_utils.CustomMaterial(
        texture=texture,
        tex_name=name,
        mat_name=f"{name}_mat",
        tex_attrib={"type": "cube"},
        mat_attrib={"texrepeat": "1 1", "specular": "0.4", "shininess": "0.1"},
    )


def rs_box(name: str, half_size, rgba, texture: str):
    """robosuite `BoxObject` of exact half-sizes `half_size` (m) with a robosuite wood texture."""
    objects, _ = rs_import()
    half_size = [float(s) for s in half_size]
    return objects.BoxObject(
        name=name, size_min=half_size, size_max=half_size, rgba=list(rgba), material=wood(texture, texture.lower()),
    )


def hide_collision_geoms(body: ET.Element) -> ET.Element:
    """Make robosuite's collision-only geoms (group 0, with a group-1 visual twin) transparent.

    Our renderer shows group 0 (task geoms are visible there); robosuite objects keep their
    collision geoms in group 0 because robosuite's compiler takes inertia from group 0 only, so they
    stay there, colliding and massive, but fully transparent."""
    for g in body.iter("geom"):
        if g.get("group", "0") == "0":
            g.set("rgba", "0 0 0 0")
            g.attrib.pop("material", None)
    return body


def rs_snippet(*objs) -> str:
    """A `<mujoco>` snippet holding robosuite objects' assets and bodies (absolute asset paths)."""
    root = ET.Element("mujoco")
    asset = ET.SubElement(root, "asset")
    world = ET.SubElement(root, "worldbody")
    for obj in objs:
        for child in obj.asset:
            asset.append(child)
        world.append(hide_collision_geoms(obj.get_obj()))
    return ET.tostring(root, encoding="unicode")


def fmt(v) -> str:
    return " ".join(f"{float(x):g}" for x in np.atleast_1d(v))


def twin_geom(name: str, kind: str, size, pos=(0, 0, 0), *, material: str, phys: str = "",
              quat=None, extra: str = "") -> str:
    """A colliding, massive geom (group 0, transparent) and its visible twin (group 1, no contacts).

    Works with either rendering convention (group 0 hidden, or shown): the collision geom is fully
    transparent, the visual twin carries the material and has no mass (robosuite's compiler takes
    inertia from group 0 only)."""
    q = f' quat="{fmt(quat)}"' if quat is not None else ""
    common = f'type="{kind}" size="{fmt(size)}" pos="{fmt(pos)}"{q} {extra}'
    return (f'<geom name="{name}" {common} group="0" rgba="0 0 0 0" {phys}/>'
            f'<geom name="{name}_vis" {common} group="1" contype="0" conaffinity="0" material="{material}"/>')


def visual_geom(name: str, kind: str, size, pos=(0, 0, 0), *, material: str, quat=None) -> str:
    """A purely visual geom (group 1, no contacts, no mass)."""
    q = f' quat="{fmt(quat)}"' if quat is not None else ""
    return (f'<geom name="{name}" type="{kind}" size="{fmt(size)}" pos="{fmt(pos)}"{q} group="1" '
            f'contype="0" conaffinity="0" material="{material}"/>')


def _geom_ids(model, names) -> set[int]:
    import mujoco

    ids = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names}
    ids.discard(-1)
    return ids


def rs_contact(sim, geoms_1, geoms_2) -> bool:
    """robosuite's `sim_utils.check_contact(sim, geoms_1, geoms_2)`: any active contact between a geom
    named in `geoms_1` and one named in `geoms_2`."""
    key = ("rs_geoms", tuple(geoms_1), tuple(geoms_2))
    cache = sim.scene.info.setdefault("rs_cache", {})
    if key not in cache:
        cache[key] = (_geom_ids(sim.model, geoms_1), _geom_ids(sim.model, geoms_2))
    a, b = cache[key]
    d = sim.data
    g1, g2 = d.contact.geom1[: d.ncon], d.contact.geom2[: d.ncon]
    for x, y in zip(g1, g2):
        if (x in a and y in b) or (x in b and y in a):
            return True
    return False


def fingerpad_geoms(sim) -> list[list[str]]:
    """The gripper's robosuite `important_geoms["left_fingerpad"]` and `["right_fingerpad"]` groups."""
    cached = sim.scene.info.get("rs_fingerpads")
    if cached is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
            from robosuite.models.grippers import gripper_factory
        g = gripper_factory(sim.scene.robot.gripper, idn="0_right")
        cached = [list(g.important_geoms["left_fingerpad"]), list(g.important_geoms["right_fingerpad"])]
        sim.scene.info["rs_fingerpads"] = cached
    return cached


def rs_check_grasp(sim, object_geoms) -> bool:
    """robosuite's `ManipulationEnv._check_grasp(gripper, object_geoms)`: at least one geom of both the
    left and the right finger-pad groups touches one of `object_geoms` (names)."""
    return all(rs_contact(sim, group, object_geoms) for group in fingerpad_geoms(sim))


def rs_contact_geoms(sim, body: str) -> list[str]:
    """Names of the colliding geoms of `body`'s subtree (robosuite's `contact_geoms` of an object)."""
    import mujoco

    key = ("contact_geoms", body)
    cache = sim.scene.info.setdefault("rs_cache", {})
    if key not in cache:
        m = sim.model
        cache[key] = [
            mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
            for g in sim.body_geoms(body)
            if (m.geom_contype[g] or m.geom_conaffinity[g]) and mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
        ]
    return cache[key]


ROBOT_BASE_XY = np.array([-0.61, 0.0])  # where every arm's base sits (scene.py)
REACH = 0.68  # m, horizontal TCP distance from the base that every arm reaches top-down at table height


def sample_reachable(rng: np.random.Generator, x_range, y_range, reach: float = REACH) -> np.ndarray:
    """Uniform (x, y) in the box, re-drawn until within `reach` m of the robot base (horizontal)."""
    for _ in range(10000):
        p = np.array([rng.uniform(*x_range), rng.uniform(*y_range)])
        if np.linalg.norm(p - ROBOT_BASE_XY) <= reach:
            return p
    raise RuntimeError("no reachable placement in the given ranges")


def yaw_quat(yaw: float) -> np.ndarray:
    """robosuite's `UniformRandomSampler._sample_quat` for rotation_axis="z": wxyz."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def quat_yaw(q) -> float:
    """Yaw (rad) of a wxyz quaternion about world z."""
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def tip_offset(sim, closed: bool = True) -> float:
    """How far (m) the gripper's colliding geoms reach beyond the TCP along its approach axis (the
    fingertips), with the gripper closed (or open).

    Measured on a scratch copy of the scene with the arm at home and the gripper driven closed (or
    open) for 1 s, so that linkage grippers' passive joints are where the actuator puts them."""
    import mujoco

    key = f"tip_offset_{'closed' if closed else 'open'}"
    if key in sim.scene.info:
        return sim.scene.info[key]
    m, s = sim.model, sim.scene
    d = mujoco.MjData(m)
    d.qpos[s.arm_qpos] = s.home_qpos
    d.ctrl[s.arm_act] = s.home_qpos
    d.ctrl[s.grip_act] = s.grip_ctrl_closed if closed else s.grip_ctrl_open
    mujoco.mj_step(m, d, nstep=int(1.0 / m.opt.timestep))
    mujoco.mj_kinematics(m, d)
    tcp, axis = d.site_xpos[s.tcp_site], d.site_xmat[s.tcp_site].reshape(3, 3)[:, 2]
    reach = 0.0
    for g in s.gripper_geoms:
        if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
            continue
        reach = max(reach, _support(m, d, g, axis) - float(tcp @ axis))
    s.info[key] = reach
    return reach


def _support(m, d, g: int, a: np.ndarray) -> float:
    """max over the points x of geom `g` of x . a (exact for meshes and MuJoCo's primitives)."""
    import itertools

    import mujoco

    R, p, size = d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g], m.geom_size[g]
    al = R.T @ a  # direction in the geom frame
    t = m.geom_type[g]
    if t == mujoco.mjtGeom.mjGEOM_MESH:
        mid = m.geom_dataid[g]
        verts = m.mesh_vert[m.mesh_vertadr[mid]: m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        return float(p @ a + (verts @ al).max())
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        return float(p @ a + size[0])
    if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return float(p @ a + abs(al[2]) * size[1] + size[0])
    if t == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return float(p @ a + abs(al[2]) * size[1] + size[0] * np.hypot(al[0], al[1]))
    if t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        return float(p @ a + np.linalg.norm(size * al))
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        return float(p @ a + np.abs(size * al).sum())
    c, h = m.geom_aabb[g][:3], m.geom_aabb[g][3:]  # anything else: its bounding box
    return float(max((p + R @ (c + np.array(sg) * h)) @ a for sg in itertools.product((-1, 1), repeat=3)))


def clear_yaw(sim, pos, candidates, avoid=(), reach: float = 0.05) -> float:
    """Of the gripper yaws `candidates` (rad), the one whose open fingers (tips `reach` m from the TCP
    along the closing axis) stay furthest from the bodies `avoid` (their centres, horizontally)."""
    candidates = list(candidates)
    if not avoid:
        return float(candidates[0])
    others = [sim.body_pos(b)[:2] - np.asarray(pos)[:2] for b in avoid]

    def clearance(yaw: float) -> float:
        c = np.array([-np.sin(yaw), np.cos(yaw)])  # closing axis: world y at yaw 0
        return min(min(np.linalg.norm(v - reach * c), np.linalg.norm(v + reach * c)) for v in others)

    return float(max(candidates, key=clearance))


def pick_steps(sim, body: str, grasp_z_offset: float = 0.0, yaw_period: float = np.pi / 2,
               lift_to: float = 0.12, approach: float = 0.10, avoid: tuple[str, ...] = ()) -> list:
    """Top-down pick of free body `body`: pre-grasp above it, descend, close, lift to `lift_to` m
    above the table. Of the object's symmetric grasp yaws, the one keeping the open fingers away
    from the bodies `avoid` is used."""
    pos = sim.body_pos(body)
    yaw0 = quat_yaw(sim.body_quat(body))
    candidates = [symmetric_yaw(yaw0 + k * yaw_period, np.pi) for k in range(int(round(np.pi / yaw_period)))]
    yaw = clear_yaw(sim, pos, candidates, avoid)
    grasp = grasp_pose(sim, pos + np.array([0.0, 0.0, grasp_z_offset]), yaw)
    return [
        Grip(0.0, 0.3, label="open"),
        MoveFree(grasp.offset(dz=approach), label="pre-grasp"),
        MoveLinear(grasp, speed=0.06, label="descend", contact_ok=(body,)),
        Grip(1.0, 0.8, expect=body, label="close"),
        MoveLinear(Pose(np.r_[grasp.pos[:2], TABLE_TOP_Z + lift_to], grasp.quat), speed=0.08, label="lift",
                   contact_ok=(body,)),
    ]


# ---------------------------------------------------------------------------- the task

# Variations: cube half-sizes within robosuite's [0.020, 0.022] m and robosuite wood textures.
LIFT_VARIATIONS = [
    {"half_size": (0.021, 0.021, 0.021), "texture": "WoodRed", "rgba": (1, 0, 0, 1)},  # robosuite's look
    {"half_size": (0.020, 0.020, 0.020), "texture": "WoodGreen", "rgba": (0, 1, 0, 1)},
    {"half_size": (0.022, 0.022, 0.022), "texture": "WoodBlue", "rgba": (0, 0, 1, 1)},
    {"half_size": (0.022, 0.020, 0.021), "texture": "WoodLight", "rgba": (1, 1, 0, 1)},
    {"half_size": (0.020, 0.022, 0.020), "texture": "WoodDark", "rgba": (1, 0, 1, 1)},
]


@register
class Lift(Task):
    """robosuite Lift (see the module docstring for the mirrored source)."""

    name = "lift"
    origin = "robosuite"
    description = "lift the cube: success when the cube's centre is more than 4 cm above the table top"
    variations = LIFT_VARIATIONS
    objects = ("cube_main",)

    X_RANGE = (-0.03, 0.03)  # robosuite Lift: UniformRandomSampler x_range
    Y_RANGE = (-0.03, 0.03)  # y_range
    Z_OFFSET = 0.01  # z_offset
    SUCCESS_MARGIN = 0.04  # Lift._check_success: table_height + 0.04

    def _cube(self, variation: int):
        p = self.params(variation)
        return rs_box("cube", p["half_size"], p["rgba"], p["texture"])

    def mjcf(self, variation: int) -> str:
        return rs_snippet(self._cube(variation))

    def reset(self, sim, rng: np.random.Generator) -> None:
        half_z = self.params(sim.scene.variation)["half_size"][2]
        # UniformRandomSampler.sample: x, y, then the quaternion (rotation=None: yaw in [0, 2 pi)).
        x = rng.uniform(*self.X_RANGE)
        y = rng.uniform(*self.Y_RANGE)
        yaw = rng.uniform(0.0, 2 * np.pi)
        z = TABLE_TOP_Z + self.Z_OFFSET + half_z  # object_z = z_offset + ref_z - bottom_offset
        sim.set_free_body("cube_joint0", (x, y, z), yaw_quat(yaw))

    def success(self, sim) -> bool:
        # Lift._check_success: cube_height > table_height + 0.04
        return bool(sim.body_pos("cube_main")[2] > TABLE_TOP_Z + self.SUCCESS_MARGIN)

    def plan(self, sim) -> list:
        return pick_steps(sim, "cube_main", lift_to=0.15) + [Pause(0.5, label="hold")]
