"""RLBench pick_and_lift: pick up the coloured cube (a distractor cube lies next to it) and lift it.

Scene: a target cube and a distractor cube of another colour on the table, both free bodies.
Variations fix the two colours and the cube size; the seed places both cubes (uniform position,
uniform yaw, at least 10 cm apart). Success: the target cube is at least 10 cm above its resting
height and held by the gripper.
"""

from __future__ import annotations

import numpy as np

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, down_quat, grasp_pose, rgba, symmetric_yaw
from pipelines.tasks.common import quat_yaw, sample_apart, twin_geom, yaw_quat

LIFT_HEIGHT = 0.10  # m above the resting height that counts as lifted
X_RANGE = (-0.12, 0.12)
Y_RANGE = (-0.18, 0.18)
MIN_SEPARATION = 0.10  # m between the cube centres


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
      {twin_geom("cube_geom", "box", (h, h, h), material="pal_cube_mat", phys=phys)}
    </body>
    <body name="distractor" pos="0 0.08 {z}">
      <freejoint name="distractor_joint"/>
      {twin_geom("distractor_geom", "box", (h, h, h), material="pal_distractor_mat", phys=phys)}
    </body>
  </worldbody>
</mujoco>"""

    def _rest_z(self, sim) -> float:
        return TABLE_TOP_Z + self.params(sim.scene.variation)["half"]

    def reset(self, sim, rng: np.random.Generator) -> None:
        z = self._rest_z(sim)
        a, yaw_a, b, yaw_b = sample_apart(rng, X_RANGE, Y_RANGE, MIN_SEPARATION)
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
