# The twin-view camera (configs/data/workspace_twin.yaml) with each view at the one-view camera's full
# resolution: the workspace camera (azimuth -40) on top of its twin (azimuth +40), each 128 x 128 px
# with a 45 deg vertical field of view (the frame 128 wide, 256 tall; `fovy` is the frame's: twice a
# view's). The encoder sees each view as its own 128-px image (`encoder.views: 2`) and a frame's
# latents are the two views' 8 x 8 patch tokens side by side in channels: 64 tokens per frame, as one
# view, twice the channels; the world model's cost hardly changes. README: "the twin camera at full
# resolution".
robot: panda
fps: 5
camera: {lookat: [-0.1, 0.0, 0.85], distance: 1.15, azimuth: -40.0, elevation: 40.0, fovy: 90.0, width: 128, height: 256, twin_azimuth: 40.0}
camera_jitter: 0.0
