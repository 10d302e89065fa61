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
"""

from __future__ import annotations

import numpy as np

from pipelines.planner.plan import Pause
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task
from pipelines.tasks.common import pick_steps, rs_box, rs_snippet, yaw_quat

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
