"""RLBench close_box: shut the box's open lid.

Scene: an open-topped box (a free body) with a lid on a hinge along the box's near top edge (the
edge facing the robot); `lid_joint` is the lid angle (rad, 0 = closed, positive = open, up to 100
deg), held wherever it is put by hinge friction. Variations fix the colours and the box size; the
seed places the box (position, yaw within +-20 deg of facing the robot) and opens the lid to 50-85
deg. Success: the lid is within 10 deg of closed.

The plan sweeps the closed gripper along an arc around the hinge on the lid's outer side, pushing
the lid down onto the box.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, rgba
from pipelines.tasks.common import best_push_yaw, hand_points, quat_yaw, twin_geom, yaw_quat

WALL = 0.008  # m, wall thickness
LID_T = 0.005  # m, half thickness of the lid
CLOSED_ANGLE = np.deg2rad(10.0)
OPEN_RANGE = (np.deg2rad(50.0), np.deg2rad(85.0))
SWEEP_RADIUS = 0.62  # contact point on the lid, as a fraction of the lid's length from the hinge
SWEEP_STEP = np.deg2rad(10.0)  # rad between the waypoints of the sweep
PRESS = 0.004  # m the sweep runs into the lid (servo compliance)


@register
class CloseBox(Task):
    name = "close_box"
    description = "close the box: success when the lid is within 10 degrees of closed"
    variations = [
        {"box": "orange", "lid": "blue", "size": (0.07, 0.09, 0.07)},
        {"box": "white", "lid": "red", "size": (0.07, 0.09, 0.07)},
        {"box": "cyan", "lid": "yellow", "size": (0.075, 0.10, 0.06)},
        {"box": "purple", "lid": "green", "size": (0.065, 0.085, 0.08)},
        {"box": "yellow", "lid": "purple", "size": (0.07, 0.11, 0.065)},
    ]
    objects = ("box", "lid")

    def mjcf(self, variation: int) -> str:
        p = self.params(variation)
        hx, hy, hb = p["size"]
        t = WALL
        walls = [
            ("box_floor", (hx, hy, t / 2), (0, 0, t / 2), 0.5),
            ("box_near", (t / 2, hy, hb / 2), (-hx + t / 2, 0, hb / 2), 0.25),
            ("box_far", (t / 2, hy, hb / 2), (hx - t / 2, 0, hb / 2), 0.25),
            ("box_left", (hx - t, t / 2, hb / 2), (0, hy - t / 2, hb / 2), 0.25),
            ("box_right", (hx - t, t / 2, hb / 2), (0, -hy + t / 2, hb / 2), 0.25),
        ]
        phys = 'friction="1 0.005 0.0001" mass="{m}"'
        walls_xml = "\n      ".join(
            twin_geom(n, "box", s, c, material="box_mat", phys=phys.format(m=m)) for n, s, c, m in walls
        )
        L = 2 * hx + 0.004  # lid length from the hinge
        lid = twin_geom("lid_panel", "box", (L / 2, hy + 0.003, LID_T), (L / 2, 0, LID_T), material="lid_mat",
                        phys=phys.format(m=0.12))
        return f"""<mujoco>
  <asset>
    <material name="box_mat" rgba="{rgba(p['box'])}" specular="0.2" shininess="0.1"/>
    <material name="lid_mat" rgba="{rgba(p['lid'])}" specular="0.3" shininess="0.2"/>
    <material name="lid_trim_mat" rgba="0.95 0.95 0.95 1" specular="0.3"/>
  </asset>
  <worldbody>
    <body name="box" pos="0.05 0 {TABLE_TOP_Z}">
      <freejoint name="box_joint"/>
      {walls_xml}
      <body name="lid" pos="{-hx} 0 {hb}">
        <joint name="lid_joint" type="hinge" axis="0 -1 0" pos="0 0 0" range="0 {np.deg2rad(100):.4f}"
               limited="true" damping="0.05" frictionloss="0.12" armature="0.002"/>
        {lid}
        <geom name="lid_trim_vis" type="box" size="0.008 {hy - 0.01} 0.0004" pos="{L - 0.014} 0 {2 * LID_T + 0.0004}"
              group="1" contype="0" conaffinity="0" material="lid_trim_mat"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""

    def reset(self, sim, rng: np.random.Generator) -> None:
        x, y = rng.uniform(-0.02, 0.10), rng.uniform(-0.15, 0.15)
        yaw = rng.uniform(-np.deg2rad(20), np.deg2rad(20))
        sim.set_free_body("box_joint", (x, y, TABLE_TOP_Z), yaw_quat(yaw))
        sim.set_joint_value("lid_joint", rng.uniform(*OPEN_RANGE))

    def success(self, sim) -> bool:
        return bool(sim.joint_value("lid_joint") < CLOSED_ANGLE)

    def debug(self, sim) -> str:
        return f"lid={np.rad2deg(sim.joint_value('lid_joint')):.1f}deg"

    # ------------------------------------------------------------------ plan
    def plan(self, sim) -> list:
        hx, hy, hb = self.params(sim.scene.variation)["size"]
        L = 2 * hx + 0.004
        r = SWEEP_RADIUS * L
        box_pos, box_yaw = sim.body_pos("box"), quat_yaw(sim.body_quat("box"))
        Rb = Rotation.from_euler("z", box_yaw).as_matrix()
        hinge = box_pos + Rb @ np.array([-hx, 0.0, hb])
        theta0 = sim.joint_value("lid_joint")
        _, quat, _ = best_push_yaw(sim, box_yaw)
        w, x, y, z = quat
        R_tcp = Rotation.from_quat([x, y, z, w]).as_matrix()
        hand = hand_points(sim) @ R_tcp.T  # hand points relative to the TCP, world axes, push pose

        def tcp_at(phi: float, extra: float) -> Pose:
            t = Rb @ np.array([np.cos(phi), 0.0, np.sin(phi)])  # along the lid, away from the hinge
            n = Rb @ np.array([-np.sin(phi), 0.0, np.cos(phi)])  # the lid's outer normal
            # Clearance: how far the hand reaches towards the lid, over the hand's points that lie
            # over the lid (along-lid coordinate within its length).
            u = r + hand @ t
            reach = float(np.max(-(hand[u <= L + 0.01] @ n), initial=0.0))
            return Pose(hinge + r * t + n * (2 * LID_T + reach + extra), quat)

        phi_start = min(theta0 + np.deg2rad(12.0), np.deg2rad(95.0))
        phi_end = np.deg2rad(2.0)
        n_seg = max(2, int(np.ceil((phi_start - phi_end) / SWEEP_STEP)))
        sweep = [
            MoveLinear(tcp_at(phi, -PRESS), speed=0.06, label=f"sweep-{i}", contact_ok=("lid", "box"))
            for i, phi in enumerate(np.linspace(phi_start, phi_end, n_seg + 1)[1:])
        ]
        start = tcp_at(phi_start, 0.0)
        approach = tcp_at(phi_start, 0.04)
        return [
            Grip(1.0, 0.4, label="close-gripper"),
            MoveFree(approach, label="approach"),
            MoveLinear(start, speed=0.06, label="to-lid", contact_ok=("lid",)),
            *sweep,
            MoveLinear(lambda s: Pose(*s.tcp_pose()).offset(dz=0.06), speed=0.08, label="lift-off",
                       contact_ok=("lid", "box")),
        ]
