"""RLBench pick_and_lift: pick up the coloured cube (a distractor cube lies next to it) and lift it.

Scene: a target cube and a distractor cube of another colour on the table, both free bodies.
Variations fix the two colours and the cube size; the seed places both cubes (uniform position,
uniform yaw, at least 10 cm apart). Success: the target cube is at least 10 cm above its resting
height and held by the gripper.

This module also holds the MJCF and geometry helpers shared by the tasks of this part of the suite
(`slide_block_to_target`, `push_button`, `close_drawer`, `close_box`, `pick_up_cup`,
`basketball_in_hoop`).
"""

from __future__ import annotations

import numpy as np

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, down_quat, grasp_pose, rgba, symmetric_yaw

LIFT_HEIGHT = 0.10  # m above the resting height that counts as lifted
X_RANGE = (-0.12, 0.12)
Y_RANGE = (-0.18, 0.18)
MIN_SEPARATION = 0.10  # m between the cube centres


# ---------------------------------------------------------------------------- shared helpers


def geom(name: str, kind: str, size, pos=(0, 0, 0), *, material: str, phys: str = "", extra: str = "") -> str:
    """A colliding geom (group 0, hidden; robosuite's inertia comes from group 0) and its visible twin
    (group 1, no collisions)."""
    common = f'type="{kind}" size="{" ".join(f"{v:g}" for v in size)}" pos="{" ".join(f"{v:g}" for v in pos)}" {extra}'
    return (
        f'<geom name="{name}" {common} group="0" rgba="0 0 0 0" {phys}/>'
        f'<geom name="{name}_vis" {common} group="1" contype="0" conaffinity="0" material="{material}"/>'
    )


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion (wxyz) of a rotation by `yaw` rad about world z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def quat_yaw(q) -> float:
    """Yaw (rad) about world z of a wxyz quaternion."""
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def hand_points(sim, closed: bool = True) -> np.ndarray:
    """Surface points (N, 3) of the collision geoms that move rigidly with the TCP (the last arm link
    and the gripper, fingers fully closed or fully open), in the TCP frame: mesh vertices for meshes,
    bounding-box corners otherwise. Measured once per scene, in free air at home."""
    import mujoco

    key = "hand_points_closed" if closed else "hand_points_open"
    cached = sim.scene.info.get(key)
    if cached is not None:
        return cached
    scene, m = sim.scene, sim.model
    d = mujoco.MjData(m)
    d.qpos[scene.arm_qpos] = scene.home_qpos
    d.ctrl[scene.arm_act] = scene.home_qpos
    d.ctrl[scene.grip_act] = scene.grip_ctrl_closed if closed else scene.grip_ctrl_open
    mujoco.mj_step(m, d, nstep=int(1.0 / m.opt.timestep))  # fingers (and their linkages) settle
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


def hand_extent(sim, quat, direction, z_max: float = np.inf, closed: bool = True) -> float:
    """How far the hand reaches ahead of the TCP along world `direction` (m) when the TCP has
    orientation `quat` (wxyz), counting only parts at most `z_max` m above the TCP (the height band
    of the object being pushed)."""
    from scipy.spatial.transform import Rotation

    w, x, y, z = quat
    R = Rotation.from_quat([x, y, z, w]).as_matrix()
    world = hand_points(sim, closed) @ R.T
    direction = np.asarray(direction, dtype=float)
    direction = np.r_[direction, 0.0][:3] / np.linalg.norm(direction)
    ahead = world[world[:, 2] <= z_max] @ direction
    return float(max(ahead.max(initial=0.0), 0.0))


def tip_depth(sim, closed: bool = True) -> float:
    """How far the gripper reaches beyond the TCP along its approach axis (m)."""
    return float(hand_points(sim, closed)[:, 2].max())


