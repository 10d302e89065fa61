"""RLBench slide_block_to_target: push the block across the table into the target square.

Scene: a cube (free body) and a flat target square painted on the table (visual only). Variations
fix the block colour and the target position; the seed places the block (uniform position 12-22 cm
from the target, uniform yaw). Success: the block's centre is within 3 cm (horizontally) of the
target's centre.

The plan pushes with the closed gripper: down behind the block, straight through it towards the
target, then a closed-loop correction push from wherever the block ended up (a no-op when the first
push was already accurate).
"""

from __future__ import annotations

import numpy as np

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, rgba
from pipelines.tasks.common import best_push_yaw, quat_yaw, tip_depth, twin_geom, yaw_quat

HALF = 0.02  # m, block half-size
TARGET_HALF = 0.045  # m, half side of the target square
SUCCESS_RADIUS = 0.03  # m
TIP_CLEARANCE = 0.006  # m between the closed fingertips and the table while pushing
CORRECT_MIN = 0.012  # m, remaining error below which the correction push is skipped
# Push starts must stay where every arm reaches down to the table (the Panda's reach at table height
# ends near x = 0.12); the seed rejects block positions whose push would start beyond START_X_MAX.
START_X_MAX = 0.08
START_BACK = 0.075  # m behind the block centre (conservative bound of the planned start)


@register
class SlideBlockToTarget(Task):
    name = "slide_block_to_target"
    description = (
        "slide the block into the target square: success when the block's centre is within 3 cm of "
        "the target's centre"
    )
    variations = [
        {"colour": "blue", "target": (0.10, 0.15)},
        {"colour": "red", "target": (0.10, -0.15)},
        {"colour": "yellow", "target": (-0.08, 0.18)},
        {"colour": "purple", "target": (0.10, 0.00)},
        {"colour": "orange", "target": (-0.08, -0.18)},
    ]
    objects = ("block", "slide_target")

    def mjcf(self, variation: int) -> str:
        p = self.params(variation)
        tx, ty = p["target"]
        phys = 'friction="1 0.005 0.0001" condim="4" mass="0.1"'
        return f"""<mujoco>
  <asset>
    <material name="slide_block_mat" rgba="{rgba(p['colour'])}" specular="0.3" shininess="0.2"/>
    <material name="slide_target_mat" rgba="{rgba('green')}" specular="0"/>
  </asset>
  <worldbody>
    <body name="block" pos="-0.05 0 {TABLE_TOP_Z + HALF}">
      <freejoint name="block_joint"/>
      {twin_geom("block_geom", "box", (HALF, HALF, HALF), material="slide_block_mat", phys=phys)}
    </body>
    <body name="slide_target" pos="{tx} {ty} {TABLE_TOP_Z}">
      <geom name="slide_target_vis" type="box" size="{TARGET_HALF} {TARGET_HALF} 0.0005" pos="0 0 0.0005"
            group="1" contype="0" conaffinity="0" material="slide_target_mat"/>
      <site name="slide_target_site" pos="0 0 0" size="0.005" group="3"/>
    </body>
  </worldbody>
</mujoco>"""

    def _target(self, sim) -> np.ndarray:
        return np.asarray(self.params(sim.scene.variation)["target"], dtype=float)

    def reset(self, sim, rng: np.random.Generator) -> None:
        target = self._target(sim)
        while True:
            xy = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.2, 0.2)])
            dist = np.linalg.norm(xy - target)
            start = xy - (target - xy) / max(dist, 1e-9) * START_BACK
            if 0.12 <= dist <= 0.22 and -0.25 <= start[0] <= START_X_MAX and abs(start[1]) <= 0.26:
                break
        sim.set_free_body("block_joint", (xy[0], xy[1], TABLE_TOP_Z + HALF), yaw_quat(rng.uniform(-np.pi, np.pi)))

    def success(self, sim) -> bool:
        return bool(np.linalg.norm(sim.body_pos("block")[:2] - self._target(sim)) <= SUCCESS_RADIUS)

    def debug(self, sim) -> str:
        return f"err={np.linalg.norm(sim.body_pos('block')[:2] - self._target(sim)) * 100:.1f}cm"

    # ------------------------------------------------------------------ plan
    @staticmethod
    def _push_z(sim) -> float:
        """TCP height while pushing: the closed fingertips just above the table."""
        return TABLE_TOP_Z + max(tip_depth(sim), 0.008) + TIP_CLEARANCE

    def _push(self, sim, block_xy: np.ndarray, block_yaw: float):
        """Start and end TCP poses of a push moving the block from `block_xy` onto the target."""
        target = self._target(sim)
        z = self._push_z(sim)
        d = target - block_xy
        dist = float(np.linalg.norm(d))
        d = d / max(dist, 1e-9)
        heading = float(np.arctan2(d[1], d[0]))
        # Push with the fingers' broad side; `finger`: how far they reach ahead of the TCP.
        _, quat, finger = best_push_yaw(sim, heading, z_max=TABLE_TOP_Z + 2 * HALF - z)
        rel = heading - block_yaw
        reach = HALF * (abs(np.cos(rel)) + abs(np.sin(rel)))  # block extent along d
        block_back = 0.5 * (reach + HALF)  # it turns face-on while pushed
        start = block_xy - d * (reach + finger + 0.03)
        end = target - d * (block_back + finger - 0.004)
        return (Pose((start[0], start[1], z), quat), Pose((end[0], end[1], z), quat))

    def plan(self, sim) -> list:
        xy = sim.body_pos("block")[:2]
        start, end = self._push(sim, xy, quat_yaw(sim.body_quat("block")))
        memo: dict = {}

        def correction(s):
            """The correction push, planned once from the block's pose when its first step starts."""
            if "start" not in memo:
                bxy = s.body_pos("block")[:2]
                start, end = self._push(s, bxy, quat_yaw(s.body_quat("block")))
                memo.update(start=start, end=end, above=start.offset(dz=0.08))
                if np.linalg.norm(bxy - self._target(s)) < CORRECT_MIN or start.pos[0] > START_X_MAX + 0.04:
                    here = Pose(*s.tcp_pose())  # accurate enough (or out of reach): stay put
                    memo.update(start=here, end=here, above=here)
            return memo

        def retreat(s):
            p, q = s.tcp_pose()
            back = p[:2] - (self._target(s) - p[:2]) / max(np.linalg.norm(self._target(s) - p[:2]), 1e-9) * 0.01
            return Pose((back[0], back[1], self._push_z(s) + 0.06), q)

        return [
            Grip(1.0, 0.4, label="close"),
            MoveFree(start.offset(dz=0.08), label="above-start"),
            MoveLinear(start, speed=0.08, label="descend"),
            MoveLinear(end, speed=0.06, label="push", contact_ok=("block",)),
            MoveLinear(retreat, speed=0.08, label="retreat", contact_ok=("block",)),
            MoveFree(lambda s: correction(s)["above"], label="above-correction"),
            MoveLinear(lambda s: correction(s)["start"], speed=0.08, label="descend-correction"),
            MoveLinear(lambda s: correction(s)["end"], speed=0.05, label="push-correction", contact_ok=("block",)),
            MoveLinear(lambda s: Pose(*s.tcp_pose()).offset(dz=0.06), speed=0.08, label="lift-off",
                       contact_ok=("block",)),
        ]
