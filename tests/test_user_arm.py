"""An arm a user brings: the self-made MJCF arm of tests/user_arm/ (primitive geoms, position
actuators, not one of robosuite's classes) with its YAML spec works by name everywhere: the
registry and `djepa robots` list it, worker processes find it through DJEPA_ROBOTS, a scene builds,
the servos track, the gripper opens and closes, the planner's IK reaches a pose, and a real
`generate` of `reach` on two worker processes succeeds. Bad specs fail with one clear line."""

import contextlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import pipelines.robots as registry
from pipelines.robots import ENV_VAR, all_robots, get_robot, load_robot_spec, register_robot

ARM_DIR = Path(__file__).with_name("user_arm")
SPEC = ARM_DIR / "arm6.yaml"
DJEPA = [sys.executable, "-m", "cli.app"]
ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def restored_registry():
    """The user-arm registry as it was, afterwards (tests register arms of their own)."""
    user, loaded = dict(registry._USER), set(registry._LOADED)
    try:
        yield
    finally:
        registry._USER.clear()
        registry._USER.update(user)
        registry._LOADED.clear()
        registry._LOADED.update(loaded)


@pytest.fixture
def user_arm(monkeypatch):
    """arm6 registered through DJEPA_ROBOTS (as a user would), the registry restored afterwards."""
    monkeypatch.setenv(ENV_VAR, str(SPEC))
    with restored_registry():
        yield get_robot("arm6")


@pytest.fixture
def scene(user_arm):
    from pipelines.scene import build_scene
    from pipelines.tasks import get_task

    return build_scene(user_arm, get_task("reach"))


def test_registry_and_cli_list_the_user_arm(user_arm):
    assert user_arm.dof == 6 and user_arm.gripper == "PandaGripper" and user_arm.source == str(SPEC)
    assert "arm6" in all_robots() and "panda" in all_robots()
    r = subprocess.run(DJEPA + ["robots", "--json"], capture_output=True, text=True, check=True, cwd=ROOT,
                       env=os.environ | {ENV_VAR: str(SPEC)})
    rows = {row["name"]: row for row in json.loads(r.stdout)}
    assert rows["arm6"]["source"] == str(SPEC) and rows["arm6"]["dof"] == 6 and rows["arm6"]["supported"]
    assert rows["xarm7"]["gripper"] == "XArm7Gripper" and not rows["spotwitharm"]["supported"]


