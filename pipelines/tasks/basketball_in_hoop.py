"""RLBench basketball_in_hoop: put the ball through the hoop.

Scene: a ball (free body) on the table and a fixed basketball stand: base, pole, backboard facing
the robot, a ring, and a net under the ring that catches the ball. Variations fix the ball colour,
the stand's position and the ring height; the seed places the ball (uniform, at least 18 cm from the
ring and the stand).
Success: the ball's centre is inside the net: horizontally within the ring, below the rim.
"""

from __future__ import annotations

import numpy as np

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, down_quat, grasp_pose, rgba
from pipelines.tasks.common import twin_geom

BALL_R = 0.024  # m
RING_R = 0.055  # m, ring radius (to the centre of its tube)
RING_TUBE = 0.004  # m, tube radius
NET_DEPTH = 0.10  # m from the rim to the net's floor
RING_SEGMENTS = 16
NET_SEGMENTS = 12
BOARD_GAP = 0.012  # m between the ring and the backboard


def ring_centre_offset() -> float:
    """x offset (m, hoop frame) of the ring centre from the pole: the ring hangs in front of it."""
    return -(0.012 + 0.005 + BOARD_GAP + RING_R)


@register
class BasketballInHoop(Task):
    name = "basketball_in_hoop"
    description = (
        "put the ball in the hoop: success when the ball's centre is inside the net, horizontally "
        "within the ring and below the rim"
    )
    variations = [
        {"colour": "orange", "stand": (0.15, 0.12), "ring_height": 0.20},
        {"colour": "red", "stand": (0.15, -0.12), "ring_height": 0.20},
        {"colour": "blue", "stand": (0.16, 0.0), "ring_height": 0.22},
        {"colour": "yellow", "stand": (0.14, 0.08), "ring_height": 0.18},
        {"colour": "purple", "stand": (0.14, -0.06), "ring_height": 0.21},
    ]
    objects = ("ball", "hoop")

    def _ring_centre(self, variation: int) -> np.ndarray:
        p = self.params(variation)
        sx, sy = p["stand"]
        return np.array([sx + ring_centre_offset(), sy, TABLE_TOP_Z + p["ring_height"]])

    def mjcf(self, variation: int) -> str:
        p = self.params(variation)
        sx, sy = p["stand"]
        h = p["ring_height"]
        cx = ring_centre_offset()
        metal = 'friction="1 0.005 0.0001"'
        parts = [
            twin_geom("hoop_base", "box", (0.06, 0.07, 0.006), (0.0, 0, 0.006), material="hoop_frame_mat", phys=metal),
            twin_geom("hoop_pole", "cylinder", (0.012, (h + 0.1) / 2), (0, 0, (h + 0.1) / 2), material="hoop_frame_mat",
                      phys=metal),
            twin_geom("hoop_board", "box", (0.005, 0.10, 0.065), (-0.012 - 0.005, 0, h + 0.05),
                      material="hoop_board_mat", phys=metal),
            twin_geom("hoop_bracket", "box", (BOARD_GAP / 2 + 0.004, 0.01, 0.003),
                      (-0.017 - BOARD_GAP / 2 - 0.004, 0, h), material="hoop_ring_mat", phys=metal),
        ]
        # The ring: capsules around a circle.
        seg = 2 * np.pi * RING_R / RING_SEGMENTS
        for k in range(RING_SEGMENTS):
            a = 2 * np.pi * (k + 0.5) / RING_SEGMENTS
            parts.append(twin_geom(
                f"hoop_ring{k}", "capsule", (RING_TUBE, seg / 2), (cx + RING_R * np.cos(a), RING_R * np.sin(a), h),
                material="hoop_ring_mat", phys=metal, extra=f'zaxis="{-np.sin(a):.6f} {np.cos(a):.6f} 0"',
            ))
        # The net: a basket of thin walls under the ring, with a floor.
        net_r = RING_R - RING_TUBE
        half_w = net_r * np.tan(np.pi / NET_SEGMENTS) + 0.001
        for k in range(NET_SEGMENTS):
            a = 2 * np.pi * k / NET_SEGMENTS
            parts.append(twin_geom(
                f"hoop_net{k}", "box", (0.0015, half_w, NET_DEPTH / 2),
                (cx + net_r * np.cos(a), net_r * np.sin(a), h - NET_DEPTH / 2), material="hoop_net_mat",
                phys='friction="0.8 0.005 0.0001" solref="0.02 1"', extra=f'euler="0 0 {a:.6f}"',
            ))
        parts.append(twin_geom("hoop_net_floor", "cylinder", (net_r, 0.002), (cx, 0, h - NET_DEPTH),
                               material="hoop_net_mat", phys='friction="1 0.005 0.0001" solref="0.02 1"'))
        body = "\n      ".join(parts)
        return f"""<mujoco>
  <asset>
    <material name="ball_mat" rgba="{rgba(p['colour'])}" specular="0.3" shininess="0.3"/>
    <material name="hoop_frame_mat" rgba="0.3 0.3 0.32 1" specular="0.4"/>
    <material name="hoop_board_mat" rgba="0.95 0.95 0.95 1" specular="0.3"/>
    <material name="hoop_ring_mat" rgba="0.9 0.35 0.1 1" specular="0.6" shininess="0.5"/>
    <material name="hoop_net_mat" rgba="1 1 1 0.45" specular="0"/>
  </asset>
  <worldbody>
    <body name="hoop" pos="{sx} {sy} {TABLE_TOP_Z}">
      {body}
      <site name="hoop_centre" pos="{cx} 0 {h}" size="0.005" group="3"/>
    </body>
    <body name="ball" pos="-0.05 0 {TABLE_TOP_Z + BALL_R}">
      <freejoint name="ball_joint"/>
      {twin_geom("ball_geom", "sphere", (BALL_R,), material="ball_mat",
            phys='mass="0.04" friction="1.2 0.01 0.0005" condim="6"')}
    </body>
  </worldbody>
</mujoco>"""

    def reset(self, sim, rng: np.random.Generator) -> None:
        ring = self._ring_centre(sim.scene.variation)[:2]
        stand = np.asarray(self.params(sim.scene.variation)["stand"], dtype=float)
        while True:
            xy = np.array([rng.uniform(-0.15, 0.05), rng.uniform(-0.22, 0.22)])
            if np.linalg.norm(xy - ring) >= 0.18 and np.linalg.norm(xy - stand) >= 0.18:
                break
        sim.set_free_body("ball_joint", (xy[0], xy[1], TABLE_TOP_Z + BALL_R))

    def success(self, sim) -> bool:
        ring = self._ring_centre(sim.scene.variation)
        ball = sim.body_pos("ball")
        inside = np.linalg.norm(ball[:2] - ring[:2]) < RING_R - RING_TUBE
        below_rim = ring[2] - NET_DEPTH - 0.01 < ball[2] < ring[2] - 0.01
        return bool(inside and below_rim)

    def debug(self, sim) -> str:
        ring = self._ring_centre(sim.scene.variation)
        ball = sim.body_pos("ball")
        return f"ball-ring dxy={np.linalg.norm(ball[:2] - ring[:2]) * 100:.1f}cm dz={(ball[2] - ring[2]) * 100:.1f}cm"

    def plan(self, sim) -> list:
        ball = sim.body_pos("ball")
        ring = self._ring_centre(sim.scene.variation)
        quat = down_quat(sim, 0.0)
        grasp = grasp_pose(sim, ball, 0.0)
        carry_z = ring[2] + BALL_R + 0.06  # ball bottom 6 cm above the rim while carried
        drop = Pose((ring[0], ring[1], ring[2] + BALL_R + 0.02), quat)
        return [
            Grip(0.0, 0.3, label="open"),
            MoveFree(grasp.offset(dz=0.10), label="above-ball"),
            MoveLinear(grasp, speed=0.06, label="descend", contact_ok=("ball",)),
            Grip(1.0, 0.8, expect="ball", label="grasp"),
            MoveLinear(Pose((ball[0], ball[1], carry_z), quat), speed=0.14, label="lift", contact_ok=("ball",)),
            MoveLinear(Pose((ring[0], ring[1], carry_z), quat), speed=0.14, label="carry", contact_ok=("ball",)),
            MoveLinear(drop, speed=0.04, label="lower", contact_ok=("ball",)),
            Grip(0.0, 0.5, label="release"),
            Pause(0.8, label="drop"),
            MoveLinear(drop.offset(dx=-0.06, dz=0.04), speed=0.08, label="withdraw"),
        ]
