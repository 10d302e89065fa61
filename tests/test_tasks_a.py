"""Tasks of the RLBench-like suite, part A: pick_and_lift, slide_block_to_target, push_button,
close_drawer, close_box, pick_up_cup, basketball_in_hoop.

Checks per task: scene compilation for every variation, initial object state that depends only on
`(task, variation, seed)` (not on the build, not on the robot), no success at the initial state, the
success check on directly set goal states, and planned Panda demos that succeed.
"""

import mujoco
import numpy as np
import pytest

from pipelines.episode import EpisodeSpec, SceneCache, record_episode, reset_scene, scene_rng
from pipelines.scene import TABLE_TOP_Z, build_scene
from pipelines.sim import Sim
from pipelines.tasks import all_tasks, get_task

TASKS_A = [
    "pick_and_lift",
    "slide_block_to_target",
    "push_button",
    "close_drawer",
    "close_box",
    "pick_up_cup",
    "basketball_in_hoop",
]
ROBOT_PREFIXES = ("robot0_", "gripper0_", "mount0_", "fixed_mount0_")


@pytest.fixture(scope="module")
def cache():
    return SceneCache()


def object_joints(model) -> list[str]:
    """Names of the scene's non-robot joints (the task's free bodies and articulated parts)."""
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or "" for j in range(model.njnt)]
    return [n for n in names if n and not n.startswith(ROBOT_PREFIXES)]


def object_state(sim) -> dict[str, np.ndarray]:
    return {n: sim.data.joint(n).qpos.copy() for n in object_joints(sim.model)}


def initial_sim(cache, robot: str, name: str, variation: int, seed: int, settle: bool = True) -> Sim:
    task = get_task(name)
    sim = Sim(cache.scene(robot, name, variation))
    if settle:
        reset_scene(sim, task, variation, seed)
    else:
        sim.reset_home()
        task.reset(sim, scene_rng(name, variation, seed, 0))
    mujoco.mj_forward(sim.model, sim.data)
    return sim


@pytest.mark.parametrize("name", TASKS_A)
def test_task_is_registered_and_described(name):
    task = get_task(name)
    assert name in all_tasks()
    assert task.description and "success" in task.description
    assert 3 <= task.n_variations <= 6
    assert task.objects


@pytest.mark.parametrize("name", TASKS_A)
def test_every_variation_compiles_with_visible_objects(name):
    task = get_task(name)
    for v in range(task.n_variations):
        sim = Sim(build_scene("panda", task, v))
        m = sim.model
        for body in task.objects:
            geoms = sim.body_geoms(body)
            assert any(m.geom_group[g] == 1 for g in geoms), f"{body} has no visible (group 1) geom"
            if m.body_jntnum[sim.body_id(body)] and body != "hoop":
                colliding = [g for g in geoms if m.geom_contype[g] or m.geom_conaffinity[g]]
                assert colliding, f"{body} has no colliding geom"
                assert m.body_subtreemass[sim.body_id(body)] > 0
    with pytest.raises(ValueError):
        build_scene("panda", task, task.n_variations)


@pytest.mark.parametrize("name", TASKS_A)
def test_variations_change_the_model(name):
    task = get_task(name)
    assert len({task.mjcf(v) for v in range(task.n_variations)}) == task.n_variations


@pytest.mark.parametrize("name", TASKS_A)
def test_initial_object_state_depends_only_on_the_scene(name, cache):
    task = get_task(name)
    fresh = SceneCache()
    for seed in (0, 1):
        v = seed % task.n_variations
        # Placement straight from the seed: bit-identical across builds and robots.
        a = object_state(initial_sim(cache, "panda", name, v, seed, settle=False))
        b = object_state(initial_sim(fresh, "panda", name, v, seed, settle=False))
        c = object_state(initial_sim(cache, "sawyer", name, v, seed, settle=False))
        assert a.keys() == b.keys() == c.keys() and a
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
            np.testing.assert_array_equal(a[k], c[k])
        # After the generator's settling, the robot still makes no difference to the objects.
        a = object_state(initial_sim(cache, "panda", name, v, seed))
        c = object_state(initial_sim(cache, "sawyer", name, v, seed))
        for k in a:
            np.testing.assert_allclose(a[k], c[k], atol=1e-6)
    # Different seeds give different initial states.
    s0 = object_state(initial_sim(cache, "panda", name, 0, 0, settle=False))
    s1 = object_state(initial_sim(cache, "panda", name, 0, task.n_variations, settle=False))
    assert any(not np.allclose(s0[k], s1[k]) for k in s0)


@pytest.mark.parametrize("name", TASKS_A)
def test_not_successful_at_initial_state(name, cache):
    task = get_task(name)
    for seed in range(8):
        for robot in ("panda", "sawyer"):
            sim = initial_sim(cache, robot, name, seed % task.n_variations, seed)
            assert not task.success(sim), f"{name} seed {seed} on {robot} succeeds before any motion"


def _set_goal(name: str, sim, task) -> None:
    """Put the scene directly into a goal state of `name` (for tasks whose success needs no grasp)."""
    if name == "slide_block_to_target":
        tx, ty = task.params(sim.scene.variation)["target"]
        sim.set_free_body("block_joint", (tx + 0.01, ty - 0.01, sim.body_pos("block")[2]))
    elif name == "push_button":
        sim.set_joint_value("button_joint", -0.010)
    elif name == "close_drawer":
        sim.set_joint_value("drawer_joint", 0.002)
    elif name == "close_box":
        sim.set_joint_value("lid_joint", np.deg2rad(3.0))
    elif name == "basketball_in_hoop":
        ring = task._ring_centre(sim.scene.variation)
        sim.set_free_body("ball_joint", ring - np.array([0.0, 0.0, 0.06]))
    mujoco.mj_forward(sim.model, sim.data)


@pytest.mark.parametrize("name", ["slide_block_to_target", "push_button", "close_drawer", "close_box",
                                  "basketball_in_hoop"])
def test_success_check_accepts_a_goal_state(name, cache):
    task = get_task(name)
    for v in range(task.n_variations):
        sim = initial_sim(cache, "panda", name, v, v)
        _set_goal(name, sim, task)
        assert task.success(sim), f"{name} v{v}: goal state not recognised"


@pytest.mark.parametrize("name,body,joint", [("pick_and_lift", "cube", "cube_joint"),
                                             ("pick_up_cup", "cup", "cup_joint")])
def test_lifted_but_not_held_is_not_success(name, body, joint, cache):
    task = get_task(name)
    sim = initial_sim(cache, "panda", name, 0, 0)
    pos = sim.body_pos(body)
    sim.set_free_body(joint, pos + np.array([0.0, 0.0, 0.2]), sim.body_quat(body))
    mujoco.mj_forward(sim.model, sim.data)
    assert sim.body_pos(body)[2] > TABLE_TOP_Z + 0.15
    assert not task.success(sim)


@pytest.mark.parametrize("name", TASKS_A)
@pytest.mark.parametrize("seed", [0, 1])
def test_planned_panda_demo_succeeds(name, seed, cache):
    task = get_task(name)
    spec = EpisodeSpec("panda", name, seed % task.n_variations, seed)
    result = record_episode(spec, cache, render=False)
    assert result.success, result.reason
    assert result.data["object_pose"].shape[1:] == (len(task.objects), 7)