def test_register_exports_the_spec_to_child_processes(monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    with restored_registry():
        register_robot(SPEC)
        assert os.environ[ENV_VAR] == str(SPEC.resolve())
        code = "from pipelines.robots import get_robot; r = get_robot('ARM6'); print(r.dof, r.home_qpos()[1])"
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
        assert r.stdout.split() == ["6", "0.234"]


def test_scene_servos_and_gripper(scene):
    from pipelines.sim import Sim

    assert len(scene.arm_act) == 6 and len(scene.grip_act) == 2
    assert scene.model.body("robot0_base").id == scene.info["base_body"]  # the file's root body, renamed
    np.testing.assert_allclose(scene.model.actuator_forcerange[scene.arm_act][:, 1], [80, 80, 50, 20, 20, 10])
    sim = Sim(scene)
    sim.reset_home()
    np.testing.assert_allclose(sim.tcp_pose()[0], (-0.20, 0.0, 1.10), atol=0.005)
    assert sim.tcp_rotation()[2, 2] < -0.999  # the gripper points straight down at home
    target = scene.home_qpos + 0.2
    sim.command(target)
    sim.step(40)
    assert np.abs(sim.arm_q() - target).max() < 0.01
    sim.command(target, 1.0)
    sim.step(20)
    assert sim.gripper_fraction() > 0.9
    sim.command(target, 0.0)
    sim.step(20)
    assert sim.gripper_fraction() < 0.05


def test_planner_ik_reaches_a_pose_over_the_table(scene):
    from pipelines.ik import IKSolver
    from pipelines.planner.plan import Pose
    from pipelines.sim import Sim
    from pipelines.tasks.base import down_quat

    sim = Sim(scene)
    sim.reset_home()
    goal = Pose(np.array([0.05, 0.15, 0.90]), down_quat(sim, 0.3))
    q = IKSolver(scene).solve(goal, scene.home_qpos, sim.data.qpos.copy())
    assert q is not None
    sim.data.qpos[scene.arm_qpos] = q
    sim.refresh()
    assert np.linalg.norm(sim.tcp_pose()[0] - goal.pos) < 1e-3


def test_generate_reach_on_worker_processes(user_arm, tmp_path):
    from pipelines.camera import CameraSpec
    from pipelines.generate import GenerateConfig, generate
    from pipelines.store import EpisodeStore

    cfg = GenerateConfig(robot="arm6", tasks=["reach"], episodes=1, camera=CameraSpec(width=32, height=32))
    summary = generate(cfg, str(tmp_path / "arm6.zarr"), workers=2)
    assert summary.written["reach"] == 1
    store = EpisodeStore.open(str(tmp_path / "arm6.zarr"))
    assert store.attrs["robot"] == "arm6" and store.attrs["gripper"] == "PandaGripper"
    assert store.n_episodes == 1


def test_tool_site_becomes_the_tcp():
    from pipelines.scene import build_scene
    from pipelines.sim import Sim
    from pipelines.tasks import get_task

    spec = load_robot_spec({"name": "arm6_flange", "mjcf": str(ARM_DIR / "arm6.xml"), "gripper": "PandaGripper",
                            "home": [0.0, 0.234, 1.993, 0.0, 0.914, -1.571], "tool_site": "flange", "torque": 40})
    scene = build_scene(spec, get_task("reach"))
    sim = Sim(scene)
    sim.reset_home()
    np.testing.assert_allclose(sim.tcp_pose()[0], sim.site_pos("robot0_flange"), atol=1e-9)
    np.testing.assert_allclose(scene.model.actuator_forcerange[scene.arm_act][:, 1], 40.0)


def _write(tmp_path, text: str, name: str = "spec.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


GOOD = f"name: bad\nmjcf: {ARM_DIR / 'arm6.xml'}\nhome: [0, 0, 0, 0, 0, 0]\ngripper: PandaGripper\n"


@pytest.mark.parametrize("text, message", [
    (None, "no such file"),
    ("name: [unclosed\n", "not valid YAML"),
    ("- just\n- a list\n", "expected a mapping"),
    (GOOD.replace("gripper: PandaGripper\n", ""), "missing 'gripper'"),
    (GOOD.replace(str(ARM_DIR / "arm6.xml"), "nowhere.xml"), "mjcf 'nowhere.xml': no such file"),
    (GOOD + "joints: [j1, j2, j3, j4, j5, elbow]\n", "joint(s) elbow not in arm6.xml"),
    (GOOD + "joints: [j1, j2, j3, j4, j5]\n", "has joints the spec does not list (j6)"),
    (GOOD.replace("[0, 0, 0, 0, 0, 0]", "[0, 0]"), "'home' has 2 angles for 6 joints"),
    (GOOD.replace("PandaGripper", "NoSuchGripper"), "unknown gripper 'NoSuchGripper'"),
    (GOOD + "tool_site: tip\n", "tool_site 'tip' not in arm6.xml"),
    (GOOD + "colour: red\n", "unknown key(s) colour"),
    (GOOD.replace("name: bad", "name: panda"), "name 'panda' is a built-in arm's"),
])
def test_bad_spec_fails_with_one_clear_line(tmp_path, text, message):
    path = tmp_path / "missing.yaml" if text is None else _write(tmp_path, text)
    with pytest.raises(ValueError) as e:
        register_robot(path, export=False)
    assert message in str(e.value) and str(path) in str(e.value) and "\n" not in str(e.value)
    assert "bad" not in registry._USER


def test_malformed_mjcf_and_unknown_names(tmp_path):
    xml = _write(tmp_path, "<mujoco><worldbody><body name='a'>", "broken.xml")
    with pytest.raises(ValueError, match="broken.xml: not valid XML"):
        load_robot_spec(_write(tmp_path, GOOD.replace(str(ARM_DIR / "arm6.xml"), str(xml))))
    with pytest.raises(ValueError, match="valid robots: panda, .*xarm7, spotarm"):
        get_robot("arm7_of_nobody")


def test_entry_point_plugin_registers_its_arm(monkeypatch):
    """A package can ship arms through the `demojepa.robots` entry point group: the entry point
    names a callable that returns spec(s) (here a dict); a broken one fails with one line."""
    import importlib.metadata

    class EntryPoint:
        def __init__(self, name, load):
            self.name, self.value, self.load = name, f"plugin:{name}", load

    spec = {"name": "plugin_arm", "mjcf": str(ARM_DIR / "arm6.xml"), "gripper": "RethinkGripper",
            "home": [0.0, 0.234, 1.993, 0.0, 0.914, -1.571]}
    monkeypatch.delenv(ENV_VAR, raising=False)
    with restored_registry():
        for eps, expect in (([EntryPoint("arms", lambda: lambda: [spec])], None),
                            ([EntryPoint("broken", lambda: 1 / 0)], "entry point 'broken'")):
            registry._LOADED.discard(registry.ENTRY_POINT_GROUP)
            monkeypatch.setattr(importlib.metadata, "entry_points", lambda group, eps=eps: eps)
            if expect is None:
                assert get_robot("plugin_arm").gripper == "RethinkGripper"
            else:
                with pytest.raises(ValueError, match=expect):
                    get_robot("nobody")
