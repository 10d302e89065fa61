"""Helpers shared by the task modules of this package (it registers no task).

Sections:

1. MJCF builders: number formatting, colliding geoms with a visible twin, purely visual geoms.
2. Pose helpers: yaw about world z <-> wxyz quaternion.
3. Hand geometry: the gripper's surface points, how far it reaches ahead of / beyond the TCP, the
   best yaw for pushing.
4. Reachability / placement: planar placements within every arm's reach, gripper yaws that keep the
   open fingers clear of other bodies.
5. robosuite mirrors: quiet robosuite imports, its object models as MJCF snippets, its exact
   contact and grasp checks.
6. Shared plan fragments: a top-down pick.

Conventions: lengths in m, angles in rad, quaternions wxyz, positions and directions in the world
frame unless a docstring says otherwise. `sim` is a `pipelines.sim.Sim`; its `scene.info` dict
caches per-scene measurements.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator, Sequence
from typing import TYPE_CHECKING

import numpy as np

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pose, Step
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks.base import down_quat, grasp_pose, symmetric_yaw

if TYPE_CHECKING:
    import mujoco

    from pipelines.sim import Sim

__all__ = [
    # MJCF builders
    "fmt", "twin_geom", "visual_geom",
    # pose helpers
    "yaw_quat", "quat_yaw",
    # hand geometry
    "hand_points", "hand_extent", "tip_depth", "tip_offset", "best_push_yaw",
    # reachability / placement
    "ROBOT_BASE_XY", "REACH", "sample_reachable", "sample_apart", "clear_yaw",
    # robosuite mirrors
    "rs_import", "wood", "rs_box", "hide_collision_geoms", "rs_snippet", "rs_contact", "fingerpad_geoms",
    "rs_check_grasp", "rs_contact_geoms",
    # plan fragments
    "pick_steps",
]


# ============================================================================ 1. MJCF builders


def fmt(v) -> str:
    """A number or a sequence of numbers as MJCF attribute text: space-separated, `%g` format."""
    return " ".join(f"{float(x):g}" for x in np.atleast_1d(v))


def twin_geom(name: str, kind: str, size: Sequence[float], pos: Sequence[float] = (0, 0, 0), *, material: str,
              phys: str = "", quat: Sequence[float] | None = None, extra: str = "") -> str:
    """A colliding, massive geom (group 0, transparent) and its visible twin `<name>_vis` (group 1, no
    contacts, no mass).

    `kind` is the MJCF geom type, `size` its MJCF size (m), `pos` (m) and `quat` (wxyz) its pose in
    the parent body's frame. `phys` goes on the colliding geom only (mass, friction, ...), `extra` on
    both (e.g. an `euler`). Works with either rendering convention (group 0 hidden, or shown): the
    collision geom is fully transparent and the visual twin carries the material (robosuite's
    compiler takes inertia from group 0 only)."""
    q = f' quat="{fmt(quat)}"' if quat is not None else ""
    common = f'type="{kind}" size="{fmt(size)}" pos="{fmt(pos)}"{q} {extra}'
    return (f'<geom name="{name}" {common} group="0" rgba="0 0 0 0" {phys}/>'
            f'<geom name="{name}_vis" {common} group="1" contype="0" conaffinity="0" material="{material}"/>')


def visual_geom(name: str, kind: str, size: Sequence[float], pos: Sequence[float] = (0, 0, 0), *, material: str,
                quat: Sequence[float] | None = None) -> str:
    """A purely visual geom (group 1, no contacts, no mass); `size`, `pos` (m) and `quat` (wxyz) in the
    parent body's frame."""
    q = f' quat="{fmt(quat)}"' if quat is not None else ""
    return (f'<geom name="{name}" type="{kind}" size="{fmt(size)}" pos="{fmt(pos)}"{q} group="1" '
            f'contype="0" conaffinity="0" material="{material}"/>')


# ============================================================================ 2. pose helpers (yaw <-> quaternion)


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion (wxyz) of a rotation by `yaw` rad about world z.

    Also robosuite's `UniformRandomSampler._sample_quat` for `rotation_axis="z"`."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def quat_yaw(q: Sequence[float]) -> float:
    """Yaw (rad, in [-pi, pi]) about world z of a wxyz quaternion."""
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