def best_push_yaw(sim, heading: float, z_max: float = np.inf) -> tuple[float, np.ndarray, float]:
    """Gripper yaw for pushing along world heading `heading` (rad) with the closed gripper pointing
    down and the TCP's y axis (the closed fingers' broad side; world +x at yaw 0) along the push: of
    the two such yaws, the one whose hand sticks out less ahead of the TCP (counting parts at most
    `z_max` m above it), then the one closer to the home wrist orientation.
    Returns `(yaw, quat, extent ahead)`."""
    best = None
    for yaw in (heading, heading + np.pi):
        yaw = float((yaw + np.pi) % (2 * np.pi) - np.pi)
        quat = down_quat(sim, yaw)
        ext = hand_extent(sim, quat, (np.cos(heading), np.sin(heading)), z_max)
        if best is None or ext < best[2] - 1e-3 or (abs(ext - best[2]) <= 1e-3 and abs(yaw) < abs(best[0])):
            best = (yaw, quat, ext)
    return best


@register
class PickAndLift(Task):
    name = "pick_and_lift"
    description = (
        "pick up the coloured cube and lift it: success when the cube is at least 10 cm above its "
        "resting height and held by the gripper"
    )
    variations = [
        {"colour": "red", "distractor": "green", "half": 0.020},
        {"colour": "blue", "distractor": "yellow", "half": 0.022},
        {"colour": "green", "distractor": "red", "half": 0.021},
        {"colour": "yellow", "distractor": "purple", "half": 0.019},
        {"colour": "purple", "distractor": "cyan", "half": 0.022},
    ]
    objects = ("cube", "distractor")

    def mjcf(self, variation: int) -> str:
        p = self.params(variation)
        h = p["half"]
        z = TABLE_TOP_Z + h
        phys = 'friction="1 0.005 0.0001" condim="4" mass="0.08"'
        return f"""<mujoco>
  <asset>
    <material name="pal_cube_mat" rgba="{rgba(p['colour'])}" specular="0.3" shininess="0.2"/>
    <material name="pal_distractor_mat" rgba="{rgba(p['distractor'])}" specular="0.3" shininess="0.2"/>
  </asset>
  <worldbody>
    <body name="cube" pos="0 -0.05 {z}">
      <freejoint name="cube_joint"/>
      {geom("cube_geom", "box", (h, h, h), material="pal_cube_mat", phys=phys)}
    </body>
    <body name="distractor" pos="0 0.08 {z}">
      <freejoint name="distractor_joint"/>
      {geom("distractor_geom", "box", (h, h, h), material="pal_distractor_mat", phys=phys)}
    </body>
  </worldbody>
</mujoco>"""

    def _rest_z(self, sim) -> float:
        return TABLE_TOP_Z + self.params(sim.scene.variation)["half"]

    def reset(self, sim, rng: np.random.Generator) -> None:
        z = self._rest_z(sim)
        a = np.array([rng.uniform(*X_RANGE), rng.uniform(*Y_RANGE)])
        yaw_a = rng.uniform(-np.pi, np.pi)
        while True:
            b = np.array([rng.uniform(*X_RANGE), rng.uniform(*Y_RANGE)])
            if np.linalg.norm(a - b) >= MIN_SEPARATION:
                break
        yaw_b = rng.uniform(-np.pi, np.pi)
        sim.set_free_body("cube_joint", (a[0], a[1], z), yaw_quat(yaw_a))
        sim.set_free_body("distractor_joint", (b[0], b[1], z), yaw_quat(yaw_b))

    def success(self, sim) -> bool:
        lifted = sim.body_pos("cube")[2] >= self._rest_z(sim) + LIFT_HEIGHT
        return bool(lifted and sim.is_grasping("cube"))

    def plan(self, sim) -> list:
        pos = sim.body_pos("cube")
        yaw = symmetric_yaw(quat_yaw(sim.body_quat("cube")))
        grasp_z = max(pos[2], TABLE_TOP_Z + 0.016)
        grasp = grasp_pose(sim, (pos[0], pos[1], grasp_z), yaw)
        quat = down_quat(sim, yaw)
        lift_z = self._rest_z(sim) + LIFT_HEIGHT + 0.06

        def lift(s):
            p, _ = s.tcp_pose()
            return Pose((p[0], p[1], lift_z), quat)

        return [
            Grip(0.0, 0.3, label="open"),
            MoveFree(grasp.offset(dz=0.10), label="pre-grasp"),
            MoveLinear(grasp, speed=0.06, label="descend", contact_ok=("cube",)),
            Grip(1.0, 0.8, expect="cube", label="close"),
            MoveLinear(lift, speed=0.08, label="lift", contact_ok=("cube",)),
            Pause(0.5, label="hold"),
        ]
