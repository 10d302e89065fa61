# The workspace camera (configs/data/workspace.yaml) at full resolution with the arm's own eye-in-hand
# camera below it (`wrist`: robosuite's robot0_eye_in_hand on the hand, the robot model's field of
# view), each 128 x 128 px, stacked in a 128 x 256 frame (`fovy` is the frame's: twice the workspace
# view's 45 deg). Through the workspace camera alone the fingers closing on the cube change the frame
# by under 3 % of a 4-cm move of the arm; through the wrist view by about as much as that move (README,
# "the gripper is nearly invisible"). Encode each view alone: `encoder.views: 2` (VIEWS=2 in
# scripts/closed_loop.sh), as the twin camera at full resolution. Measured end to end (README, "the wrist
# camera, end to end"): its world model sees the grasp, but steers the arm worse than the workspace camera's.
robot: panda
fps: 5
camera: {lookat: [-0.1, 0.0, 0.85], distance: 1.15, azimuth: -40.0, elevation: 40.0, fovy: 90.0, width: 128, height: 256, wrist: true}
camera_jitter: 0.0
