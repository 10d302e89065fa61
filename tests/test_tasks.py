"""The task suite: RLBench-like tasks (pick_and_lift, slide_block_to_target, push_button, close_drawer,
close_box, pick_up_cup, basketball_in_hoop, change_channel, phone_on_base, close_laptop_lid,
put_rubbish_in_bin, reach) and mirrors of robosuite 1.5.2's environments (lift, stack, door).

Checks per task: registration and description, compilation of every variation with visible (and,
for physical objects, colliding and massive) objects, an initial object state that depends only on
`(task, variation, seed)` (not on the build, not on the robot), placements at resting height, no
success at the initial state, and planned Panda demos that succeed. Task-specific checks: the
success check on directly set goal (and near-goal) states, articulated parts holding their state,
robosuite's placement ranges.
"""

import mujoco
import numpy as np
import pytest

from pipelines.episode import EpisodeSpec, SceneCache, Stream, record_episode, reset_scene, scene_rng
from pipelines.scene import TABLE_TOP_Z, build_scene
from pipelines.sim import Sim
from pipelines.tasks import all_tasks, get_task

TASKS = [
    "pick_and_lift",
    "slide_block_to_target",
    "push_button",
    "close_drawer",
    "close_box",
    "pick_up_cup",
    "basketball_in_hoop",
    "change_channel",
    "phone_on_base",
    "close_laptop_lid",
    "put_rubbish_in_bin",
    "reach",
    "lift",
    "stack",
    "door",
]
ROBOSUITE = ["lift", "stack", "door"]
VISUAL_ONLY = {"slide_target", "reach_target"}  # task objects that are markers: visible, but neither colliding nor massive
ROBOT_PREFIXES = ("robot0_", "gripper0_", "mount0_", "fixed_mount0_")


@pytest.fixture(scope="module")
def cache():
    return SceneCache()


def object_state(sim) -> dict[str, np.ndarray]:
    """The non-robot joints' positions (the task's free bodies and articulated parts) and the mocap
    bodies' poses (the door's frame)."""
    m = sim.model
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or "" for j in range(m.njnt)]
    out = {n: sim.data.joint(n).qpos.copy() for n in names if n and not n.startswith(ROBOT_PREFIXES)}
    if m.nmocap:
        out["mocap_pos"], out["mocap_quat"] = sim.data.mocap_pos.copy(), sim.data.mocap_quat.copy()
    return out


def initial_sim(cache, robot: str, name: str, variation: int, seed: int, settle: bool = True) -> Sim:
    task = get_task(name)
    sim = Sim(cache.scene(robot, name, variation))
    if settle:
        reset_scene(sim, task, variation, seed)
    else:
        sim.reset_home()
        task.reset(sim, scene_rng(name, variation, seed, Stream.OBJECTS))
    mujoco.mj_forward(sim.model, sim.data)
    return sim


def _settle(sim, seconds=0.5):
    sim.settle(seconds)
    mujoco.mj_forward(sim.model, sim.data)


def test_the_suite_is_the_listed_tasks():
    assert sorted(all_tasks()) == sorted(TASKS)


# ---------------------------------------------------------------------------- every task


@pytest.mark.parametrize("name", TASKS)
def test_task_is_registered_and_described(name):
    task = get_task(name)
    assert name in all_tasks()
    assert task.description and "success" in task.description
    assert 3 <= task.n_variations <= 6
    assert task.objects
    assert task.origin == ("robosuite" if name in ROBOSUITE else "djepa")


@pytest.mark.parametrize("name", TASKS)
def test_every_variation_compiles_with_visible_objects(name):
    task = get_task(name)
    for v in range(task.n_variations):
        sim = Sim(build_scene("panda", task, v))
        m = sim.model
        for body in task.objects:
            geoms = sim.body_geoms(body)
            assert any(m.geom_group[g] == 1 for g in geoms), f"{body} has no visible (group 1) geom"
            if body in VISUAL_ONLY:
                assert not m.body_jntnum[sim.body_id(body)], f"marker {body} should not move"
                continue
            colliding = [g for g in geoms if m.geom_contype[g] or m.geom_conaffinity[g]]
            assert colliding, f"{body} has no colliding geom"
            assert m.body_subtreemass[sim.body_id(body)] > 0
    with pytest.raises(ValueError):
        build_scene("panda", task, task.n_variations)


@pytest.mark.parametrize("name", TASKS)
def test_variations_change_the_model(name):
    task = get_task(name)
    assert len({task.mjcf(v) for v in range(task.n_variations)}) == task.n_variations


@pytest.mark.parametrize("name", TASKS)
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


@pytest.mark.parametrize("name", TASKS)
def test_objects_rest_where_they_were_placed(name, cache):
    """Placements are at resting height: settling moves nothing by more than a few millimetres
    (robosuite's cubes are dropped from 1 cm, robosuite's `z_offset=0.01`)."""
    task = get_task(name)
    drop = 0.01 if name in ("lift", "stack") else 0.0
    for seed in range(4):
        v = seed % task.n_variations
        before = initial_sim(cache, "panda", name, v, seed, settle=False).body_poses(list(task.objects))
        after = initial_sim(cache, "panda", name, v, seed).body_poses(list(task.objects))
        assert np.abs(after[:, :2] - before[:, :2]).max() < 0.005
        assert np.abs(after[:, 2] - before[:, 2]).max() < 0.005 + drop


