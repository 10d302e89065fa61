"""RLBench put_rubbish_in_bin: drop the crumpled paper into the bin.

Scene: an open-top bin (a fixed body: floor and four walls), a crumpled paper ball (free body
`rubbish`, a cluster of spheres) and two tomatoes as distractors (free bodies). The variation sets
where the bin stands and its colour; the seed places the rubbish and the distractors (uniform
positions within every arm's reach, clear of the bin and of each other) and the rubbish's
orientation. Success: the rubbish's centre is inside the bin's inner volume (between its walls,
below their top) and the rubbish is not held.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, grasp_pose
from pipelines.tasks.common import clear_yaw, fmt, sample_reachable, tip_offset, twin_geom

BIN_IN, BIN_H, BIN_T = 0.075, 0.10, 0.006  # inner half width, wall height, wall thickness (m)
TOMATO_R = 0.024
X_RANGE, Y_RANGE = (-0.17, 0.10), (-0.24, 0.24)
CLEAR_BIN = 0.05  # m between an object and the bin's outer walls
MIN_SEPARATION = 0.085  # m between object centres

BIN_VARIATIONS = [
    {"bin_xy": (0.0, 0.16), "bin_colour": (0.25, 0.27, 0.3, 1), "yaw": 0.0},
    {"bin_xy": (0.0, -0.16), "bin_colour": (0.15, 0.45, 0.25, 1), "yaw": 0.3},
    {"bin_xy": (-0.14, 0.18), "bin_colour": (0.15, 0.3, 0.7, 1), "yaw": -0.4},
    {"bin_xy": (-0.14, -0.18), "bin_colour": (0.6, 0.6, 0.62, 1), "yaw": 0.5},
    {"bin_xy": (0.04, 0.0), "bin_colour": (0.7, 0.55, 0.2, 1), "yaw": 0.785398},
]

# The paper ball: a flattened core and crumpled facets (boxes at odd angles), in the ball's frame:
# (position, euler xyz in rad, half sizes), all in m. The facets keep it from rolling.
_CORE = (0.020, 0.018, 0.014)
_FACETS = [
    ((0.008, 0.004, 0.002), (0.4, 0.7, 0.2), (0.011, 0.010, 0.008)),
    ((-0.007, 0.006, -0.001), (-0.5, 0.3, 0.9), (0.010, 0.011, 0.008)),
    ((-0.003, -0.008, 0.003), (0.8, -0.4, -0.6), (0.011, 0.009, 0.008)),
    ((0.002, 0.001, -0.005), (0.2, 0.9, -0.3), (0.010, 0.010, 0.007)),
]


def _facet_corners() -> np.ndarray:
    """Corners of the facets and extreme points of the core, in the ball's frame (for its size)."""
    pts = [np.diag(_CORE), -np.diag(_CORE)]
    signs = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T
    for pos, euler, half in _FACETS:
        pts.append(Rotation.from_euler("xyz", euler).apply(signs * np.asarray(half)) + np.asarray(pos))
    return np.concatenate(pts)


RUBBISH_BOTTOM = float(-_facet_corners()[:, 2].min())  # m from the ball's origin down to its lowest point


