"""RLBench phone_on_base: put the cordless phone handset back on its base station.

Scene: a handset (free body `phone`) lying flat on the table and a base station (free body
`phone_base`, heavy) with a cradle: a recess bounded by low walls that takes the handset lying flat,
with 1.2 cm of clearance on every side. The variation sets the colours and the handset's size; the
seed places both (uniform positions within every arm's reach, at least 17 cm apart, handset yaw
uniform over half a turn, base yaw within +-45 deg). Success: the handset rests in the cradle -- its
centre within 2 cm (horizontal) of the cradle centre, lying on the cradle floor and touching the
base -- and is not held.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, grasp_pose, rgba, symmetric_yaw
from pipelines.tasks.common import fmt, quat_yaw, sample_reachable, tip_offset, twin_geom, visual_geom, yaw_quat

PLATFORM = (0.10, 0.052, 0.008)  # half sizes of the base station's platform (m)
WALL_H, WALL_T = 0.008, 0.006  # cradle wall height above the platform and thickness (m)
CLEARANCE = 0.012  # m, cradle recess minus handset, per side
SUCCESS_RADIUS = 0.02  # m
X_RANGE, Y_RANGE = (-0.18, 0.10), (-0.22, 0.22)  # and within reach of every arm
MIN_SEPARATION = 0.17  # m between handset and base centres

PHONE_VARIATIONS = [
    {"phone": "white", "base": (0.15, 0.15, 0.16, 1), "half": (0.068, 0.023, 0.016)},
    {"phone": "blue", "base": (0.85, 0.85, 0.86, 1), "half": (0.065, 0.022, 0.015)},
    {"phone": "red", "base": (0.15, 0.15, 0.16, 1), "half": (0.070, 0.023, 0.016)},
    {"phone": "green", "base": (0.35, 0.35, 0.37, 1), "half": (0.066, 0.024, 0.016)},
    {"phone": "yellow", "base": (0.15, 0.35, 0.85, 1), "half": (0.068, 0.022, 0.015)},
]


@register
class PhoneOnBase(Task):
    name = "phone_on_base"
    description = ("put the phone handset on its base: success when the handset lies in the cradle, its centre "
                   "within 2 cm of the cradle centre, touching the base and not held")
    variations = PHONE_VARIATIONS
    objects = ("phone", "phone_base")

    def mjcf(self, variation: int) -> str:
        p = self.params(variation)
        hx, hy, hz = p["half"]
        ix, iy = hx + CLEARANCE, hy + CLEARANCE  # recess half sizes
        px, py, pz = PLATFORM
        wz = 2 * pz + WALL_H / 2
        walls = "".join(
            twin_geom(f"phone_base_wall{k}", "box", size, pos, material="phone_base_mat",
                      phys='friction="0.8 0.005 0.0001"')
            for k, (size, pos) in enumerate([
                ((WALL_T / 2, iy + WALL_T, WALL_H / 2), (ix + WALL_T / 2, 0, wz)),
                ((WALL_T / 2, iy + WALL_T, WALL_H / 2), (-ix - WALL_T / 2, 0, wz)),
                ((ix, WALL_T / 2, WALL_H / 2), (0, iy + WALL_T / 2, wz)),
                ((ix, WALL_T / 2, WALL_H / 2), (0, -iy - WALL_T / 2, wz)),
            ])
        )
        phys = 'mass="0.15" friction="1.2 0.005 0.0001" condim="4"'
        keys = "".join(
            visual_geom(f"phone_key{i}{j}", "box", (0.0045, 0.004, 0.0006),
                        (-hx * 0.55 + 0.013 * i, -0.009 + 0.009 * j, hz), material="phone_key_mat")
            for i in range(4) for j in range(3)
        )
        return f"""<mujoco>
  <asset>
    <material name="phone_mat" rgba="{rgba(p['phone'])}" specular="0.4" shininess="0.4"/>
    <material name="phone_key_mat" rgba="0.2 0.2 0.22 1" specular="0.2"/>
    <material name="phone_screen_mat" rgba="0.35 0.55 0.6 1" emission="0.2" specular="0.8"/>
    <material name="phone_base_mat" rgba="{fmt(p['base'])}" specular="0.3" shininess="0.3"/>
    <material name="phone_base_led_mat" rgba="0.1 0.9 0.2 1" emission="0.8"/>
  </asset>
  <worldbody>
    <body name="phone_base" pos="0.05 0.12 {TABLE_TOP_Z:g}">
      <freejoint name="phone_base_joint"/>
      {twin_geom("phone_base_platform", "box", PLATFORM, (0, 0, pz), material="phone_base_mat",
                 phys='mass="0.9" friction="1 0.005 0.0001" condim="4"')}
      {walls}
      {visual_geom("phone_base_led", "box", (0.006, 0.004, 0.001), (px - 0.006, 0, 2 * pz + 0.0002),
                   material="phone_base_led_mat")}
      <site name="phone_base_cradle" pos="0 0 {2 * pz:g}" size="0.005" rgba="0 1 0 0"/>
    </body>
    <body name="phone" pos="-0.05 -0.12 {TABLE_TOP_Z + hz:g}">
      <freejoint name="phone_joint"/>
      {twin_geom("phone_body", "box", (hx, hy, hz), material="phone_mat", phys=phys)}
      {visual_geom("phone_screen", "box", (hx * 0.22, hy * 0.7, 0.0006), (hx * 0.45, 0, hz),
                   material="phone_screen_mat")}
      {keys}
    </body>
  </worldbody>
