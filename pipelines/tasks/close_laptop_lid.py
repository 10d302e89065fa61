"""RLBench close_laptop_lid: push the open laptop lid shut.

Scene: a laptop (free body: base with keyboard and touchpad) whose lid is a child body on a hinge
(`laptop_hinge`, 0 = closed, positive opens), a friction hinge that holds the lid where it is left
(MuJoCo's dry friction is a soft constraint that lets a loaded joint creep; a stiff friction
constraint and some armature keep the creep of the open lid below 0.1 deg in 10 s).
The keyboard faces the robot; the variation sets the laptop's colour and size; the seed sets the
laptop's position, its yaw (+-20 deg about facing the robot) and the lid's opening (95-112 deg, so
the lid leans back past vertical). Success: the hinge angle is below 10 deg.

Plan: close the gripper, go behind the lid, push its top edge towards the robot following the lid's
arc, then press it down onto the keyboard.
"""

from __future__ import annotations

import numpy as np

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, down_quat
from pipelines.tasks.common import fmt, quat_yaw, tip_offset, twin_geom, visual_geom, yaw_quat

CLOSED_BELOW = np.deg2rad(10.0)  # success threshold of the hinge angle
OPEN_RANGE = (np.deg2rad(95.0), np.deg2rad(112.0))
X_RANGE = (-0.19, -0.13)  # laptop centre (the push points stay within every arm's reach)
Y_RANGE = (-0.10, 0.10)
YAW_RANGE = (-np.deg2rad(20.0), np.deg2rad(20.0))
BASE_T, LID_T = 0.016, 0.008  # thickness of base and lid (m)

LAPTOP_VARIATIONS = [
    {"colour": (0.72, 0.73, 0.76, 1), "depth": 0.17, "width": 0.24},  # silver
    {"colour": (0.12, 0.12, 0.13, 1), "depth": 0.18, "width": 0.26},  # black, larger
    {"colour": (0.9, 0.9, 0.9, 1), "depth": 0.16, "width": 0.22},  # white, smaller
    {"colour": (0.15, 0.35, 0.85, 1), "depth": 0.17, "width": 0.24},  # blue
    {"colour": (0.85, 0.15, 0.15, 1), "depth": 0.16, "width": 0.24},  # red
]


