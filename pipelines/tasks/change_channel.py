"""RLBench change_channel: press the remote's channel-up (or channel-down) button.

Scene: a TV remote (free body `remote`) lying on the table with two channel buttons (child bodies on
vertical slide joints `remote_up_joint` / `remote_down_joint`, 5 mm of travel) among decorative
keys, and a TV on a stand at the back of the table (a fixed prop) whose screen shows the requested
step ("+" or "-", as marked on the buttons). The channel buttons are snap-action (bistable) push
buttons: an over-centre spring -- a compressed tendon spring from the button to an anchor beside it
at mid-travel -- holds a button up until it is pushed past mid-travel and then snaps it down and
holds it there, so a press stays in the simulator state. The variation sets which button is the
target and the remote's colour; the seed sets the remote's position and yaw. Success: the target
button is pressed more than 3 mm and the other one is not.
"""

from __future__ import annotations

import numpy as np

from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause, Pose
from pipelines.scene import TABLE_TOP_Z
from pipelines.tasks import register
from pipelines.tasks.base import Task, down_quat, symmetric_yaw
from pipelines.tasks.common import fmt, quat_yaw, sample_reachable, tip_offset, twin_geom, visual_geom, yaw_quat

REMOTE = (0.085, 0.026, 0.009)  # half sizes (m)
BUTTON_R, BUTTON_UP, TRAVEL = 0.0095, 0.005, 0.005  # radius, height above the remote top, travel (m)
BUTTON_X = {"up": 0.036, "down": -0.010}  # button centres along the remote (m, local x)
PRESSED = 0.003  # m of travel that counts as pressed
# Snap action: a compressed spring (tendon of rest length SNAP_L0) from the button to an anchor SNAP_DX
# to the side at mid-travel pushes the button away from mid-travel, to whichever end it is nearer.
SNAP_K, SNAP_L0, SNAP_DX = 1000.0, 0.0065, 0.005
X_RANGE, Y_RANGE = (-0.16, 0.10), (-0.20, 0.20)
TV_POS = (0.33, 0.30)

CHANNEL_VARIATIONS = [
    {"target": "up", "remote": (0.1, 0.1, 0.11, 1)},
    {"target": "down", "remote": (0.1, 0.1, 0.11, 1)},
    {"target": "up", "remote": (0.55, 0.56, 0.6, 1)},
    {"target": "down", "remote": (0.55, 0.56, 0.6, 1)},
    {"target": "up", "remote": (0.85, 0.85, 0.82, 1)},
    {"target": "down", "remote": (0.2, 0.25, 0.45, 1)},
]


