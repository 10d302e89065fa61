"""reach: bring the tool-centre point to a floating target marker.

Scene: a coloured sphere (purely visual: no contacts, no mass) on a mocap body, so the seed moves it
through the simulator state (`mocap_pos`, part of the recorded `sim_state`) without a joint.
Variations fix the marker colour; the seed places the marker uniformly in a box over the table
within every arm's reach, 5-15 cm above the table top, and at least `HOME_CLEARANCE` from the home
TCP of every built-in arm (so no arm starts solved, whatever the robot: the placement does not
depend on it). Success: the TCP is within 2.5 cm of the marker centre.

The plan points the closed gripper straight down, moves above the marker and descends onto it.
"""

from __future__ import annotations

import numpy as np

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, down_quat, rgba
from pipelines.tasks.common import sample_reachable, visual_geom

RADIUS = 0.028  # m, marker sphere radius (about 5 px across in the default 128-px view)
SUCCESS_RADIUS = 0.025  # m, TCP to marker centre
X_RANGE = (-0.12, 0.12)  # m, world x of the marker (the table centre is x = 0)
Y_RANGE = (-0.22, 0.22)  # m, world y
HEIGHT = (0.05, 0.15)  # m above the table top
HOME_CLEARANCE = 0.10  # m, least distance from every arm's home TCP
# Home TCP positions (m, world) of the built-in arms (`Sim.reset_home`), measured with this scene
# layout; tests/test_tasks.py checks that they still match. Reset must not read the robot, so the
# clearance is kept from all of them.
HOME_TCPS = np.array([
    (-0.153, 0.000, 1.011),  # panda
    (-0.160, 0.160, 1.019),  # sawyer
    (-0.276, -0.024, 0.982),  # ur5e
    (-0.141, 0.000, 0.908),  # iiwa
    (-0.177, -0.025, 0.960),  # kinova3
    (-0.213, -0.018, 1.007),  # jaco
    (-0.133, 0.000, 1.212),  # xarm7 (over 10 cm from the marker box: no placement changes)
    (-0.200, 0.000, 1.050),  # spotarm (likewise)
])
APPROACH = 0.08  # m above the marker where the straight descent starts


@register
class Reach(Task):
    name = "reach"
    description = "reach the floating marker: success when the tool-centre point is within 2.5 cm of its centre"
    variations = [{"colour": c} for c in ("red", "green", "blue", "yellow", "purple")]
    objects = ("reach_target",)

    def mjcf(self, variation: int) -> str:
        p = self.params(variation)
        return f"""<mujoco>
  <asset>
    <material name="reach_target_mat" rgba="{rgba(p['colour'])}" specular="0.3" shininess="0.3"/>
  </asset>
  <worldbody>
    <body name="reach_target" mocap="true" pos="0 0 {TABLE_TOP_Z + 0.1}">
      {visual_geom("reach_target_vis", "sphere", (RADIUS,), material="reach_target_mat")}
    </body>
  </worldbody>
</mujoco>"""

    def _mocap(self, sim) -> int:
        return int(sim.model.body_mocapid[sim.body_id("reach_target")])

    def reset(self, sim, rng: np.random.Generator) -> None:
        for _ in range(1000):
            xy = sample_reachable(rng, X_RANGE, Y_RANGE)
            pos = np.r_[xy, TABLE_TOP_Z + rng.uniform(*HEIGHT)]
            if np.linalg.norm(HOME_TCPS - pos, axis=1).min() >= HOME_CLEARANCE:
                break
        else:  # pragma: no cover - the box is far larger than the excluded balls
            raise RuntimeError("no marker placement clear of the home TCPs")
        mid = self._mocap(sim)
        sim.data.mocap_pos[mid] = pos
        sim.data.mocap_quat[mid] = (1.0, 0.0, 0.0, 0.0)

    def target(self, sim) -> np.ndarray:
        """World position (m) of the marker centre."""
        return sim.data.mocap_pos[self._mocap(sim)].copy()

    def distance(self, sim) -> float:
        """TCP to marker centre (m)."""
        return float(np.linalg.norm(sim.tcp_pose()[0] - self.target(sim)))

    def success(self, sim) -> bool:
        return bool(self.distance(sim) <= SUCCESS_RADIUS)

    def debug(self, sim) -> str:
        return f"distance={self.distance(sim) * 100:.1f}cm"

    def plan(self, sim) -> list:
        goal = Pose(self.target(sim), down_quat(sim, 0.0))
        return [
            Grip(1.0, 0.4, label="close"),
            MoveFree(goal.offset(dz=APPROACH), label="above-marker"),
            MoveLinear(goal, speed=0.06, label="descend"),
            Pause(0.6, label="hold"),
        ]
