# The paper's simulation suite on the target arm: 11 RLBench-like tasks, 256 px, 5 fps.
robot: panda
tasks: [basketball_in_hoop, change_channel, close_box, push_button, pick_and_lift, slide_block_to_target,
        pick_up_cup, phone_on_base, close_laptop_lid, put_rubbish_in_bin, close_drawer]
episodes: 100
fps: 5
camera: {width: 256, height: 256}
camera_jitter: 0.0
