"""robosuite's Stack: put cube A on top of cube B.

Mirrors `robosuite/environments/manipulation/stack.py` of robosuite 1.5.2:

- objects (`Stack._load_model`, l. 357-370): `BoxObject(name="cubeA", size 0.02 m, rgba [1, 0, 0, 1],
  material=redwood)` and `BoxObject(name="cubeB", size 0.025 m, rgba [0, 1, 0, 1],
  material=greenwood)` (fixed half-sizes); the variation picks the two wood textures (robosuite's
  own pair first).
- placement (l. 377-388): `UniformRandomSampler(mujoco_objects=[cubeA, cubeB], x_range=[-0.08, 0.08],
  y_range=[-0.08, 0.08], rotation=None, ensure_valid_placement=True, reference_pos=table_offset,
  z_offset=0.01)`: cube A first (x, y, yaw), then cube B, its x, y re-drawn until the horizontal radii
  do not overlap (`norm(dxy) > rA + rB`), then its yaw in [0, 2 pi); bottoms 1 cm above the table.
- success (`Stack._check_success`, l. 485-493, via `staged_rewards`, l. 268-312): `r_stack > 0`, i.e.
  cube A not grasped (`_check_grasp`: a geom of both finger-pad groups touching cube A), cube A
  lifted (`cubeA_height > table_height + 0.04`, so `r_lift > 0`) and cube A touching cube B
  (`check_contact(cubeA, cubeB)`). `staged_rewards` is reproduced with robosuite's constants.
"""

from __future__ import annotations

import numpy as np

from pipelines.planner.plan import Grip, MoveLinear, Pause, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task
from pipelines.tasks.common import (pick_steps, rs_box, rs_check_grasp, rs_contact, rs_contact_geoms,
                                    rs_snippet, yaw_quat)

A_HALF, B_HALF = 0.02, 0.025  # robosuite Stack: cubeA size 0.02, cubeB size 0.025 (half-sizes)

STACK_VARIATIONS = [
    {"texture_a": "WoodRed", "texture_b": "WoodGreen"},  # robosuite's look
    {"texture_a": "WoodBlue", "texture_b": "WoodLight"},
    {"texture_a": "WoodGreen", "texture_b": "WoodRed"},
    {"texture_a": "WoodDark", "texture_b": "WoodBlue"},
    {"texture_a": "WoodLight", "texture_b": "WoodDark"},
]


@register
class Stack(Task):
    """robosuite Stack (see the module docstring for the mirrored source)."""

    name = "stack"
    origin = "robosuite"
    description = ("stack cube A on cube B: success when cube A is more than 4 cm above the table, touches "
                   "cube B and is not grasped")
    variations = STACK_VARIATIONS
    objects = ("cubeA_main", "cubeB_main")

    X_RANGE = (-0.08, 0.08)
    Y_RANGE = (-0.08, 0.08)
    Z_OFFSET = 0.01
    SUCCESS_MARGIN = 0.04

    def mjcf(self, variation: int) -> str:
        p = self.params(variation)
        a = rs_box("cubeA", (A_HALF,) * 3, (1, 0, 0, 1), p["texture_a"])
        b = rs_box("cubeB", (B_HALF,) * 3, (0, 1, 0, 1), p["texture_b"])
        return rs_snippet(a, b)

    def reset(self, sim, rng: np.random.Generator) -> None:
        # UniformRandomSampler.sample over [cubeA, cubeB]: x, y (rejection vs placed objects), then quat.
        r_a, r_b = np.hypot(A_HALF, A_HALF), np.hypot(B_HALF, B_HALF)  # BoxObject.horizontal_radius
        xa, ya = rng.uniform(*self.X_RANGE), rng.uniform(*self.Y_RANGE)
        yaw_a = rng.uniform(0.0, 2 * np.pi)
        for _ in range(5000):
            xb, yb = rng.uniform(*self.X_RANGE), rng.uniform(*self.Y_RANGE)
            if np.hypot(xb - xa, yb - ya) > r_a + r_b:
                break
        else:  # pragma: no cover - the ranges always admit a placement
            raise RuntimeError("cannot place cubeB")
        yaw_b = rng.uniform(0.0, 2 * np.pi)
        sim.set_free_body("cubeA_joint0", (xa, ya, TABLE_TOP_Z + self.Z_OFFSET + A_HALF), yaw_quat(yaw_a))
        sim.set_free_body("cubeB_joint0", (xb, yb, TABLE_TOP_Z + self.Z_OFFSET + B_HALF), yaw_quat(yaw_b))

    def staged_rewards(self, sim) -> tuple[float, float, float]:
        """robosuite's `Stack.staged_rewards` (reach-grasp, lift-align, stack), same constants."""
        a_geoms, b_geoms = rs_contact_geoms(sim, "cubeA_main"), rs_contact_geoms(sim, "cubeB_main")
        pa, pb = sim.body_pos("cubeA_main"), sim.body_pos("cubeB_main")
        dist = float(np.linalg.norm(sim.tcp_pose()[0] - pa))
        r_reach = (1 - np.tanh(10.0 * dist)) * 0.25
        grasping_a = rs_check_grasp(sim, a_geoms)
        if grasping_a:
            r_reach += 0.25
        lifted = pa[2] > TABLE_TOP_Z + self.SUCCESS_MARGIN
        r_lift = 1.0 if lifted else 0.0
        if lifted:
            r_lift += 0.5 * (1 - np.tanh(np.linalg.norm(pa[:2] - pb[:2])))
        r_stack = 0.0
        if not grasping_a and r_lift > 0 and rs_contact(sim, a_geoms, b_geoms):
            r_stack = 2.0
        return r_reach, r_lift, r_stack

    def success(self, sim) -> bool:
        # Stack._check_success: r_stack > 0
        return self.staged_rewards(sim)[2] > 0

    def plan(self, sim) -> list:
        steps = pick_steps(sim, "cubeA_main", lift_to=0.14, avoid=("cubeB_main",))

        def above_b(sim, dz):
            # move the TCP so that cube A's centre (wherever it sits in the grasp) lands over B's
            pb, pa = sim.body_pos("cubeB_main"), sim.body_pos("cubeA_main")
            tcp, quat = sim.tcp_pose()
            goal_a = np.r_[pb[:2], pb[2] + B_HALF + A_HALF + dz]
            return Pose(tcp + goal_a - pa, quat)

        steps += [
            MoveLinear(lambda s: above_b(s, 0.07), speed=0.10, label="over B", contact_ok=("cubeA_main",)),
            MoveLinear(lambda s: above_b(s, 0.008), speed=0.04, label="lower",
                       contact_ok=("cubeA_main", "cubeB_main")),
            Grip(0.0, 0.6, label="release"),
            MoveLinear(lambda s: Pose(s.tcp_pose()[0] + np.array([0, 0, 0.08]), s.tcp_pose()[1]), speed=0.08,
                       label="retreat", contact_ok=("cubeA_main", "cubeB_main")),
            Pause(0.3),
        ]
        return steps