@pytest.mark.parametrize("name", TASKS)
def test_not_successful_at_initial_state(name, cache):
    task = get_task(name)
    for seed in range(8):
        for robot in ("panda", "sawyer"):
            sim = initial_sim(cache, robot, name, seed % task.n_variations, seed)
            assert not task.success(sim), f"{name} seed {seed} on {robot} succeeds before any motion"


@pytest.mark.parametrize("name", TASKS)
@pytest.mark.parametrize("seed", [0, 1])
def test_planned_panda_demo_succeeds(name, seed, cache):
    task = get_task(name)
    spec = EpisodeSpec("panda", name, seed % task.n_variations, seed)
    result = record_episode(spec, cache, render=False)
    assert result.success, result.reason
    assert result.data["object_pose"].shape[1:] == (len(task.objects), 7)


# ---------------------------------------------------------------------------- success checks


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


def test_change_channel_success(cache):
    task = get_task("change_channel")
    for v in range(task.n_variations):
        target = task.params(v)["target"]
        other = "down" if target == "up" else "up"
        sim = initial_sim(cache, "panda", "change_channel", v, v)
        sim.set_joint_value(f"remote_{other}_joint", -0.005)
        _settle(sim)
        assert not task.success(sim), "the wrong button counts"
        sim.set_joint_value(f"remote_{other}_joint", 0.0)
        sim.set_joint_value(f"remote_{target}_joint", -0.0045)
        _settle(sim, 2.0)  # a pressed button stays down (snap action)
        assert task.success(sim)
        sim.set_joint_value(f"remote_{target}_joint", -0.001)
        _settle(sim, 1.0)  # a light touch springs back
        assert not task.success(sim)


def test_phone_on_base_success(cache):
    task = get_task("phone_on_base")
    for v in range(task.n_variations):
        sim = initial_sim(cache, "panda", "phone_on_base", v, v)
        cradle, yaw = sim.site_pos("phone_base_cradle"), sim.body_quat("phone_base")
        hz = task.params(v)["half"][2]
        sim.set_free_body("phone_joint", cradle + np.array([0.008, 0.0, hz + 0.002]), yaw)
        _settle(sim)
        assert task.success(sim), f"v{v}: phone in the cradle not recognised"
        sim.set_free_body("phone_joint", cradle + np.array([0.0, 0.0, hz + 0.05]), yaw)
        mujoco.mj_forward(sim.model, sim.data)
        assert not task.success(sim), "a phone in the air is not on the base"


def test_close_laptop_lid_success(cache):
    task = get_task("close_laptop_lid")
    for v in range(task.n_variations):
        sim = initial_sim(cache, "panda", "close_laptop_lid", v, v)
        sim.set_joint_value("laptop_hinge", np.deg2rad(12.0))
        mujoco.mj_forward(sim.model, sim.data)
        assert not task.success(sim)
        sim.set_joint_value("laptop_hinge", np.deg2rad(2.0))
        _settle(sim)
        assert task.success(sim)


def test_put_rubbish_in_bin_success(cache):
    task = get_task("put_rubbish_in_bin")
    for v in range(task.n_variations):
        sim = initial_sim(cache, "panda", "put_rubbish_in_bin", v, v)
        centre = sim.site_pos("bin_centre")
        sim.set_free_body("rubbish_joint", centre + np.array([0.02, -0.01, 0.03]))
        _settle(sim)
        assert task.success(sim), f"v{v}: rubbish in the bin not recognised"
        sim.set_free_body("rubbish_joint", centre + np.array([0.0, 0.0, 0.2]))
        mujoco.mj_forward(sim.model, sim.data)
        assert not task.success(sim), "above the bin is not in it"


def test_reach_success_is_tcp_within_2_5_cm_of_the_marker(cache):
    from pipelines.tasks.reach import HOME_CLEARANCE

    task = get_task("reach")
    for seed in range(5):
        sim = initial_sim(cache, "panda", "reach", seed, seed)
        target, tcp = task.target(sim), sim.tcp_pose()[0]
        assert np.linalg.norm(target - tcp) >= HOME_CLEARANCE
        assert 0.05 - 1e-9 <= target[2] - TABLE_TOP_Z <= 0.15 + 1e-9
        np.testing.assert_allclose(sim.body_pos("reach_target"), target)  # the mocap body carries the marker
        mid = sim.model.body_mocapid[sim.body_id("reach_target")]
        for d, expected in ((0.024, True), (0.026, False)):
            sim.data.mocap_pos[mid] = tcp + np.array([0.0, d, 0.0])
            mujoco.mj_forward(sim.model, sim.data)
            assert task.success(sim) is expected