@register
class PutRubbishInBin(Task):
    name = "put_rubbish_in_bin"
    description = ("put the rubbish in the bin: success when the crumpled paper's centre is inside the bin "
                   "(between its walls, below their top) and it is not held")
    variations = BIN_VARIATIONS
    objects = ("rubbish", "tomato1", "tomato2")

    def mjcf(self, variation: int) -> str:
        p = self.params(variation)
        bx, by = p["bin_xy"]
        o = BIN_IN + BIN_T / 2
        wall_phys = 'friction="0.6 0.005 0.0001"'
        walls = "".join(
            twin_geom(f"bin_wall{k}", "box", size, pos, material="bin_mat", phys=wall_phys)
            for k, (size, pos) in enumerate([
                ((BIN_T / 2, BIN_IN + BIN_T, BIN_H / 2), (o, 0, BIN_H / 2)),
                ((BIN_T / 2, BIN_IN + BIN_T, BIN_H / 2), (-o, 0, BIN_H / 2)),
                ((BIN_IN, BIN_T / 2, BIN_H / 2), (0, o, BIN_H / 2)),
                ((BIN_IN, BIN_T / 2, BIN_H / 2), (0, -o, BIN_H / 2)),
            ])
        )
        phys = 'mass="0.004" friction="1.2 0.01 0.0002" condim="4"'
        bumps = "".join(
            twin_geom(f"rubbish_facet{k}", "box", half, pos, material="rubbish_mat", phys=phys,
                      quat=np.roll(Rotation.from_euler("xyz", euler).as_quat(), 1))
            for k, (pos, euler, half) in enumerate(_FACETS)
        )
        tomatoes = "".join(f"""
    <body name="tomato{k}" pos="{-0.1 + 0.1 * k:g} -0.1 {TABLE_TOP_Z + TOMATO_R:g}">
      <freejoint name="tomato{k}_joint"/>
      {twin_geom(f"tomato{k}_fruit", "ellipsoid", (TOMATO_R, TOMATO_R, TOMATO_R * 0.85), material="tomato_mat",
                 phys='mass="0.08" friction="1 0.01 0.001" condim="4"')}
      {twin_geom(f"tomato{k}_stem", "cylinder", (0.006, 0.003), (0, 0, TOMATO_R * 0.85), material="stem_mat",
                 phys='mass="0.001"')}
    </body>""" for k in (1, 2))
        return f"""<mujoco>
  <asset>
    <material name="bin_mat" rgba="{fmt(p['bin_colour'])}" specular="0.3" shininess="0.3"/>
    <material name="rubbish_mat" rgba="0.92 0.92 0.88 1" specular="0.05"/>
    <material name="tomato_mat" rgba="0.85 0.12 0.08 1" specular="0.5" shininess="0.6"/>
    <material name="stem_mat" rgba="0.2 0.5 0.15 1"/>
  </asset>
  <worldbody>
    <body name="bin" pos="{bx:g} {by:g} {TABLE_TOP_Z:g}" euler="0 0 {p['yaw']:g}">
      {twin_geom("bin_floor", "box", (BIN_IN + BIN_T, BIN_IN + BIN_T, BIN_T / 2), (0, 0, BIN_T / 2),
                 material="bin_mat", phys=wall_phys)}
      {walls}
      <site name="bin_centre" pos="0 0 {BIN_T:g}" size="0.005" rgba="0 0 1 0"/>
    </body>
    <body name="rubbish" pos="0.05 0 {TABLE_TOP_Z + RUBBISH_BOTTOM + 0.001:g}">
      <freejoint name="rubbish_joint"/>
      {twin_geom("rubbish_core", "ellipsoid", _CORE, material="rubbish_mat", phys=phys)}
      {bumps}
    </body>{tomatoes}
  </worldbody>
</mujoco>"""

    # ------------------------------------------------------------------ state
    def _bin(self, sim):
        p = self.params(sim.scene.variation)
        return np.asarray(p["bin_xy"], float), float(p["yaw"])

    def _clear_of_bin(self, sim, xy, radius) -> bool:
        c, yaw = self._bin(sim)
        local = Rotation.from_euler("z", -yaw).apply(np.r_[xy - c, 0.0])[:2]
        return bool(np.abs(local).max() > BIN_IN + BIN_T + CLEAR_BIN + radius)

    def reset(self, sim, rng: np.random.Generator) -> None:
        placed: list[np.ndarray] = []
        for _ in range(3):
            for _ in range(10000):
                xy = sample_reachable(rng, X_RANGE, Y_RANGE)
                if self._clear_of_bin(sim, xy, 0.03) and all(np.linalg.norm(xy - q) >= MIN_SEPARATION for q in placed):
                    break
            else:  # pragma: no cover - the ranges always admit a placement
                raise RuntimeError("cannot place the rubbish and the distractors")
            placed.append(xy)
        q = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_quat()
        r, t1, t2 = placed
        sim.set_free_body("rubbish_joint", (r[0], r[1], TABLE_TOP_Z + RUBBISH_BOTTOM + 0.0005),
                          (q[3], q[0], q[1], q[2]))
        for k, t in ((1, t1), (2, t2)):
            sim.set_free_body(f"tomato{k}_joint", (t[0], t[1], TABLE_TOP_Z + TOMATO_R * 0.85 + 0.001))

    def success(self, sim) -> bool:
        c, yaw = self._bin(sim)
        pos = sim.body_pos("rubbish")
        local = Rotation.from_euler("z", -yaw).apply(np.r_[pos[:2] - c, 0.0])[:2]
        inside = np.abs(local).max() < BIN_IN and TABLE_TOP_Z + BIN_T < pos[2] < TABLE_TOP_Z + BIN_H
        return bool(inside and not sim.is_grasping("rubbish"))

    # ------------------------------------------------------------------ plan
    def plan(self, sim) -> list:
        pos = sim.body_pos("rubbish")
        grasp_z = max(pos[2], TABLE_TOP_Z + tip_offset(sim, closed=False) + 0.006)
        # any yaw grasps the paper ball: keep the open fingers away from the tomatoes
        yaw = clear_yaw(sim, pos, np.linspace(-np.pi / 2, np.pi / 2, 12, endpoint=False), ("tomato1", "tomato2"))
        grasp = grasp_pose(sim, (pos[0], pos[1], grasp_z), yaw)
        c, _ = self._bin(sim)
        carry_z = TABLE_TOP_Z + BIN_H + 0.12
        drop = Pose((c[0], c[1], TABLE_TOP_Z + BIN_H + 0.06), grasp.quat)
        return [
            Grip(0.0, 0.3, label="open"),
            MoveFree(grasp.offset(dz=0.10), label="pre-grasp"),
            MoveLinear(grasp, speed=0.06, label="descend", contact_ok=("rubbish",)),
            Grip(1.0, 0.8, expect="rubbish", label="grasp rubbish"),
            MoveLinear(Pose((grasp.pos[0], grasp.pos[1], carry_z), grasp.quat), speed=0.08, label="lift",
                       contact_ok=("rubbish",)),
            MoveLinear(Pose((c[0], c[1], carry_z), drop.quat), speed=0.10, label="over bin",
                       contact_ok=("rubbish",)),
            MoveLinear(drop, speed=0.05, label="lower", contact_ok=("rubbish",)),
            Grip(0.0, 0.6, label="release"),
            MoveLinear(drop.offset(dz=0.08), speed=0.08, label="retreat", contact_ok=("rubbish",)),
            Pause(0.5),
        ]
