# The workspace camera (configs/data/workspace.yaml) with a twin view: the same look-at, distance and
# elevation from the other side of the table (azimuth +40 against -40), stacked below it in the same
# 128 x 128 frame (each view 128 x 64 px, vertical field of view 26 deg, against 45 for the one view
# of 128 px). One view cannot see the tool move along its own ray (`djepa eval views`, README: "Why
# push_button stops short"); the twin's ray is 60 deg away from it.
robot: panda
fps: 5
camera: {lookat: [-0.1, 0.0, 0.85], distance: 1.15, azimuth: -40.0, elevation: 40.0, fovy: 52.0, width: 128, height: 128, twin_azimuth: 40.0}
camera_jitter: 0.0
