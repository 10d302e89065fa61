# The target arm's tasks seen through a camera that frames the workspace (the table in reach of the
# arm), as RLBench's front camera does: objects are 3-4x larger in the frame than through the
# default right-shoulder view, which spends a third of its pixels on wall and floor. Used by
# scripts/closed_loop.sh; pass tasks and counts on the command line.
robot: panda
fps: 5
camera: {lookat: [-0.1, 0.0, 0.85], distance: 1.15, azimuth: -40.0, elevation: 40.0, fovy: 45.0, width: 128, height: 128}
camera_jitter: 0.0
