"""RLBench push_button: press the button down.

Scene: a button unit (a heavy free-standing housing with a round cap on a spring-loaded slide joint,
12 mm of travel). Variations fix the cap colour and size; the seed places the unit (uniform position
and yaw). Success: the cap is pressed down at least 7 mm. The spring returns the cap when released,
so the plan ends holding the button down.
"""

from __future__ import annotations

import numpy as np

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, down_quat, rgba
from pipelines.tasks.common import tip_depth, twin_geom, yaw_quat

HOUSING = (0.045, 0.045, 0.015)  # m, half-sizes of the housing box
TRAVEL = 0.012  # m, cap travel
PRESSED = 0.007  # m of travel that counts as pressed
CAP_HALF_H = 0.008  # m, half height of the cap
CAP_GAP = 0.006  # m between the housing top and the cap bottom at rest
PRESS_DEPTH = 0.0105  # m the plan drives the fingertips below the cap's resting top


@register
class PushButton(Task):
    name = "push_button"
    description = "push the button: success when the button cap is pressed down at least 7 mm"
    variations = [
        {"colour": "red", "radius": 0.028},
        {"colour": "green", "radius": 0.030},
        {"colour": "blue", "radius": 0.026},
        {"colour": "yellow", "radius": 0.032},
        {"colour": "orange", "radius": 0.028},
    ]
    objects = ("button_base", "button")

    def mjcf(self, variation: int) -> str:
        p = self.params(variation)
        hx, hy, hz = HOUSING
        r = p["radius"]
        top = 2 * hz
        return f"""<mujoco>
  <asset>
    <material name="button_cap_mat" rgba="{rgba(p['colour'])}" specular="0.5" shininess="0.4"/>
    <material name="button_housing_mat" rgba="0.2 0.2 0.22 1" specular="0.2"/>
    <material name="button_ring_mat" rgba="0.75 0.75 0.78 1" specular="0.6" shininess="0.6"/>
  </asset>
  <worldbody>
    <body name="button_base" pos="0 0 {TABLE_TOP_Z}">
      <freejoint name="button_base_joint"/>
      {twin_geom("button_housing", "box", HOUSING, (0, 0, hz), material="button_housing_mat",
                 phys='mass="0.8" friction="1 0.005 0.0001"')}
      <geom name="button_ring_vis" type="cylinder" size="{r + 0.006} 0.001" pos="0 0 {top + 0.001}" group="1"
            contype="0" conaffinity="0" material="button_ring_mat"/>
      <body name="button" pos="0 0 {top}">
        <joint name="button_joint" type="slide" axis="0 0 1" range="{-TRAVEL} 0" limited="true"
               stiffness="300" springref="0.006" damping="3" armature="0.01"/>
        {twin_geom("button_cap", "cylinder", (r, CAP_HALF_H), (0, 0, CAP_GAP + CAP_HALF_H), material="button_cap_mat",
                   phys='mass="0.02" friction="1 0.005 0.0001"')}
        <geom name="button_stem_vis" type="cylinder" size="{0.6 * r} {CAP_GAP / 2 + 0.006}"
              pos="0 0 {CAP_GAP / 2 - 0.006}" group="1" contype="0" conaffinity="0" material="button_ring_mat"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""

    def reset(self, sim, rng: np.random.Generator) -> None:
        x, y = rng.uniform(-0.12, 0.10), rng.uniform(-0.2, 0.2)
        sim.set_free_body("button_base_joint", (x, y, TABLE_TOP_Z), yaw_quat(rng.uniform(-np.pi, np.pi)))
        sim.set_joint_value("button_joint", 0.0)

    def depression(self, sim) -> float:
        """How far the cap is pressed down (m, 0 at rest)."""
        return -sim.joint_value("button_joint")

    def success(self, sim) -> bool:
        return bool(self.depression(sim) >= PRESSED)

    def debug(self, sim) -> str:
        return f"pressed={self.depression(sim) * 1000:.1f}mm"

    def plan(self, sim) -> list:
        top = sim.body_pos("button")  # cap frame: on the housing top at rest, moving with the cap
        cap_top = top[2] - sim.joint_value("button_joint") + CAP_GAP + 2 * CAP_HALF_H  # at rest
        quat = down_quat(sim, 0.0)
        tip = tip_depth(sim)
        press = Pose((top[0], top[1], cap_top + tip - PRESS_DEPTH), quat)
        return [
            Grip(1.0, 0.4, label="close"),
            MoveFree(press.offset(dz=0.08), label="above-button"),
            MoveLinear(press.offset(dz=0.02), speed=0.06, label="approach"),
            MoveLinear(press, speed=0.03, label="press", contact_ok=("button", "button_base")),
            Pause(0.6, label="hold"),
        ]
