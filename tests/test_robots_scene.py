import numpy as np
import pytest

from pipelines.robots import ROBOTS, get_robot
from pipelines.scene import build_scene
from pipelines.sim import Sim


def test_registry_has_the_six_arms():
    assert set(ROBOTS) == {"panda", "sawyer", "ur5e", "iiwa", "kinova3", "jaco"}
    assert get_robot("UR5E").dof == 6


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


def test_gripper_fraction_opens_and_closes(cube_task):
    sim = Sim(build_scene("panda", cube_task))
    sim.reset_home()
    assert sim.gripper_fraction() < 0.05
    sim.command(sim.scene.home_qpos, 1.0)
    sim.step(20)
    assert sim.gripper_fraction() > 0.9
    sim.command(sim.scene.home_qpos, 0.0)
    sim.step(20)
    assert sim.gripper_fraction() < 0.05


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