def test_reach_keeps_clear_of_every_arms_home_tcp(cache):
    """The marker placement keeps `HOME_CLEARANCE` from the home TCPs listed in the task module, which
    must be those of the built-in arms (placement cannot read the robot)."""
    from pipelines.robots import ROBOTS
    from pipelines.tasks.reach import HOME_TCPS

    homes = []
    for robot in ROBOTS:
        sim = Sim(cache.scene(robot, "reach", 0))
        sim.reset_home()
        homes.append(sim.tcp_pose()[0])
    np.testing.assert_allclose(np.array(homes), HOME_TCPS, atol=0.002)


def test_lift_success_is_robosuites_height_margin(cache):
    task = get_task("lift")
    sim = initial_sim(cache, "panda", "lift", 0, 0)
    pos, quat = sim.body_pos("cube_main"), sim.body_quat("cube_main")
    for z, expected in ((TABLE_TOP_Z + 0.039, False), (TABLE_TOP_Z + 0.041, True)):
        sim.set_free_body("cube_joint0", (pos[0], pos[1], z), quat)
        mujoco.mj_forward(sim.model, sim.data)
        assert task.success(sim) is expected


def test_stack_success_needs_contact_lift_and_release(cache):
    task = get_task("stack")
    sim = initial_sim(cache, "panda", "stack", 0, 0)
    pb = sim.body_pos("cubeB_main")
    sim.set_free_body("cubeB_joint0", pb, (1, 0, 0, 0))
    sim.set_free_body("cubeA_joint0", pb + np.array([0.005, 0.0, 0.025 + 0.02 + 0.001]), (1, 0, 0, 0))
    _settle(sim)
    assert sim.body_pos("cubeA_main")[2] > TABLE_TOP_Z + 0.04
    assert task.success(sim)
    r_reach, r_lift, r_stack = task.staged_rewards(sim)
    assert r_stack == 2.0 and r_lift > 1.0 and 0 < r_reach <= 0.25
    # lifted above B but not touching it: not stacked
    sim.set_free_body("cubeA_joint0", pb + np.array([0.0, 0.0, 0.12]), (1, 0, 0, 0))
    mujoco.mj_forward(sim.model, sim.data)
    assert not task.success(sim)


def test_door_success_is_hinge_beyond_0_3(cache):
    task = get_task("door")
    sim = initial_sim(cache, "panda", "door", 0, 0)
    for q, expected in ((0.29, False), (0.31, True)):
        sim.set_joint_value("Door_hinge", q)
        mujoco.mj_forward(sim.model, sim.data)
        assert task.success(sim) is expected


# ---------------------------------------------------------------------------- articulated parts


def test_articulated_parts_hold_their_state(cache):
    """The open laptop lid (friction hinge) and the remote's buttons (snap action) do not drift."""
    sim = initial_sim(cache, "panda", "close_laptop_lid", 3, 3)
    angle = sim.joint_value("laptop_hinge")
    sim.settle(10.0)
    assert abs(sim.joint_value("laptop_hinge") - angle) < np.deg2rad(0.5)
    sim = initial_sim(cache, "panda", "change_channel", 0, 0)
    sim.settle(5.0)
    assert abs(sim.joint_value("remote_up_joint")) < 5e-4 and abs(sim.joint_value("remote_down_joint")) < 5e-4


def test_door_latch_blocks_opening(cache):
    """With robosuite's latch the door does not open unless the handle is turned."""
    sim = initial_sim(cache, "panda", "door", 0, 0)
    door = sim.body_id("Door_door")
    for _ in range(300):
        sim.data.xfrc_applied[door] = (0.0, 20.0, 0.0, 0.0, 0.0, 0.0)  # pull towards the robot (+y)
        mujoco.mj_step(sim.model, sim.data)
    assert sim.joint_value("Door_hinge") < 0.05


# ---------------------------------------------------------------------------- robosuite placement


def test_robosuite_placement_ranges(cache):
    for seed in range(12):
        sim = initial_sim(cache, "panda", "lift", seed % 5, seed, settle=False)
        x, y, z = sim.body_pos("cube_main")
        assert -0.03 <= x <= 0.03 and -0.03 <= y <= 0.03
        half_z = get_task("lift").params(seed % 5)["half_size"][2]
        assert z == pytest.approx(TABLE_TOP_Z + 0.01 + half_z)

        sim = initial_sim(cache, "panda", "stack", seed % 5, seed, settle=False)
        a, b = sim.body_pos("cubeA_main"), sim.body_pos("cubeB_main")
        assert np.all(np.abs(a[:2]) <= 0.08) and np.all(np.abs(b[:2]) <= 0.08)
        assert np.linalg.norm(a[:2] - b[:2]) > np.hypot(0.02, 0.02) + np.hypot(0.025, 0.025)

        sim = initial_sim(cache, "panda", "door", seed % 4, seed, settle=False)
        mocap = sim.model.body_mocapid[sim.body_id("Door_main")]
        pos = sim.data.mocap_pos[mocap]
        w, _, _, qz = sim.data.mocap_quat[mocap]
        yaw = 2 * np.arctan2(qz, w)
        assert -0.25 + 0.07 <= pos[0] <= -0.25 + 0.09 and -0.36 <= pos[1] <= -0.34
        assert -np.pi / 2 - 0.25 <= yaw <= -np.pi / 2 + 1e-9