@register
class ChangeChannel(Task):
    name = "change_channel"
    description = ("change the TV channel with the remote: success when the target channel button (up or down, "
                   "by variation) is pressed more than 3 mm and the other channel button is not")
    variations = CHANNEL_VARIATIONS
    objects = ("remote", "remote_button_up", "remote_button_down")

    def mjcf(self, variation: int) -> str:
        p = self.params(variation)
        hx, hy, hz = REMOTE
        buttons = ""
        for key, bx in BUTTON_X.items():
            h = (BUTTON_UP + TRAVEL) / 2  # cap half height: from TRAVEL below the top to BUTTON_UP above
            plus = visual_geom("remote_button_up_mark2", "box", (0.0055, 0.0013, 0.0003), (0, 0, BUTTON_UP + 0.0002),
                               material="remote_mark_mat")  # "+" on channel up, "-" on channel down
            buttons += f"""
      <body name="remote_button_{key}" pos="{bx:g} 0 {hz:g}">
        <joint name="remote_{key}_joint" type="slide" axis="0 0 1" range="{-TRAVEL:g} 0" damping="0.5"
               solreflimit="0.005 1" armature="0.02"/>
        <site name="remote_{key}_pin" pos="0 0 0" size="0.001" rgba="0 0 0 0" group="3"/>
        {twin_geom(f"remote_button_{key}_cap", "cylinder", (BUTTON_R, h), (0, 0, BUTTON_UP - h),
                   material=f"remote_{key}_mat", phys='mass="0.005" friction="1 0.005 0.0001"')}
        {visual_geom(f"remote_button_{key}_mark", "box", (0.0013, 0.0055, 0.0003), (0, 0, BUTTON_UP + 0.0002),
                     material="remote_mark_mat")}
        {plus if key == "up" else ""}
        <site name="remote_button_{key}_top" pos="0 0 {BUTTON_UP:g}" size="0.003" rgba="1 0 0 0"/>
      </body>"""
        keys = "".join(
            visual_geom(f"remote_key{i}{j}", "box", (0.005, 0.0055, 0.0012),
                        (-0.034 - 0.014 * i, -0.0125 + 0.0125 * j, hz + 0.0008), material="remote_key_mat")
            for i in range(3) for j in range(3)
        )
        anchors = "".join(
            f'<site name="remote_{key}_anchor" pos="{bx + SNAP_DX:g} 0 {hz - TRAVEL / 2:g}" size="0.001" '
            f'rgba="0 0 0 0" group="3"/>' for key, bx in BUTTON_X.items())
        tendons = "".join(
            f'<spatial name="remote_{key}_snap" stiffness="{SNAP_K:g}" springlength="{SNAP_L0:g}" width="0.0005" '
            f'rgba="0 0 0 0" group="3"><site site="remote_{key}_anchor"/><site site="remote_{key}_pin"/></spatial>'
            for key in BUTTON_X)
        tvx, tvy = TV_POS
        # the TV shows the requested channel step: "+" for up, "-" for down (as on the buttons)
        tv_plus = (visual_geom("tv_sign_bar2", "box", (0.0005, 0.008, 0.035), (-0.017, 0, 0.18),
                               material="remote_mark_mat") if p["target"] == "up" else "")
        return f"""<mujoco>
  <asset>
    <material name="remote_mat" rgba="{fmt(p['remote'])}" specular="0.3" shininess="0.3"/>
    <material name="remote_up_mat" rgba="0.2 0.7 0.3 1" specular="0.3"/>
    <material name="remote_down_mat" rgba="0.8 0.25 0.2 1" specular="0.3"/>
    <material name="remote_key_mat" rgba="0.75 0.75 0.78 1" specular="0.2"/>
    <material name="remote_power_mat" rgba="0.9 0.1 0.1 1" specular="0.2"/>
    <material name="remote_mark_mat" rgba="0.95 0.95 0.95 1"/>
    <material name="tv_body_mat" rgba="0.08 0.08 0.09 1" specular="0.5" shininess="0.5"/>
    <material name="tv_screen_mat" rgba="0.1 0.25 0.45 1" emission="0.35" specular="0.9"/>
  </asset>
  <worldbody>
    <body name="remote" pos="-0.05 0 {TABLE_TOP_Z + hz:g}">
      <freejoint name="remote_joint"/>
      {twin_geom("remote_body", "box", REMOTE, (0, 0, 0), material="remote_mat",
                 phys='mass="0.12" friction="1.2 0.005 0.0001" condim="4"')}
      {anchors}
      {visual_geom("remote_power", "cylinder", (0.006, 0.0012), (0.068, 0, hz + 0.0008), material="remote_power_mat")}
      {keys}
      {buttons}
    </body>
    <body name="tv" pos="{tvx:g} {tvy:g} {TABLE_TOP_Z:g}" euler="0 0 {np.arctan2(tvy, tvx + 0.61):g}">
      {twin_geom("tv_foot", "box", (0.05, 0.08, 0.006), (0, 0, 0.006), material="tv_body_mat")}
      {twin_geom("tv_neck", "box", (0.012, 0.02, 0.04), (0.01, 0, 0.05), material="tv_body_mat")}
      {twin_geom("tv_panel", "box", (0.015, 0.16, 0.10), (0.0, 0, 0.18), material="tv_body_mat")}
      {visual_geom("tv_screen", "box", (0.001, 0.15, 0.09), (-0.0155, 0, 0.18), material="tv_screen_mat")}
      {visual_geom("tv_sign_bar", "box", (0.0005, 0.035, 0.008), (-0.017, 0, 0.18), material="remote_mark_mat")}
      {tv_plus}
    </body>
  </worldbody>
  <tendon>{tendons}</tendon>
</mujoco>"""

    def reset(self, sim, rng: np.random.Generator) -> None:
        x, y = sample_reachable(rng, X_RANGE, Y_RANGE)
        yaw = rng.uniform(-np.pi, np.pi)
        sim.set_free_body("remote_joint", (x, y, TABLE_TOP_Z + REMOTE[2] + 0.0005), yaw_quat(yaw))
        sim.set_joint_value("remote_up_joint", 0.0)
        sim.set_joint_value("remote_down_joint", 0.0)

    def _target(self, sim) -> tuple[str, str]:
        t = self.params(sim.scene.variation)["target"]
        return t, ("down" if t == "up" else "up")

    def success(self, sim) -> bool:
        target, other = self._target(sim)
        return bool(-sim.joint_value(f"remote_{target}_joint") > PRESSED
                    and -sim.joint_value(f"remote_{other}_joint") <= PRESSED)

    def plan(self, sim) -> list:
        target, _ = self._target(sim)
        top = sim.site_pos(f"remote_button_{target}_top")
        # the closed fingers' narrow side (across the closing axis) along the remote, so that only the
        # target button is under them
        yaw = symmetric_yaw(quat_yaw(sim.body_quat("remote")), np.pi)
        quat = down_quat(sim, yaw)
        tip = tip_offset(sim, closed=True)
        # fingertips 1 mm below the remote's top face: the button is fully pressed
        press = Pose(top + np.array([0.0, 0.0, tip - BUTTON_UP - 0.001]), quat)
        ok = ("remote",)
        return [
            Grip(1.0, 0.4, label="close gripper"),
            MoveFree(press.offset(dz=0.10), label="above button"),
            MoveLinear(press.offset(dz=0.02), speed=0.06, label="approach", contact_ok=ok),
            MoveLinear(press, speed=0.02, label="press", contact_ok=ok),
            Pause(0.3, label="hold"),
            MoveLinear(press.offset(dz=0.10), speed=0.06, label="release", contact_ok=ok),
        ]
