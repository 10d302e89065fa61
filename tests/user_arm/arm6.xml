<!-- A small self-made 6-DoF arm from primitive geoms (no meshes), for tests/test_user_arm.py: a yaw
     joint, shoulder and elbow pitch, and a roll-pitch-roll wrist ending in robosuite's `right_hand`
     body, where the gripper mounts. Position actuators, as an MJCF arm usually comes; the loader
     turns them into torque motors (limits from their forcerange). Angles in radians. -->
<mujoco model="arm6">
  <compiler angle="radian"/>
  <worldbody>
    <body name="arm_base" pos="0 0 0">
      <inertial pos="0 0 0.04" mass="4" diaginertia="0.02 0.02 0.02"/>
      <geom name="base_geom" type="cylinder" size="0.07 0.04" pos="0 0 0.04" rgba="0.3 0.3 0.35 1"/>
      <body name="link1" pos="0 0 0.08">
        <joint name="j1" type="hinge" axis="0 0 1" range="-2.9 2.9" armature="0.1" damping="1"/>
        <geom name="link1_geom" type="capsule" fromto="0 0 0 0 0 0.12" size="0.05" rgba="0.85 0.45 0.1 1"/>
        <body name="link2" pos="0 0 0.12">
          <joint name="j2" type="hinge" axis="0 1 0" range="-2.0 2.0" armature="0.1" damping="1"/>
          <geom name="link2_geom" type="capsule" fromto="0 0 0 0 0 0.40" size="0.045" rgba="0.85 0.85 0.85 1"/>
          <body name="link3" pos="0 0 0.40">
            <joint name="j3" type="hinge" axis="0 1 0" range="-0.2 2.8" armature="0.05" damping="0.5"/>
            <geom name="link3_geom" type="capsule" fromto="0 0 0 0 0 0.35" size="0.035" rgba="0.85 0.45 0.1 1"/>
            <body name="link4" pos="0 0 0.35">
              <joint name="j4" type="hinge" axis="0 0 1" range="-2.9 2.9" armature="0.02" damping="0.2"/>
              <geom name="link4_geom" type="cylinder" size="0.032 0.025" pos="0 0 0.025" rgba="0.85 0.85 0.85 1"/>
              <body name="link5" pos="0 0 0.05">
                <joint name="j5" type="hinge" axis="0 1 0" range="-2.0 2.0" armature="0.02" damping="0.2"/>
                <geom name="link5_geom" type="capsule" fromto="0 -0.03 0 0 0.03 0" size="0.03" rgba="0.85 0.45 0.1 1"/>
                <body name="link6" pos="0 0 0.04">
                  <joint name="j6" type="hinge" axis="0 0 1" range="-2.9 2.9" armature="0.01" damping="0.1"/>
                  <geom name="link6_geom" type="cylinder" size="0.03 0.01" pos="0 0 0.01" rgba="0.3 0.3 0.35 1"/>
                  <body name="right_hand" pos="0 0 0.02">
                    <site name="flange" pos="0 0 0" size="0.005"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="a1" joint="j1" kp="300" forcerange="-80 80"/>
    <position name="a2" joint="j2" kp="300" forcerange="-80 80"/>
    <position name="a3" joint="j3" kp="200" forcerange="-50 50"/>
    <position name="a4" joint="j4" kp="50" forcerange="-20 20"/>
    <position name="a5" joint="j5" kp="50" forcerange="-20 20"/>
    <position name="a6" joint="j6" kp="20" forcerange="-10 10"/>
  </actuator>
</mujoco>
