import numpy as np
import pytest

from pipelines.robots import NOT_SUPPORTED, ROBOTS, get_robot
from pipelines.scene import build_scene
from pipelines.sim import Sim


def test_registry_has_every_robosuite_single_arm_robot():
    assert set(ROBOTS) == {"panda", "sawyer", "ur5e", "iiwa", "kinova3", "jaco", "xarm7", "spotarm"}
    assert get_robot("UR5E").dof == 6 and get_robot("spotarm").dof == 6 and get_robot("xarm7").dof == 7
    assert "spotwitharm" in NOT_SUPPORTED
    with pytest.raises(ValueError, match="legged"):
        get_robot("spotwitharm")


@pytest.mark.parametrize("robot", ["xarm7", "spotarm"])
def test_new_arms_home_gripper_and_servos(robot, cube_task):
    """XArm7's gripper drives a tendon (its two driver joints are the gripper's joints); the Spot
    arm's TCP sits between its jaws, pointing down at home, jaw closing along world y."""
    sim = Sim(build_scene(robot, cube_task))
    sim.reset_home()
    R = sim.tcp_rotation()
    assert R[2, 2] < -0.99 and abs(R[1, 1]) > 0.99  # approach down, closing axis along world y
    _assert_gripper_opens_and_closes(sim)
    target = np.clip(sim.scene.home_qpos + 0.2, *sim.scene.arm_limits.T)
    sim.command(target)
    sim.step(40)
    assert np.abs(sim.arm_q() - target).max() < 0.01


def test_unknown_robot_lists_valid_names():
    with pytest.raises(ValueError, match="panda, sawyer"):
        get_robot("franka_emika")


@pytest.mark.parametrize("robot", ["panda", "sawyer", "iiwa"])
def test_servo_tracks_joint_targets(robot, cube_task):
    sim = Sim(build_scene(robot, cube_task))
    sim.reset_home()
    target = sim.scene.home_qpos + 0.2
    sim.command(target)
    sim.step(40)  # 2 s
    assert np.abs(sim.arm_q() - target).max() < 0.01


def _assert_gripper_opens_and_closes(sim):
    assert sim.gripper_fraction() < 0.05
    sim.command(sim.scene.home_qpos, 1.0)
    sim.step(20)
    assert sim.gripper_fraction() > 0.9
    sim.command(sim.scene.home_qpos, 0.0)
    sim.step(20)
    assert sim.gripper_fraction() < 0.05


def test_gripper_fraction_opens_and_closes(cube_task):
    sim = Sim(build_scene("panda", cube_task))
    sim.reset_home()
    _assert_gripper_opens_and_closes(sim)


def test_state_round_trip_is_exact(cube_task):
    sim = Sim(build_scene("panda", cube_task))
    sim.reset_home()
    sim.command(sim.scene.home_qpos + 0.1, 0.5)
    sim.step(5)
    flat = sim.get_state()
    sim.step(5)
    after = sim.get_state()
    sim.set_state(flat)
    sim.step(5)
    np.testing.assert_array_equal(sim.get_state(), after)
