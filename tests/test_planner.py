import numpy as np
import pytest

from conftest import InlineTask
from pipelines.planner.execute import run_plan
from pipelines.ik import IKSolver
from pipelines.planner.kinematics import Kinematics
from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pose
from pipelines.planner.rrt import plan_path
from pipelines.scene import build_scene
from pipelines.sim import Sim
from pipelines.tasks.base import down_quat, grasp_pose

WALL = """<mujoco><worldbody>
<body name="wall" pos="0.14 0.0 0.95"><geom type="box" size="0.12 0.01 0.15" rgba="0.5 0.5 0.5 1"/></body>
</worldbody></mujoco>"""


def test_ik_reaches_pose(cube_task, rng):
    sim = Sim(build_scene("panda", cube_task))
    sim.reset_home()
    target = Pose([0.05, -0.1, 0.95], down_quat(sim, 0.4))
    q = IKSolver(sim.scene).solve(target, sim.arm_q(), sim.data.qpos)
    assert q is not None
    pos, R = Kinematics(sim.scene, sim.data.qpos).fk(q)
    assert np.linalg.norm(pos - target.pos) < 2e-3


@pytest.mark.parametrize("backend", ["native", "ompl"])
def test_rrt_connect_finds_collision_free_path_around_wall(rng, backend):
    scene = build_scene("panda", InlineTask("wall", WALL))
    sim = Sim(scene)
    sim.reset_home()
    kin = Kinematics(scene, sim.data.qpos)
    ik = IKSolver(scene)
    a = ik.solve(Pose([0.15, -0.15, 0.95], down_quat(sim)), sim.arm_q(), sim.data.qpos)
    b = ik.solve(Pose([0.15, 0.15, 0.95], down_quat(sim)), sim.arm_q(), sim.data.qpos)
    assert a is not None and b is not None
    assert not kin.in_collision(a) and not kin.in_collision(b)
    assert not kin.segment_free(a, b)  # the wall is in the way of the straight line
    path = plan_path(kin, a, b, rng, timeout=5.0, backend=backend)
    assert path is not None and len(path) > 2
    np.testing.assert_allclose(path[0], a)
    np.testing.assert_allclose(path[-1], b)
    for q0, q1 in zip(path[:-1], path[1:]):
        assert kin.segment_free(q0, q1, resolution=0.01)
    if backend == "native":  # seeded by the caller's generator: the same path every time
        again = plan_path(kin, a, b, np.random.default_rng(0), timeout=5.0)
        first = plan_path(kin, a, b, np.random.default_rng(0), timeout=5.0)
        assert len(again) == len(first) and all(np.array_equal(x, y) for x, y in zip(again, first))


@pytest.mark.parametrize("robot", ["panda", "sawyer", "ur5e", "iiwa", "kinova3", "jaco"])
def test_pick_and_lift_plan_executes_on_every_arm(robot, cube_task, rng):
    sim = Sim(build_scene(robot, cube_task))
    sim.reset_home()
    sim.settle(0.3)
    c = sim.body_pos("cube")
    steps = [MoveFree(grasp_pose(sim, c + [0, 0, 0.1])), MoveLinear(grasp_pose(sim, c)),
             Grip(1.0, expect="cube"), MoveLinear(grasp_pose(sim, c + [0, 0, 0.15]))]
    result = run_plan(sim, steps, rng=rng)
    assert result.ok, result.reason
    assert sim.body_pos("cube")[2] > c[2] + 0.1
    assert sim.is_grasping("cube")
