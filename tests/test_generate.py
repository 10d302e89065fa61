"""The generation stage end to end: determinism, resume after SIGKILL, re-render equality, CLI errors."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pipelines.camera import CameraSpec
from pipelines.generate import GenerateConfig, generate
from pipelines.rerender import render_store
from pipelines.store import EpisodeStore, StoreMismatchError

DJEPA = [sys.executable, "-m", "cli.app"]
SMALL = CameraSpec(width=48, height=48)


def small_cfg(**kw):
    return GenerateConfig(robot="panda", tasks=["pick_and_lift"], episodes=2, camera=SMALL, **kw)


@pytest.fixture(scope="module")
def store_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("gen") / "t.zarr"
    summary = generate(small_cfg(), str(path))
    assert summary.written == {"pick_and_lift": 2}
    return path


def test_generated_store_has_the_recorded_keys_and_shapes(store_path):
    s = EpisodeStore.open(str(store_path))
    assert s.n_episodes == 2 and not s.verify()
    ep = s.episode(0)
    n = len(ep["state"])
    assert ep["rgb"].shape == (n, 48, 48, 3) and ep["rgb"].dtype == np.uint8
    assert ep["state"].shape == (n, 7) and ep["action"].shape == (n, 7)
    assert ep["eef_pose"].shape == (n, 7) and ep["joint_pos"].shape == (n, 7)
    np.testing.assert_allclose(np.linalg.norm(ep["eef_pose"][:, 3:], axis=1), 1.0, atol=1e-5)  # wxyz unit
    assert 0.0 <= ep["gripper"].min() and ep["gripper"].max() <= 1.0
    np.testing.assert_allclose(ep["state"][1:, :3] - ep["state"][:-1, :3], ep["action"][:-1, :3], atol=1e-6)
    assert ep["gripper"][-1] > 0.2  # the cube is still held at the end
    meta = s.meta_table()
    assert list(meta["task"]) == ["pick_and_lift"] * 2 and all(meta["success"])


def test_same_command_gives_identical_store(store_path, tmp_path):
    again = tmp_path / "again.zarr"
    generate(small_cfg(), str(again))
    a, b = EpisodeStore.open(str(store_path)), EpisodeStore.open(str(again))
    for key in ("rgb", "state", "sim_state"):
        np.testing.assert_array_equal(a.frames(key), b.frames(key))


def test_rerender_from_stored_state_equals_live_frames(store_path, tmp_path):
    copy = tmp_path / "copy.zarr"
    generate(small_cfg(), str(copy))
    result = render_store(str(copy), size=48)
    s = EpisodeStore.open(str(copy))
    assert result["key"] == "rgb_48"
    np.testing.assert_array_equal(s.frames("rgb_48"), s.frames("rgb"))
    render_store(str(copy), size=64)
    s = EpisodeStore.open(str(copy))
    assert s.frames("rgb_64").shape[1:] == (64, 64, 3)
    # each rendered key's camera is recorded beside it; the recorded frames' camera is untouched
    assert s.attrs["rendered"]["rgb_48"]["width"] == 48 and s.attrs["rendered"]["rgb_64"]["width"] == 64
    assert s.attrs["camera"]["width"] == 48
    render_store(str(copy), size=64)                      # a render may replace its own key


@pytest.mark.parametrize("key, message", [("state", "rgb_<something>"), ("rgb", "the recorded frames"),
                                          ("action", "rgb_<something>")])
def test_render_never_overwrites_an_array_it_did_not_write(store_path, key, message):
    before = EpisodeStore.open(str(store_path))
    arrays = {k: before.frames(k).copy() for k in ("rgb", "state", "action")}
    r = subprocess.run(DJEPA + ["data", "render", str(store_path), "--size", "32", "--key", key],
                       capture_output=True, text=True)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr
    after = EpisodeStore.open(str(store_path))
    for k, v in arrays.items():
        np.testing.assert_array_equal(after.frames(k), v)
    assert after.attrs["camera"] == before.attrs["camera"]


def test_rerun_resumes_without_duplicates(store_path):
    before = EpisodeStore.open(str(store_path)).n_episodes
    summary = generate(small_cfg(), str(store_path))
    assert summary.written == {"pick_and_lift": 0} and summary.attempts == 0
    assert EpisodeStore.open(str(store_path)).n_episodes == before


def test_different_config_is_refused_unless_overwrite(store_path, tmp_path):
    with pytest.raises(StoreMismatchError, match="fps"):
        generate(small_cfg(fps=10), str(store_path))


def test_sigkill_then_rerun_ends_with_requested_episodes(tmp_path):
    path = tmp_path / "k.zarr"
    cmd = DJEPA + ["data", "generate", "--out", str(path), "--task", "pick_and_lift", "--episodes", "3", "--size", "32"]
    env = {**os.environ, "MUJOCO_GL": "egl"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline:
        time.sleep(0.2)
        try:
            if EpisodeStore.open(str(path)).n_episodes >= 1:
                break
        except Exception:
            continue
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    s = EpisodeStore.open(str(path))
    assert 1 <= s.n_episodes < 3 and not s.verify()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    s = EpisodeStore.open(str(path))
    ids = list(s.meta_table()["scene_id"])
    assert s.n_episodes == 3 and len(set(ids)) == 3 and not s.verify()
    assert s.n_frames == int(s.meta_table()["length"].sum())


@pytest.mark.parametrize(
    "args, message",
    [
        (["--robot", "franka"], "valid robots: panda"),
        (["--task", "make_coffee"], "valid tasks:"),
        (["--variation", "99"], "variations 0.."),
        (["--fps", "7"], "divide"),
        (["--size", "4"], "--size"),
    ],
)
def test_cli_bad_input_fails_before_work(tmp_path, args, message):
    out = tmp_path / "x.zarr"
    r = subprocess.run(DJEPA + ["data", "generate", "--out", str(out)] + args, capture_output=True, text=True)
    assert r.returncode == 2
    assert message in r.stderr.replace("\n", " ")
    assert not out.exists()


def test_cli_unwritable_output(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")  # a path below a regular file cannot be created, even by root
    out = blocker / "x.zarr"
    r = subprocess.run(DJEPA + ["data", "generate", "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 2 and "not writable" in " ".join(r.stderr.split())
    assert blocker.read_text() == "not a directory"


def test_cli_listings_and_inspect(store_path):
    robots = json.loads(subprocess.run(DJEPA + ["robots", "--json"], capture_output=True, text=True, check=True).stdout)
    assert {r["name"] for r in robots if r["supported"]} == {"panda", "sawyer", "ur5e", "iiwa", "kinova3", "jaco",
                                                             "xarm7", "spotarm"}
    tasks = json.loads(subprocess.run(DJEPA + ["tasks", "--json"], capture_output=True, text=True, check=True).stdout)
    assert "pick_and_lift" in {t["name"] for t in tasks}
    info = json.loads(subprocess.run(DJEPA + ["data", "inspect", str(store_path), "--json"], capture_output=True,
                                     text=True, check=True).stdout)
    for key in ("episodes", "frames", "robot", "fps", "keys", "tasks"):
        assert key in info
    assert info["episodes"] == 2 and info["robot"] == "panda" and info["healthy"]


def test_cli_inspect_reports_damage(store_path, tmp_path):
    import shutil

    broken = tmp_path / "broken.zarr"
    shutil.copytree(store_path, broken)
    root = broken / "data" / "rgb" / "c"
    chunks = [c for c in root.rglob("*") if c.is_file()]
    victim = max(chunks, key=lambda c: [int(p) for p in c.relative_to(root).parts])  # in the last episode
    victim.write_bytes(b"garbage")
    r = subprocess.run(DJEPA + ["data", "inspect", str(broken), "--json"], capture_output=True, text=True)
    assert r.returncode == 1
    assert json.loads(r.stdout)["problems"]


def test_cli_video_writes_mp4_and_png(store_path, tmp_path):
    r = subprocess.run(DJEPA + ["data", "video", str(store_path), "--episode", "1", "--out", str(tmp_path)],
                       capture_output=True, text=True, check=True)
    paths = json.loads(r.stdout)
    assert Path(paths["mp4"]).stat().st_size > 1000 and Path(paths["png"]).exists()


def test_ray_local_cluster_writes_the_same_episodes(store_path, tmp_path):
    pytest.importorskip("ray")
    path = tmp_path / "ray.zarr"
    summary = generate(small_cfg(), str(path), ray_address="local")
    assert summary.written == {"pick_and_lift": 2}
    a, b = EpisodeStore.open(str(store_path)), EpisodeStore.open(str(path))
    np.testing.assert_array_equal(a.frames("state"), b.frames("state"))
    assert list(a.meta_table()["scene_id"]) == list(b.meta_table()["scene_id"])


def test_two_workers_write_the_same_episodes_in_the_same_order(store_path, tmp_path):
    path = tmp_path / "w2.zarr"
    generate(small_cfg(), str(path), workers=2)
    a, b = EpisodeStore.open(str(store_path)), EpisodeStore.open(str(path))
    np.testing.assert_array_equal(a.frames("rgb"), b.frames("rgb"))


def _spawned_workers() -> list[int]:
    """Pids of this process's multiprocessing spawn workers (not its resource tracker)."""
    me, out = os.getpid(), []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if int(stat[1]) == me and b"spawn_main" in cmd:
            out.append(int(pid))
    return out


