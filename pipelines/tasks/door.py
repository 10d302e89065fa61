"""robosuite's Door: turn the handle and pull the door open.

Mirrors `robosuite/environments/manipulation/door.py` of robosuite 1.5.2:

- object (`Door._load_model`, l. 295): `DoorObject(name="Door", friction=0.0, damping=0.1,
  lock=use_latch)`, robosuite's own model (`models/assets/objects/door_lock.xml`, or `door.xml`
  without the latch): a frame of two posts, a panel on a hinge (`Door_hinge`, range [0, 0.4] rad)
  and a lever handle on a spring-loaded latch joint (`Door_latch_joint`, stiffness 1, range
  +-1.57 rad) whose latch tip catches behind the frame post until the lever is turned by ~1.3 rad.
- placement (l. 307-318): `UniformRandomSampler(x_range=[0.07, 0.09], y_range=[-0.01, 0.01],
  rotation=(-pi/2 - 0.25, -pi/2), rotation_axis="z", reference_pos=table_offset)` with
  `table_offset = (-0.2, -0.35, 0.8)` (l. 177); the door's bottom on the table (z = 0.8 + 0.3).
  robosuite moves the door's fixed root body (`model.body_pos/quat`, `Door._reset_internal`,
  l. 407-423). We keep the same pose relative to the robot base (robosuite's base is at x = -0.56
  for its 0.8 m table, ours at -0.61, so the reference is (-0.25, -0.35, 0.8)), and the root body
  is a mocap body, so the seed sets its pose in the simulator state (`mocap_pos/quat`, part of
  MuJoCo's integration state) and one compiled model serves every seed.
- success (`Door._check_success`, l. 425-433): `hinge_qpos > 0.3`.

Variations: robosuite's `use_latch` (True, robosuite's default, or False) and the panel's wood.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
from scipy.spatial.transform import Rotation

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, down_quat
from pipelines.tasks.common import hide_collision_geoms, rs_import, yaw_quat

ROBOSUITE_BASE_X = -0.56  # robot base x in robosuite's Door (table length 0.8)
OUR_BASE_X = -0.61  # robot base x in our scenes (table length 0.9)
REFERENCE = np.array([-0.2 + (OUR_BASE_X - ROBOSUITE_BASE_X), -0.35, TABLE_TOP_Z])
BOTTOM_OFFSET = -0.3  # DoorObject bottom_site z

DOOR_VARIATIONS = [
    {"latch": True, "panel": "MatDarkWood"},  # robosuite's default
    {"latch": True, "panel": "MatLightWood"},
    {"latch": False, "panel": "MatDarkWood"},
    {"latch": False, "panel": "MatLightWood"},
]


@register
class Door(Task):
    """robosuite Door (see the module docstring for the mirrored source)."""

    name = "door"
    origin = "robosuite"
    description = "open the door: success when the door hinge angle exceeds 0.3 rad"
    variations = DOOR_VARIATIONS
    objects = ("Door_main", "Door_door", "Door_latch")

    X_RANGE = (0.07, 0.09)
    Y_RANGE = (-0.01, 0.01)
    ROTATION = (-np.pi / 2 - 0.25, -np.pi / 2)
    SUCCESS_ANGLE = 0.3  # Door._check_success: hinge_qpos > 0.3

    def mjcf(self, variation: int) -> str:
        p = self.params(variation)
        objects, _ = rs_import()
        door = objects.DoorObject(name="Door", friction=0.0, damping=0.1, lock=p["latch"])
        root = ET.Element("mujoco")
        asset = ET.SubElement(root, "asset")
        for child in door.asset:
            asset.append(child)
        body = hide_collision_geoms(door.get_obj())
        body.set("mocap", "true")
        # default pose: the middle of the sampling ranges
        body.set("pos", " ".join(f"{v:g}" for v in self._pose(0.5, 0.5, 0.5)[0]))
        body.set("quat", " ".join(f"{v:g}" for v in self._pose(0.5, 0.5, 0.5)[1]))
        for g in body.iter("geom"):  # the panel's visible geom (door_lock.xml has a visual twin, door.xml not)
            if g.get("material") == "Door_MatDarkWood":
                g.set("material", f"Door_{p['panel']}")
        ET.SubElement(root, "worldbody").append(body)
        return ET.tostring(root, encoding="unicode")

    def _pose(self, ux: float, uy: float, ur: float):
        x = REFERENCE[0] + self.X_RANGE[0] + ux * (self.X_RANGE[1] - self.X_RANGE[0])
        y = REFERENCE[1] + self.Y_RANGE[0] + uy * (self.Y_RANGE[1] - self.Y_RANGE[0])
        rot = self.ROTATION[0] + ur * (self.ROTATION[1] - self.ROTATION[0])
        return np.array([x, y, REFERENCE[2] - BOTTOM_OFFSET]), yaw_quat(rot)

    def reset(self, sim, rng: np.random.Generator) -> None:
        # UniformRandomSampler.sample: x, y, then the rotation about z.
        u = rng.uniform(0.0, 1.0, size=3)
        pos, quat = self._pose(*u)
        mid = sim.model.body_mocapid[sim.body_id("Door_main")]
        sim.data.mocap_pos[mid] = pos
        sim.data.mocap_quat[mid] = quat
        sim.set_joint_value("Door_hinge", 0.0)
        if self.params(sim.scene.variation)["latch"]:
            sim.set_joint_value("Door_latch_joint", 0.0)

    def success(self, sim) -> bool:
        return bool(sim.joint_value("Door_hinge") > self.SUCCESS_ANGLE)

    # ------------------------------------------------------------------ plan
    GRASP_RADIUS = 0.10  # m from the latch axis along the lever (the lever ends at 0.15)
    LATCH_TURN = 1.45  # rad the lever is turned (the latch tip clears the frame post beyond ~1.3)
    OPEN_TO = 0.38  # rad of hinge opening pulled (limit 0.4; success beyond 0.3)
    PRE_GRASP = 0.08  # m in front of the lever

    def grasp_frame(self, sim) -> tuple[np.ndarray, np.ndarray]:
        """TCP position and rotation grasping the lever from the front: approach along the door's
        inward normal, fingers closing across the lever's height."""
        lid = sim.body_id("Door_latch")
        R_l = sim.data.xmat[lid].reshape(3, 3)
        p = sim.data.xpos[lid] + R_l @ np.array([self.GRASP_RADIUS, -0.10, 0.0])
        n = -R_l[:, 1]  # outward door normal (towards the lever and the robot)
        psi = np.arctan2(-n[0], n[1])
        R0 = Rotation.from_quat(np.roll(down_quat(sim, 0.0), -1))
        R = Rotation.from_euler("z", psi) * Rotation.from_euler("x", -np.pi / 2) * R0
        return p, R.as_matrix()

    def plan(self, sim) -> list:
        """Grasp the lever from the front, turn it (latch variations) by rotating the grasp about the
        latch axis, pull the door open by rotating it about the hinge axis (chords of both arcs),
        let the lever back, release and back off. Axes are read from the simulator."""
        p0, R0 = self.grasp_frame(sim)
        n = -sim.data.xmat[sim.body_id("Door_latch")].reshape(3, 3)[:, 1]
        j = sim.data.joint("Door_hinge")
        hinge = (j.xanchor.copy(), j.xaxis.copy())
        latch = None
        if self.params(sim.scene.variation)["latch"]:
            j = sim.data.joint("Door_latch_joint")
            latch = (j.xanchor.copy(), j.xaxis.copy())

        def pose(theta: float, phi: float, back: float = 0.0) -> Pose:
            """The grasp with the lever turned by `theta`, the door opened by `phi` (rad), backed off
            `back` m along the door's outward normal."""
            p, R = p0 + back * n, Rotation.from_matrix(R0)
            if latch is not None and theta:
                r = Rotation.from_rotvec(latch[1] * theta)
                p, R = latch[0] + r.apply(p - latch[0]), r * R
            if phi:
                r = Rotation.from_rotvec(hinge[1] * phi)
                p, R = hinge[0] + r.apply(p - hinge[0]), r * R
            q = R.as_quat()
            return Pose(p, (q[3], q[0], q[1], q[2]))

        ok = ("Door_main",)
        steps = [
            Grip(0.0, 0.3, label="open"),
            MoveFree(pose(0.0, 0.0, self.PRE_GRASP), label="pre-grasp"),
            MoveLinear(pose(0.0, 0.0), speed=0.08, label="reach lever", contact_ok=ok),
            Grip(1.0, 0.8, expect="Door_latch", label="grasp lever"),
        ]
        theta = 0.0
        if latch is not None:
            for theta in np.linspace(0.0, self.LATCH_TURN, 4)[1:]:  # chords of the lever's arc
                steps.append(MoveLinear(pose(theta, 0.0), speed=0.06, label="turn lever", contact_ok=ok))
        for phi in np.linspace(0.0, self.OPEN_TO, 4)[1:]:  # chords of the door's arc
            steps.append(MoveLinear(pose(theta, phi), speed=0.06, label="pull door", contact_ok=ok))
        if latch is not None:
            # let the lever back up while holding it, so releasing it does not jolt the door
            steps.append(MoveLinear(pose(0.0, self.OPEN_TO), speed=0.06, label="lever back", contact_ok=ok))
            theta = 0.0
        steps += [
            Grip(0.0, 0.6, label="release"),
            MoveLinear(pose(theta, self.OPEN_TO, self.PRE_GRASP), speed=0.10, label="retreat", contact_ok=ok),
            Pause(0.3),
        ]
        return steps
