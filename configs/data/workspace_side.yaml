# The workspace seen from the side and low (azimuth +60, elevation 25 deg, against the workspace
# camera's -40 / 40), its look-at on the middle of the tool's reach (x, y, z = -0.02, 0, 0.92 m) and
# 1 m away. One view cannot see along its own ray (`djepa eval views`), and through the workspace
# camera that ray holds 40-41 % of the demos' final centimetres (the descents onto the marker, the
# button and the cube are vertical; 40 deg elevation puts sin^2 40 of a vertical motion along the
# ray); here 17-18 %, and 6 % of the drawer's push (14 %): `last_third_along_ray` of `eval views
# --camera`. Measured end to end (README: "Ablation: the side
# camera"): the oracle succeeds less often through it (0.35 against 0.50 on the same scenes) and its
# energy does not see the gripper; the recipe keeps workspace.yaml.
robot: panda
fps: 5
camera: {lookat: [-0.02, 0.0, 0.92], distance: 1.0, azimuth: 60.0, elevation: 25.0, fovy: 45.0, width: 128, height: 128}
camera_jitter: 0.0