# ============================================================================ 3. hand geometry


def _settled_home(sim: Sim, closed: bool) -> mujoco.MjData:
    """A scratch `MjData` of the scene with the arm at home and the gripper driven fully closed (or
    open) for 1 s, so that linkage grippers' passive joints are where the actuator puts them."""
    import mujoco

    scene, m = sim.scene, sim.model
    d = mujoco.MjData(m)
    d.qpos[scene.arm_qpos] = scene.home_qpos
    d.ctrl[scene.arm_act] = scene.home_qpos
    d.ctrl[scene.grip_act] = scene.grip_ctrl_closed if closed else scene.grip_ctrl_open
    mujoco.mj_step(m, d, nstep=int(1.0 / m.opt.timestep))
    return d


def hand_points(sim: Sim, closed: bool = True) -> np.ndarray:
    """Surface points (N, 3) in m, in the TCP frame, of the colliding geoms that move rigidly with the
    TCP (the last arm link and the gripper, fingers fully closed or fully open): mesh vertices for
    meshes, bounding-box corners otherwise. Measured once per scene, in free air at home."""
    import mujoco

    key = "hand_points_closed" if closed else "hand_points_open"
    cached = sim.scene.info.get(key)
    if cached is not None:
        return cached
    scene, m = sim.scene, sim.model
    d = _settled_home(sim, closed)
    root = int(m.jnt_bodyid[scene.arm_joints[-1]])
    bodies = set()
    for b in range(m.nbody):
        p = b
        while p > 0 and p != root:
            p = m.body_parentid[p]
        if p == root:
            bodies.add(b)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    p, R = d.site_xpos[scene.tcp_site], d.site_xmat[scene.tcp_site].reshape(3, 3)
    pts = []
    for g in range(m.ngeom):
        if m.geom_bodyid[g] not in bodies or (m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0):
            continue
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            mesh = m.geom_dataid[g]
            local = m.mesh_vert[m.mesh_vertadr[mesh]: m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
        else:
            aabb = m.geom_aabb[g]
            local = aabb[:3] + signs * aabb[3:]
        pts.append((d.geom_xpos[g] + local @ d.geom_xmat[g].reshape(3, 3).T - p) @ R)
    out = np.concatenate(pts)
    scene.info[key] = out
    return out


def hand_extent(sim: Sim, quat: Sequence[float], direction: Sequence[float], z_max: float = np.inf,
                closed: bool = True) -> float:
    """How far (m, >= 0) the hand reaches ahead of the TCP along the world direction `direction`
    ((x, y) or (x, y, z), any length) when the TCP has world orientation `quat` (wxyz), counting only
    the `hand_points` at most `z_max` m above the TCP (the height band of the object being pushed)."""
    from scipy.spatial.transform import Rotation

    w, x, y, z = quat
    R = Rotation.from_quat([x, y, z, w]).as_matrix()
    world = hand_points(sim, closed) @ R.T
    direction = np.asarray(direction, dtype=float)
    direction = np.r_[direction, 0.0][:3] / np.linalg.norm(direction)
    ahead = world[world[:, 2] <= z_max] @ direction
    return float(max(ahead.max(initial=0.0), 0.0))


def tip_depth(sim: Sim, closed: bool = True) -> float:
    """How far (m) the hand reaches beyond the TCP along its approach axis (TCP z), from `hand_points`.

    Counts every colliding geom rigid with the TCP (last arm link included) and uses bounding-box
    corners for primitive geoms, so it can be slightly larger than `tip_offset` (by up to ~0.04 mm
    on the stock grippers). Kept separate from `tip_offset`: merging the two would move
    the plans of the tasks that use it (push_button, slide_block_to_target)."""
    return float(hand_points(sim, closed)[:, 2].max())


def _support(m: mujoco.MjModel, d: mujoco.MjData, g: int, a: np.ndarray) -> float:
    """Support function of geom `g`: the max over its points x (world frame, m) of x . a, for a world
    direction `a` (exact for meshes and MuJoCo's primitives, the bounding box for anything else)."""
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


def tip_offset(sim: Sim, closed: bool = True) -> float:
    """How far (m) the gripper's colliding geoms reach beyond the TCP along its approach axis (TCP z):
    the fingertips, with the gripper closed (or open).

    Exact (each geom's support function) and over the gripper's geoms only (`scene.gripper_geoms`),
    unlike `tip_depth`, which bounds primitives by their boxes and counts the last arm link too.
    Measured once per scene, in free air at home."""
    import mujoco

    key = f"tip_offset_{'closed' if closed else 'open'}"
    if key in sim.scene.info:
        return sim.scene.info[key]
    m, s = sim.model, sim.scene
    d = _settled_home(sim, closed)
    mujoco.mj_kinematics(m, d)
    tcp, axis = d.site_xpos[s.tcp_site], d.site_xmat[s.tcp_site].reshape(3, 3)[:, 2]
    reach = 0.0
    for g in s.gripper_geoms:
        if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
            continue
        reach = max(reach, _support(m, d, g, axis) - float(tcp @ axis))
    s.info[key] = reach
    return reach


def best_push_yaw(sim: Sim, heading: float, z_max: float = np.inf) -> tuple[float, np.ndarray, float]:
    """Gripper yaw for pushing along world heading `heading` (rad) with the closed gripper pointing
    down and the TCP's y axis (the closed fingers' broad side; world +x at yaw 0) along the push: of
    the two such yaws, the one whose hand sticks out less ahead of the TCP (counting parts at most
    `z_max` m above it), then the one closer to the home wrist orientation.
    Returns `(yaw in rad, TCP quat wxyz, extent ahead in m)`."""
    best = None
    for yaw in (heading, heading + np.pi):
        yaw = float((yaw + np.pi) % (2 * np.pi) - np.pi)
        quat = down_quat(sim, yaw)
        ext = hand_extent(sim, quat, (np.cos(heading), np.sin(heading)), z_max)
        if best is None or ext < best[2] - 1e-3 or (abs(ext - best[2]) <= 1e-3 and abs(yaw) < abs(best[0])):
            best = (yaw, quat, ext)
    return best


# ============================================================================ 4. reachability / placement

ROBOT_BASE_XY = np.array([-0.61, 0.0])  # m, world (x, y) of every arm's base (scene.py)
REACH = 0.68  # m, horizontal TCP distance from the base that every arm reaches top-down at table height


def sample_reachable(rng: np.random.Generator, x_range: tuple[float, float], y_range: tuple[float, float],
                     reach: float = REACH) -> np.ndarray:
    """World (x, y) in m, uniform in the box `x_range` x `y_range`, re-drawn until within `reach` m of
    the robot base (horizontally)."""
    for _ in range(10000):
        p = np.array([rng.uniform(*x_range), rng.uniform(*y_range)])
        if np.linalg.norm(p - ROBOT_BASE_XY) <= reach:
            return p
    raise RuntimeError("no reachable placement in the given ranges")


def sample_apart(rng: np.random.Generator, x_range: tuple[float, float], y_range: tuple[float, float],
                 min_separation: float) -> tuple[np.ndarray, float, np.ndarray, float]:
    """Two planar placements at least `min_separation` m apart: world (x, y) in m uniform in the box
    `x_range` x `y_range`, yaw in rad uniform in [-pi, pi). Draws, in this order: the first position,
    its yaw, second positions until far enough, its yaw. Returns `(xy_a, yaw_a, xy_b, yaw_b)`."""
    a = np.array([rng.uniform(*x_range), rng.uniform(*y_range)])
    yaw_a = rng.uniform(-np.pi, np.pi)
    while True:
        b = np.array([rng.uniform(*x_range), rng.uniform(*y_range)])
        if np.linalg.norm(a - b) >= min_separation:
            break
    yaw_b = rng.uniform(-np.pi, np.pi)
    return a, yaw_a, b, yaw_b


def clear_yaw(sim: Sim, pos: Sequence[float], candidates: Iterable[float], avoid: Sequence[str] = (),
              reach: float = 0.05) -> float:
    """Of the gripper yaws `candidates` (rad), the one whose open fingers (tips `reach` m from the TCP
    at world `pos`, along the closing axis: world y at yaw 0) stay furthest from the bodies `avoid`
    (their centres, horizontally). The first candidate when there is nothing to avoid."""
    candidates = list(candidates)
    if not avoid:
        return float(candidates[0])
    others = [sim.body_pos(b)[:2] - np.asarray(pos)[:2] for b in avoid]

    def clearance(yaw: float) -> float:
        c = np.array([-np.sin(yaw), np.cos(yaw)])  # closing axis: world y at yaw 0
        return min(min(np.linalg.norm(v - reach * c), np.linalg.norm(v + reach * c)) for v in others)

    return float(max(candidates, key=clearance))


# ============================================================================ 5. robosuite mirrors


@contextlib.contextmanager
def _quiet_robosuite() -> Iterator[None]:
    """Silence the warnings and log lines that importing robosuite modules emits."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
        yield


def rs_import():
    """Import robosuite's object models quietly (its import logs warnings).
    Returns the modules `(robosuite.models.objects, robosuite.utils.mjcf_utils)`."""
    with _quiet_robosuite():
        from robosuite.models import objects
        from robosuite.utils import mjcf_utils
    return objects, mjcf_utils


def wood(texture: str, name: str):
    """robosuite's `CustomMaterial` for a textured cube, with the attributes of Lift / Stack: texture
    `texture` (a robosuite texture name, e.g. "WoodRed"), tex_name `name`, mat_name `<name>_mat`."""
    _, mjcf_utils = rs_import()
    return mjcf_utils.CustomMaterial(
        texture=texture,
        tex_name=name,
        mat_name=f"{name}_mat",
        tex_attrib={"type": "cube"},
        mat_attrib={"texrepeat": "1 1", "specular": "0.4", "shininess": "0.1"},
    )


def rs_box(name: str, half_size: Sequence[float], rgba: Sequence[float], texture: str):
    """robosuite `BoxObject` of exact half-sizes `half_size` (m, x y z in the box frame) with a
    robosuite wood texture."""
    objects, _ = rs_import()
    half_size = [float(s) for s in half_size]
    return objects.BoxObject(
        name=name, size_min=half_size, size_max=half_size, rgba=list(rgba), material=wood(texture, texture.lower()),
    )


def hide_collision_geoms(body: ET.Element) -> ET.Element:
    """Make robosuite's collision-only geoms (group 0, with a group-1 visual twin) transparent, in place.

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


def _geom_ids(model: mujoco.MjModel, names: Iterable[str]) -> set[int]:
    """Ids of the geoms named `names` (names that do not exist are left out)."""
    import mujoco

    ids = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names}
    ids.discard(-1)
    return ids