</mujoco>"""

    # ------------------------------------------------------------------ state
    def reset(self, sim, rng: np.random.Generator) -> None:
        hz = self.params(sim.scene.variation)["half"][2]
        phone = sample_reachable(rng, X_RANGE, Y_RANGE)
        for _ in range(10000):
            base = sample_reachable(rng, X_RANGE, Y_RANGE)
            if np.linalg.norm(base - phone) >= MIN_SEPARATION:
                break
        phone_yaw = rng.uniform(-np.pi / 2, np.pi / 2)
        base_yaw = rng.uniform(-np.pi / 4, np.pi / 4)
        sim.set_free_body("phone_base_joint", (base[0], base[1], TABLE_TOP_Z + 0.0005), yaw_quat(base_yaw))
        sim.set_free_body("phone_joint", (phone[0], phone[1], TABLE_TOP_Z + hz + 0.0005), yaw_quat(phone_yaw))

    def _seat_z(self, sim) -> float:
        """World z of the handset centre lying on the cradle floor."""
        return float(sim.site_pos("phone_base_cradle")[2] + self.params(sim.scene.variation)["half"][2])

    def success(self, sim) -> bool:
        pos, cradle = sim.body_pos("phone"), sim.site_pos("phone_base_cradle")
        near = np.linalg.norm(pos[:2] - cradle[:2]) < SUCCESS_RADIUS
        lying = abs(pos[2] - self._seat_z(sim)) < 0.006
        touching = sim.in_contact(sim.body_geoms("phone"), sim.body_geoms("phone_base"))
        return bool(near and lying and touching and not sim.is_grasping("phone"))

    # ------------------------------------------------------------------ plan
    def plan(self, sim) -> list:
        pos = sim.body_pos("phone")
        yaw = symmetric_yaw(quat_yaw(sim.body_quat("phone")), np.pi)
        # fingertips at least 6 mm above the table, pads on the upper part of the handset
        grasp_z = max(pos[2] + 0.004, TABLE_TOP_Z + tip_offset(sim, closed=False) + 0.006)
        grasp = grasp_pose(sim, (pos[0], pos[1], grasp_z), yaw)
        carry_z = TABLE_TOP_Z + 0.14

        def phone_goal(s, dz: float) -> Pose:
            """TCP pose that puts the handset (as it sits in the grasp now) over the cradle, `dz` m
            above its seat, aligned with the cradle (the closer of the two symmetric yaws)."""
            T_w_tcp = _pose_matrix(*s.tcp_pose())
            T_w_ph = _pose_matrix(s.body_pos("phone"), s.body_quat("phone"))
            T_ph_tcp = np.linalg.inv(T_w_ph) @ T_w_tcp
            cur = quat_yaw(s.body_quat("phone"))
            base_yaw = quat_yaw(s.body_quat("phone_base"))
            goal_yaw = cur + symmetric_yaw(base_yaw - cur, np.pi)
            # keep the handset's current tilt, change only its yaw and position
            R_ph = T_w_ph[:3, :3]
            R_goal = Rotation.from_euler("z", goal_yaw - cur).as_matrix() @ R_ph
            c = s.site_pos("phone_base_cradle")
            T_goal = np.eye(4)
            T_goal[:3, :3] = R_goal
            T_goal[:3, 3] = (c[0], c[1], self._seat_z(s) + dz)
            return _matrix_pose(T_goal @ T_ph_tcp)

        def lifted(s) -> Pose:
            p, q = s.tcp_pose()
            return Pose((p[0], p[1], carry_z), grasp.quat)

        def over_cradle(s) -> Pose:
            g = phone_goal(s, 0.0)
            return Pose((g.pos[0], g.pos[1], carry_z), g.quat)

        release = WALL_H + 0.006  # handset bottom just above the cradle walls
        return [
            Grip(0.0, 0.3, label="open"),
            MoveFree(grasp.offset(dz=0.10), label="pre-grasp"),
            MoveLinear(grasp, speed=0.06, label="descend", contact_ok=("phone",)),
            Grip(1.0, 0.8, expect="phone", label="grasp phone"),
            MoveLinear(lifted, speed=0.08, label="lift", contact_ok=("phone",)),
            MoveLinear(over_cradle, speed=0.10, label="carry", contact_ok=("phone",)),
            MoveLinear(lambda s: phone_goal(s, release), speed=0.05, label="lower",
                       contact_ok=("phone", "phone_base")),
            Grip(0.0, 0.6, label="release"),
            MoveLinear(lambda s: Pose(s.tcp_pose()[0] + np.array([0, 0, 0.08]), s.tcp_pose()[1]), speed=0.08,
                       label="retreat", contact_ok=("phone", "phone_base")),
            Pause(0.4),
        ]


def _pose_matrix(pos, quat_wxyz) -> np.ndarray:
    T = np.eye(4)
    w, x, y, z = quat_wxyz
    T[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
    T[:3, 3] = pos
    return T


def _matrix_pose(T: np.ndarray) -> Pose:
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return Pose(T[:3, 3], (w, x, y, z))