@register
class CloseLaptopLid(Task):
    name = "close_laptop_lid"
    description = "close the laptop lid: success when the lid's hinge angle is below 10 degrees"
    variations = LAPTOP_VARIATIONS
    objects = ("laptop", "laptop_lid")

    def mjcf(self, variation: int) -> str:
        p = self.params(variation)
        D, W = p["depth"], p["width"]
        base_phys = 'mass="1.2" friction="1 0.005 0.0001" condim="4"'
        lid_phys = 'mass="0.25" friction="0.8 0.005 0.0001" condim="4"'
        return f"""<mujoco>
  <asset>
    <material name="laptop_shell_mat" rgba="{fmt(p['colour'])}" specular="0.5" shininess="0.5"/>
    <material name="laptop_keys_mat" rgba="0.08 0.08 0.09 1" specular="0.1"/>
    <material name="laptop_pad_mat" rgba="0.3 0.3 0.32 1" specular="0.3"/>
    <material name="laptop_screen_mat" rgba="0.05 0.07 0.12 1" specular="0.8" shininess="0.9"/>
    <material name="laptop_logo_mat" rgba="0.95 0.95 0.97 1" emission="0.3"/>
  </asset>
  <worldbody>
    <body name="laptop" pos="-0.12 0 {TABLE_TOP_Z:g}">
      <freejoint name="laptop_joint"/>
      {twin_geom("laptop_base", "box", (D / 2, W / 2, BASE_T / 2), (0, 0, BASE_T / 2),
                 material="laptop_shell_mat", phys=base_phys)}
      {visual_geom("laptop_keys", "box", (D * 0.22, W * 0.42, 0.0006), (D * 0.12, 0, BASE_T),
                   material="laptop_keys_mat")}
      {visual_geom("laptop_pad", "box", (D * 0.12, W * 0.14, 0.0006), (-D * 0.3, 0, BASE_T),
                   material="laptop_pad_mat")}
      <body name="laptop_lid" pos="{D / 2:g} 0 {BASE_T:g}">
        <joint name="laptop_hinge" type="hinge" axis="0 1 0" range="0 2.1" damping="0.05"
               frictionloss="0.15" armature="0.02" solreffriction="0.004 1" solimpfriction="0.99 0.999 0.001"/>
        {twin_geom("laptop_lid_shell", "box", (D / 2, W / 2, LID_T / 2), (-D / 2, 0, LID_T / 2),
                   material="laptop_shell_mat", phys=lid_phys)}
        {visual_geom("laptop_screen", "box", (D / 2 - 0.012, W / 2 - 0.012, 0.0005), (-D / 2, 0, -0.0004),
                     material="laptop_screen_mat")}
        {visual_geom("laptop_logo", "cylinder", (0.018, 0.0005), (-D / 2, 0, LID_T + 0.0004),
                     material="laptop_logo_mat")}
      </body>
    </body>
  </worldbody>
</mujoco>"""

    def reset(self, sim, rng: np.random.Generator) -> None:
        x, y = rng.uniform(*X_RANGE), rng.uniform(*Y_RANGE)
        yaw = rng.uniform(*YAW_RANGE)
        angle = rng.uniform(*OPEN_RANGE)
        sim.set_free_body("laptop_joint", (x, y, TABLE_TOP_Z + 0.0005), yaw_quat(yaw))
        sim.set_joint_value("laptop_hinge", angle)

    def success(self, sim) -> bool:
        return bool(sim.joint_value("laptop_hinge") < CLOSED_BELOW)

    # ------------------------------------------------------------------ plan
    FINGER_HALF = 0.012  # m, half thickness of the closed fingers along the push direction
    EDGE_DROP = 0.015  # m the fingertips reach below the lid's top edge while it leans back
    EDGE_INSET = 0.025  # m from the top edge of the contact point once the lid leans forward

    def plan(self, sim) -> list:
        p = self.params(sim.scene.variation)
        L = p["depth"]
        j = sim.data.joint("laptop_hinge")
        hinge = j.xanchor.copy()
        R = sim.data.xmat[sim.body_id("laptop")].reshape(3, 3).copy()
        back, up = R[:, 0], np.array([0.0, 0.0, 1.0])
        q0 = sim.joint_value("laptop_hinge")
        yaw = quat_yaw(sim.body_quat("laptop"))
        quat = down_quat(sim, yaw)
        tip = tip_offset(sim, closed=True)
        w = self.FINGER_HALF

        def d(q):  # lid direction from the hinge (closed: towards the robot)
            return R @ np.array([-np.cos(q), 0.0, np.sin(q)])

        def n(q):  # lid's outer face normal
            return R @ np.array([np.sin(q), 0.0, np.cos(q)])

        def tcp(q: float, press: float = 0.0) -> np.ndarray:
            if q >= np.pi / 2:  # leaning back: the finger's front face pushes the top edge
                e = hinge + L * d(q) + LID_T * n(q)
                return e + w * back + (tip - self.EDGE_DROP) * up
            c = hinge + (L - self.EDGE_INSET) * d(q) + LID_T * n(q)
            return c + w * back + (tip - press) * up  # the fingertip's front corner pushes the face

        start = tcp(q0)
        qs = [q for q in np.linspace(q0, np.pi / 2, 3)[1:]] + [np.deg2rad(a) for a in (65, 40, 20, 8, 2)]
        steps = [
            Grip(1.0, 0.4, label="close gripper"),
            MoveFree(Pose(start + 0.05 * back + 0.10 * up, quat), label="above lid back"),
            MoveLinear(Pose(start + 0.03 * back, quat), speed=0.06, label="behind lid", contact_ok=("laptop",)),
        ]
        for q in qs:
            steps.append(MoveLinear(Pose(tcp(q), quat), speed=0.05, label="push lid", contact_ok=("laptop",)))
        steps += [
            MoveLinear(Pose(tcp(0.0, press=0.004), quat), speed=0.03, label="press", contact_ok=("laptop",)),
            Pause(0.3),
            MoveLinear(Pose(tcp(0.0) + 0.08 * up, quat), speed=0.06, label="retreat", contact_ok=("laptop",)),
        ]
        return steps