def rs_contact(sim: Sim, geoms_1: Sequence[str], geoms_2: Sequence[str]) -> bool:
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


def fingerpad_geoms(sim: Sim) -> list[list[str]]:
    """The gripper's robosuite `important_geoms["left_fingerpad"]` and `["right_fingerpad"]` groups
    (geom names)."""
    cached = sim.scene.info.get("rs_fingerpads")
    if cached is None:
        with _quiet_robosuite():
            from robosuite.models.grippers import gripper_factory
        g = gripper_factory(sim.scene.robot.gripper, idn="0_right")
        cached = [list(g.important_geoms["left_fingerpad"]), list(g.important_geoms["right_fingerpad"])]
        sim.scene.info["rs_fingerpads"] = cached
    return cached


def rs_check_grasp(sim: Sim, object_geoms: Sequence[str]) -> bool:
    """robosuite's `ManipulationEnv._check_grasp(gripper, object_geoms)`: at least one geom of both the
    left and the right finger-pad groups touches one of `object_geoms` (names)."""
    return all(rs_contact(sim, group, object_geoms) for group in fingerpad_geoms(sim))


def rs_contact_geoms(sim: Sim, body: str) -> list[str]:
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


# ============================================================================ 6. shared plan fragments


def pick_steps(sim: Sim, body: str, grasp_z_offset: float = 0.0, yaw_period: float = np.pi / 2,
               lift_to: float = 0.12, approach: float = 0.10, avoid: tuple[str, ...] = ()) -> list[Step]:
    """Top-down pick of free body `body`: open, pre-grasp `approach` m above it, descend to its centre
    (plus `grasp_z_offset` m in world z), close, lift to `lift_to` m above the table top. Of the
    object's grasp yaws (its yaw plus multiples of `yaw_period` rad, folded into a half turn), the
    one keeping the open fingers away from the bodies `avoid` is used (`clear_yaw`)."""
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
