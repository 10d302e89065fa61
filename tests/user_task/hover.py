"""A task from outside the package (README "Add a task"): hold the tool 8 cm above a box.

Scene: a static box on the table (it collides: the arm must not hit it), placed by the seed.
Variations fix its colour. Success: the tool-centre point within 3 cm of the point 8 cm above the
box's top face. Plan: close the gripper, move above the box, descend to the hover point, hold.
"""

import numpy as np

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, down_quat, rgba
from pipelines.tasks.common import sample_reachable

HALF = 0.03     # m, half side of the box
HOVER = 0.08    # m above the box's top face
RADIUS = 0.03   # m, success radius around the hover point


@register
class Hover(Task):
    name = "hover"
    description = "hold the tool 8 cm above the box: success when the TCP is within 3 cm of that point"
    variations = [{"colour": c} for c in ("orange", "cyan")]
    objects = ("hover_box",)

    def mjcf(self, variation: int) -> str:
        colour = rgba(self.params(variation)["colour"])
        return f"""<mujoco><worldbody>
  <body name="hover_box" mocap="true" pos="0 0 {TABLE_TOP_Z + HALF}">
    <geom name="hover_box_geom" type="box" size="{HALF} {HALF} {HALF}" rgba="{colour}"/>
  </body>
</worldbody></mujoco>"""

    def reset(self, sim, rng: np.random.Generator) -> None:
        mocap = int(sim.model.body_mocapid[sim.body_id("hover_box")])
        sim.data.mocap_pos[mocap] = np.r_[sample_reachable(rng, (-0.1, 0.1), (-0.15, 0.15)), TABLE_TOP_Z + HALF]

    def hover_point(self, sim) -> np.ndarray:
        return sim.body_pos("hover_box") + np.array([0.0, 0.0, HALF + HOVER])

    def success(self, sim) -> bool:
        return bool(np.linalg.norm(sim.tcp_pose()[0] - self.hover_point(sim)) <= RADIUS)

    def plan(self, sim) -> list:
        goal = Pose(self.hover_point(sim), down_quat(sim, 0.0))
        return [Grip(1.0, 0.4, label="close"), MoveFree(goal.offset(dz=0.06), label="above-box"),
                MoveLinear(goal, speed=0.06, label="descend"), Pause(0.6, label="hold")]
