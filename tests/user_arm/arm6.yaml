# A user arm for tests/test_user_arm.py: the self-made MJCF beside this file, with robosuite's
# Panda gripper on its `right_hand` body and robosuite's default RethinkMount.
name: arm6
mjcf: arm6.xml
joints: [j1, j2, j3, j4, j5, j6]
home: [0.0, 0.234, 1.993, 0.0, 0.914, -1.571]   # rad: TCP at (-0.20, 0.00, 1.10) m, pointing down
gripper: PandaGripper
gripper_mount: right_hand
mount: RethinkMount
