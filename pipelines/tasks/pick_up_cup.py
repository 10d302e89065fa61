"""RLBench pick_up_cup: pick up the coloured cup (a distractor cup stands next to it) and lift it.

Scene: two open cups with handles (free bodies; walls of box segments). Variations fix the cup
colour, the distractor colour and the cup size; the seed places both cups (uniform position, at
least 14 cm apart, uniform yaw). Success: the cup is at least 10 cm above the table and held by the
gripper.

The plan grasps the cup top-down around its body just below the rim, the fingers closing across the
cup at right angles to the handle. Cups are at most 5.2 cm wide so that every gripper's opening fits
around them (Sawyer's is 6 cm); a rim pinch would not do, as the Rethink gripper does not close
below 1.5 cm.
"""

from __future__ import annotations

import numpy as np

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, down_quat, rgba
from pipelines.tasks.common import quat_yaw, sample_apart, twin_geom, yaw_quat

WALL = 0.005  # m, wall thickness
SEGMENTS = 20  # wall segments around the cup
LIFT_HEIGHT = 0.10
MIN_SEPARATION = 0.14  # m between the cup centres
X_RANGE = (-0.12, 0.12)
Y_RANGE = (-0.18, 0.18)
GRASP_DEPTH = 0.022  # m, TCP below the rim when grasping


def cup_xml(prefix: str, radius: float, height: float, material: str, pos) -> str:
    """Body of a cup with a handle on its local +x side, origin at the bottom centre."""
    rm = radius - WALL / 2
    half_w = rm * np.tan(np.pi / SEGMENTS) + 0.0008
    parts = []
    wall_mass = 0.05 / SEGMENTS
    for k in range(SEGMENTS):
        a = 2 * np.pi * k / SEGMENTS
        parts.append(twin_geom(
            f"{prefix}_wall{k}", "box", (WALL / 2, half_w, height / 2),
            (rm * np.cos(a), rm * np.sin(a), height / 2), material=material,
            phys=f'mass="{wall_mass:g}" friction="1 0.005 0.0001" condim="4"', extra=f'euler="0 0 {a:.6f}"',
        ))
    parts.append(twin_geom(f"{prefix}_bottom", "cylinder", (radius, 0.004), (0, 0, 0.004), material=material,
                           phys='mass="0.025" friction="1 0.005 0.0001"'))
    # Handle: two arms and a grip, outside the wall on +x.
    hz = (0.3 * height, 0.75 * height)
    for i, z in enumerate(hz):
        parts.append(twin_geom(f"{prefix}_handle_arm{i}", "box", (0.011, 0.005, 0.004), (radius + 0.009, 0, z),
                               material=material, phys='mass="0.003"'))
    parts.append(twin_geom(f"{prefix}_handle_grip", "box", (0.004, 0.005, (hz[1] - hz[0]) / 2 + 0.004),
                           (radius + 0.018, 0, (hz[0] + hz[1]) / 2), material=material, phys='mass="0.004"'))
    body = "\n      ".join(parts)
    return f"""<body name="{prefix}" pos="{pos[0]} {pos[1]} {TABLE_TOP_Z}">
      <freejoint name="{prefix}_joint"/>
      {body}
    </body>"""


@register
class PickUpCup(Task):
    name = "pick_up_cup"
    description = (
        "pick up the coloured cup: success when the cup is at least 10 cm above the table and held by "
        "the gripper"
    )
    variations = [
        {"colour": "red", "distractor": "blue", "radius": 0.025, "height": 0.085},
        {"colour": "green", "distractor": "yellow", "radius": 0.026, "height": 0.075},
        {"colour": "blue", "distractor": "red", "radius": 0.023, "height": 0.09},
        {"colour": "yellow", "distractor": "purple", "radius": 0.024, "height": 0.08},
        {"colour": "white", "distractor": "orange", "radius": 0.026, "height": 0.09},
    ]
    objects = ("cup", "distractor_cup")

    def mjcf(self, variation: int) -> str:
        p = self.params(variation)
        r, h = p["radius"], p["height"]
        return f"""<mujoco>
  <asset>
    <material name="cup_mat" rgba="{rgba(p['colour'])}" specular="0.5" shininess="0.5"/>
    <material name="distractor_cup_mat" rgba="{rgba(p['distractor'])}" specular="0.5" shininess="0.5"/>
  </asset>
  <worldbody>
    {cup_xml("cup", r, h, "cup_mat", (0.0, -0.08))}
    {cup_xml("distractor_cup", r, h, "distractor_cup_mat", (0.0, 0.08))}
  </worldbody>
</mujoco>"""

    def reset(self, sim, rng: np.random.Generator) -> None:
        a, yaw_a, b, yaw_b = sample_apart(rng, X_RANGE, Y_RANGE, MIN_SEPARATION)
        sim.set_free_body("cup_joint", (a[0], a[1], TABLE_TOP_Z), yaw_quat(yaw_a))
        sim.set_free_body("distractor_cup_joint", (b[0], b[1], TABLE_TOP_Z), yaw_quat(yaw_b))

    def success(self, sim) -> bool:
        lifted = sim.body_pos("cup")[2] >= TABLE_TOP_Z + LIFT_HEIGHT
        return bool(lifted and sim.is_grasping("cup"))

    def debug(self, sim) -> str:
        return f"cup_z={(sim.body_pos('cup')[2] - TABLE_TOP_Z) * 100:.1f}cm"

    def plan(self, sim) -> list:
        p = self.params(sim.scene.variation)
        centre = sim.body_pos("cup")
        handle = quat_yaw(sim.body_quat("cup"))  # the handle points along the cup's local +x
        # The fingers close along world (-sin yaw, cos yaw): yaw = handle direction closes them at
        # right angles to the handle.
        yaw = (handle + np.pi / 2) % np.pi - np.pi / 2
        quat = down_quat(sim, yaw)
        grasp = Pose((centre[0], centre[1], centre[2] + p["height"] - GRASP_DEPTH), quat)
        lift_z = TABLE_TOP_Z + LIFT_HEIGHT + 0.06

        def lift(s):
            pos, _ = s.tcp_pose()
            return Pose((pos[0], pos[1], lift_z + p["height"] - GRASP_DEPTH), quat)

        return [
            Grip(0.0, 0.3, label="open"),
            MoveFree(grasp.offset(dz=0.08), label="above-cup"),
            MoveLinear(grasp, speed=0.05, label="descend", contact_ok=("cup",)),
            Grip(1.0, 0.8, expect="cup", label="grasp"),
            MoveLinear(lift, speed=0.06, label="lift", contact_ok=("cup",)),
            Pause(0.5, label="hold"),
        ]