def test_a_killed_worker_changes_neither_the_episodes_nor_their_order(store_path, tmp_path):
    """A worker killed mid-scene: the pool restarts, its scenes run again, and the store equals the
    serial run's frame for frame, in the same order."""
    import threading

    def kill_one_worker():
        deadline = time.time() + 60
        while time.time() < deadline:
            pids = _spawned_workers()
            if pids:
                time.sleep(1.5)                 # inside its first scene
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])
                return
            time.sleep(0.05)

    killed: list[int] = []
    t = threading.Thread(target=kill_one_worker, daemon=True)
    t.start()
    path = tmp_path / "killed.zarr"
    summary = generate(small_cfg(), str(path), workers=2)
    t.join()
    assert killed and summary.written == {"pick_and_lift": 2}
    a, b = EpisodeStore.open(str(store_path)), EpisodeStore.open(str(path))
    assert a.meta_table()["scene_id"].tolist() == b.meta_table()["scene_id"].tolist()
    np.testing.assert_array_equal(a.frames("rgb"), b.frames("rgb"))


def test_config_file_errors_name_the_field(tmp_path):
    from pipelines.generate import load_config

    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: panda\nepisodez: 3\n")
    with pytest.raises(ValueError, match="episodez: unknown field"):
        load_config(str(bad))
    bad.write_text("episodes: three\n")
    with pytest.raises(ValueError, match="episodes: Input should be a valid integer"):
        load_config(str(bad))
    good = tmp_path / "good.yaml"
    good.write_text("tasks: [pick_and_lift]\nepisodes: 3\ncamera: {width: 64, height: 64}\n")
    cfg = load_config(str(good), episodes=5)
    assert cfg.episodes == 5 and cfg.camera.width == 64
    r = subprocess.run(DJEPA + ["data", "generate", "--out", str(tmp_path / "x.zarr"), "--config", str(bad)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "episodes" in r.stderr


def test_one_store_holds_tasks_of_different_state_sizes(tmp_path):
    path = tmp_path / "mixed.zarr"
    cfg = GenerateConfig(robot="panda", tasks=["pick_and_lift", "push_button"], episodes=1, camera=CameraSpec(width=32, height=32))
    generate(cfg, str(path))
    s = EpisodeStore.open(str(path))
    meta = s.meta_table()
    assert s.n_episodes == 2 and not s.verify()
    assert len(set(meta["sim_state_size"])) == 2  # the two scenes have different MuJoCo state sizes
    render_store(str(path), size=32, key="rgb_again")
    np.testing.assert_array_equal(EpisodeStore.open(str(path)).frames("rgb_again"), s.frames("rgb"))


def _damaged_copy(store_path, tmp_path, key: str, how: str):
    """A copy of the store with the first chunk of data/`key` (episode 0, not the last one) deleted
    or truncated to half its bytes."""
    import shutil

    broken = tmp_path / f"{key}_{how}.zarr"
    shutil.copytree(store_path, broken)
    victim = min((c for c in (broken / "data" / key / "c").rglob("*") if c.is_file()),
                 key=lambda c: [int(p) for p in c.relative_to(broken / "data" / key / "c").parts])
    if how == "deleted":
        victim.unlink()
    else:
        victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    return broken


@pytest.mark.parametrize("key, how", [("rgb", "deleted"), ("rgb", "truncated"), ("sim_state", "truncated")])
def test_damage_anywhere_is_named_by_inspect_and_refused_by_every_reader(store_path, tmp_path, key, how):
    """Damage outside the last episode: `inspect` names it; video, export, render and training refuse
    the store in one line (never a traceback, never missing frames read as zeros) and write nothing."""
    from typer.testing import CliRunner

    from cli.app import app

    broken = _damaged_copy(store_path, tmp_path, key, how)
    runner = CliRunner()
    r = runner.invoke(app, ["data", "inspect", str(broken), "--json"])
    assert r.exit_code == 1 and any(f"data/{key}" in p for p in json.loads(r.stdout)["problems"])
    out = tmp_path / "out"
    out.mkdir()
    readers = [["data", "render", str(broken), "--size", "32"]]    # render reads sim_state, the rest rgb
    if key == "rgb":
        readers = [["data", "video", str(broken), "-e", "0", "-o", str(out / "video")],
                    ["data", "export", str(broken), str(out / "x.hdf5"), "-f", "robomimic"],
                    ["train", "encoder", "--store", str(broken), "--out", str(out / "enc"), "--max-steps", "1"]]
    for args in readers:
        r = runner.invoke(app, args)
        assert r.exit_code == 2 and isinstance(r.exception, SystemExit), (args, r.output)
        assert "damaged" in r.output and f"data/{key}" in r.output, (args, r.output)
        assert not [f for f in out.rglob("*") if f.is_file()], (args, sorted(out.rglob("*")))
    assert "rgb_32" not in EpisodeStore.open(str(broken)).keys
