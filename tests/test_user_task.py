"""A user's task from one file outside the package (tests/user_task/hover.py), registered without
editing the package: through DJEPA_TASKS, seen by the worker processes of a real generation."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipelines import tasks as registry

HOVER = str(Path(__file__).with_name("user_task") / "hover.py")


@pytest.fixture
def user_tasks(monkeypatch):
    """The registry as it was, after the test (user tasks removed, DJEPA_TASKS restored)."""
    monkeypatch.delenv(registry.USER_TASKS_ENV, raising=False)
    registry.all_tasks()                                   # the built-in tasks loaded before the snapshot
    before, modules = dict(registry.TASKS), dict(registry._user_modules)
    yield
    registry.TASKS.clear()
    registry.TASKS.update(before)
    registry._user_modules.clear()
    registry._user_modules.update(modules)


def test_a_task_file_registers_and_generates_with_workers(user_tasks, tmp_path):
    from pipelines.camera import CameraSpec
    from pipelines.generate import GenerateConfig, generate
    from pipelines.store import EpisodeStore

    assert registry.add_task_module(HOVER) == ["hover"]
    assert os.environ[registry.USER_TASKS_ENV] == HOVER                 # what worker processes read
    assert registry.get_task("hover").describe()["origin"] == f"user: {HOVER}"
    summary = generate(GenerateConfig(tasks=["hover"], episodes=2, camera=CameraSpec(width=32, height=32)),
                       str(tmp_path / "hover.zarr"), workers=2)         # spawned workers import hover.py
    assert summary.written == {"hover": 2}
    store = EpisodeStore.open(str(tmp_path / "hover.zarr"), mode="r")
    assert store.meta_table()["task"].tolist() == ["hover", "hover"] and all(store.meta_table()["success"])


def test_bad_task_modules_are_named(user_tasks, tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        registry.load_task_module(str(tmp_path / "missing.py"))
    broken = tmp_path / "broken.py"
    broken.write_text("def oops(:\n")
    with pytest.raises(ValueError, match="broken.py: SyntaxError"):
        registry.load_task_module(str(broken))
    empty = tmp_path / "empty.py"
    empty.write_text("X = 1\n")
    with pytest.raises(ValueError, match="registers no task"):
        registry.load_task_module(str(empty))
    twice = tmp_path / "twice.py"
    twice.write_text("from pipelines.tasks import register\nfrom pipelines.tasks.reach import Reach\n"
                     "@register\nclass Mine(Reach):\n    pass\n")
    with pytest.raises(ValueError, match="'reach' is registered twice"):
        registry.load_task_module(str(twice))


def test_the_cli_lists_a_user_task_and_names_a_bad_one(tmp_path):
    env = {**os.environ, registry.USER_TASKS_ENV: HOVER}
    r = subprocess.run([sys.executable, "-m", "cli.app", "tasks", "--json"], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert "hover" in [t["name"] for t in json.loads(r.stdout)]
    env[registry.USER_TASKS_ENV] = str(tmp_path / "nope.py")
    r = subprocess.run([sys.executable, "-m", "cli.app", "tasks"], capture_output=True, text=True, env=env)
    assert r.returncode == 2 and "nope.py: no such file" in r.stderr and "Traceback" not in r.stderr
