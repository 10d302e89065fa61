"""RLBench close_drawer: push the open drawer shut.

Scene: a heavy free-standing cabinet (front facing the robot, along its local -x) with one drawer on
a slide joint (`drawer_joint`: 0 = closed, positive = open, up to 12 cm). Variations fix the cabinet
and drawer colours and the cabinet size; the seed places the cabinet (position, yaw within +-20 deg
of facing the robot) and opens the drawer by 5-11 cm. Success: the drawer is within 1 cm of closed.
"""

from __future__ import annotations

import numpy as np

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, rgba
from pipelines.tasks.common import best_push_yaw, quat_yaw, twin_geom, yaw_quat

PANEL_T = 0.008  # m, half thickness of the drawer's overlay front panel
PULL_T = 0.002  # m, half thickness of the flat pull plate on the panel
OPEN_MAX = 0.12  # m, drawer travel
CLOSED_TOL = 0.01  # m
PUSH_HEIGHT = 0.06  # m above the table: TCP height while pushing


@register
class CloseDrawer(Task):
    name = "close_drawer"
    description = "close the drawer: success when the drawer is within 1 cm of fully closed"
    variations = [
        {"cabinet": (0.55, 0.38, 0.22, 1), "front": "white", "size": (0.16, 0.22, 0.15)},
        {"cabinet": (0.25, 0.25, 0.28, 1), "front": "orange", "size": (0.16, 0.24, 0.14)},
        {"cabinet": (0.85, 0.85, 0.82, 1), "front": "blue", "size": (0.18, 0.24, 0.16)},
        {"cabinet": (0.40, 0.28, 0.18, 1), "front": "green", "size": (0.15, 0.20, 0.15)},
        {"cabinet": (0.70, 0.70, 0.72, 1), "front": "red", "size": (0.17, 0.26, 0.14)},
    ]
    objects = ("cabinet", "drawer")

    def mjcf(self, variation: int) -> str:
        p = self.params(variation)
        D, W, H = p["size"]
        t = 0.012
        cab = " ".join(f"{c:g}" for c in p["cabinet"])
        shell = [
            ("cabinet_bottom", (D / 2, W / 2, t / 2), (0, 0, t / 2), 2.0),
            ("cabinet_top", (D / 2, W / 2, t / 2), (0, 0, H - t / 2), 1.0),
            ("cabinet_left", (D / 2, t / 2, H / 2 - t), (0, W / 2 - t / 2, H / 2), 1.0),
            ("cabinet_right", (D / 2, t / 2, H / 2 - t), (0, -W / 2 + t / 2, H / 2), 1.0),
            ("cabinet_back", (t / 2, W / 2 - t, H / 2 - t), (D / 2 - t / 2, 0, H / 2), 1.0),
        ]
        box_d = D / 2 - t - 0.005  # half depth of the drawer box
        box_c = -D / 2 + box_d + 0.002  # its centre, just behind the front panel
        inner_w = W / 2 - t - 0.004
        wall_h = 0.4 * (H - 2 * t)
        drawer = [
            ("drawer_front", (PANEL_T, W / 2 - 0.003, H / 2 - 0.004), (-D / 2 - PANEL_T, 0, H / 2), 0.25,
             "drawer_front_mat"),
            ("drawer_pull", (PULL_T, 0.05, 0.012), (-D / 2 - 2 * PANEL_T - PULL_T, 0, 0.72 * H), 0.01,
             "drawer_pull_mat"),
            ("drawer_floor", (box_d, inner_w, 0.003), (box_c, 0, t + 0.006), 0.15, "drawer_inner_mat"),
            ("drawer_left", (box_d, 0.003, wall_h), (box_c, inner_w - 0.003, t + 0.006 + wall_h), 0.06,
             "drawer_inner_mat"),
            ("drawer_right", (box_d, 0.003, wall_h), (box_c, -inner_w + 0.003, t + 0.006 + wall_h), 0.06,
             "drawer_inner_mat"),
            ("drawer_back", (0.003, inner_w, wall_h), (box_c + box_d - 0.003, 0, t + 0.006 + wall_h), 0.06,
             "drawer_inner_mat"),
        ]
        phys = 'friction="1 0.005 0.0001" mass="{m}"'
        shell_xml = "\n      ".join(
            twin_geom(n, "box", s, c, material="cabinet_mat", phys=phys.format(m=m)) for n, s, c, m in shell
        )
        drawer_xml = "\n        ".join(
            twin_geom(n, "box", s, c, material=mat, phys=phys.format(m=m)) for n, s, c, m, mat in drawer
        )
        return f"""<mujoco>
  <asset>
    <material name="cabinet_mat" rgba="{cab}" specular="0.2" shininess="0.1"/>
    <material name="drawer_front_mat" rgba="{rgba(p['front'])}" specular="0.3" shininess="0.2"/>
    <material name="drawer_inner_mat" rgba="{cab}" specular="0.1"/>
    <material name="drawer_pull_mat" rgba="0.15 0.15 0.15 1" specular="0.8" shininess="0.6"/>
  </asset>
  <worldbody>
    <body name="cabinet" pos="0.13 0 {TABLE_TOP_Z}">
      <freejoint name="cabinet_joint"/>
      {shell_xml}
      <body name="drawer" pos="0 0 0">
        <joint name="drawer_joint" type="slide" axis="-1 0 0" range="0 {OPEN_MAX}" limited="true"
               damping="6" frictionloss="1" armature="0.05"/>
        {drawer_xml}
      </body>
    </body>
  </worldbody>
</mujoco>"""

    def reset(self, sim, rng: np.random.Generator) -> None:
        x, y = rng.uniform(0.10, 0.15), rng.uniform(-0.10, 0.10)
        yaw = rng.uniform(-np.deg2rad(20), np.deg2rad(20))
        sim.set_free_body("cabinet_joint", (x, y, TABLE_TOP_Z), yaw_quat(yaw))
        sim.set_joint_value("drawer_joint", rng.uniform(0.05, 0.11))

    def success(self, sim) -> bool:
        return bool(sim.joint_value("drawer_joint") <= CLOSED_TOL)

    def debug(self, sim) -> str:
        return f"open={sim.joint_value('drawer_joint') * 100:.1f}cm"

    def plan(self, sim) -> list:
        D = self.params(sim.scene.variation)["size"][0]
        cab = sim.body_pos("cabinet")
        yaw = quat_yaw(sim.body_quat("cabinet"))
        d = np.array([np.cos(yaw), np.sin(yaw)])  # push direction: into the cabinet
        H = self.params(sim.scene.variation)["size"][2]
        opening = sim.joint_value("drawer_joint")
        # Push with the fingers' broad side; `ahead`: how far the hand reaches in front of the TCP
        # up to the top of the drawer front.
        _, quat, ahead = best_push_yaw(sim, yaw, z_max=H - 0.004 - PUSH_HEIGHT)
        face_closed = cab[:2] - d * (D / 2 + 2 * PANEL_T + 2 * PULL_T)
        face_open = face_closed - d * opening
        z = TABLE_TOP_Z + PUSH_HEIGHT
        start = face_open - d * (ahead + 0.04)
        end = face_closed - d * (ahead - 0.009)  # 9 mm into the closed stop (servo compliance)
        back = end - d * 0.05
        start_pose = Pose((start[0], start[1], z), quat)
        return [
            Grip(1.0, 0.4, label="close-gripper"),
            MoveFree(start_pose.offset(dz=0.12), label="above-drawer"),
            MoveLinear(start_pose, speed=0.08, label="descend"),
            MoveLinear(Pose((end[0], end[1], z), quat), speed=0.06, label="push",
                       contact_ok=("drawer", "cabinet")),
            MoveLinear(Pose((back[0], back[1], z + 0.03), quat), speed=0.08, label="back-off",
                       contact_ok=("drawer", "cabinet")),
        ]
