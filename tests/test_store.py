"""The Zarr v3 episode store: layout, round trip, crash safety, resume, damage detection."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import zarr

from pipelines.store import commit as store_commit
from pipelines.store.episodes import LIFT_M
from pipelines.store import (FORMAT, ORIENTATION, EpisodeStore, StoreError, StoreMismatchError,
                             scene_id, verify_store)

REPO = Path(__file__).resolve().parents[1]
ATTRS = {"robot": "panda", "fps": 5, "camera": {"width": 16, "height": 16, "fovy": 45.0},
         "config": {"tasks": ["lift", "push"], "camera": {"width": 16}, "seed": 0}}


def make_episode(i: int, length: int | None = None) -> tuple[dict, dict]:
    """Deterministic random episode number `i` of several keys and dtypes."""
    rng = np.random.default_rng(1000 + i)
    L = length if length is not None else 4 + i % 5
    data = {
        "rgb": rng.integers(0, 256, (L, 16, 16, 3), dtype=np.uint8),
        "state": rng.normal(size=(L, 7)).astype(np.float32),
        "action": rng.normal(size=(L, 7)).astype(np.float32),
        "joint_pos": rng.normal(size=(L, 7)),
        "gripper": rng.uniform(size=L).astype(np.float32),
        "object_pose": rng.normal(size=(L, 2, 7)).astype(np.float32),
        "sim_state": rng.normal(size=(L, 23)),
    }
    meta = {"task": ["lift", "push"][i % 2], "variation": i % 3, "seed": i, "success": i % 4 != 3,
            "planner_time": 0.5 * i}
    return data, meta


def assert_episode_equal(got: dict, want: dict) -> None:
    assert sorted(got) == sorted(want)
    for k in want:
        assert got[k].dtype == want[k].dtype, k
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)


@pytest.fixture
def path(tmp_path) -> Path:
    return tmp_path / "episodes.zarr"


def filled(path: Path, n: int) -> EpisodeStore:
    st = EpisodeStore.create(path, ATTRS)
    for i in range(n):
        st.append_episode(*make_episode(i))
    return st


# ------------------------------------------------------------------------------ round trip
def test_round_trip(path):
    with filled(path, 3) as st:
        assert st.n_episodes == 3
    st = EpisodeStore.open(path)
    lengths = [len(make_episode(i)[0]["rgb"]) for i in range(3)]
    assert st.episode_ends.tolist() == np.cumsum(lengths).tolist()
    assert st.episode_ends.dtype == np.int64
    assert st.n_frames == sum(lengths) and len(st) == 3
    assert st.keys == sorted(make_episode(0)[0])
    for i in range(3):
        assert_episode_equal(st.episode(i), make_episode(i)[0])
    assert_episode_equal(st.episode(-1), make_episode(2)[0])
    assert st.episode_slice(1) == slice(lengths[0], lengths[0] + lengths[1])
    np.testing.assert_array_equal(st.frames("state", 2, 6),
                                  np.concatenate([make_episode(i)[0]["state"] for i in range(3)])[2:6])
    t = st.meta_table()
    assert t["task"].tolist() == ["lift", "push", "lift"]
    assert t["variation"].tolist() == [0, 1, 2] and t["seed"].tolist() == [0, 1, 2]
    assert t["length"].tolist() == lengths and t["success"].dtype == bool
    assert t["scene_id"].tolist() == [scene_id(m["task"], m["variation"], m["seed"])
                                      for m in (make_episode(i)[1] for i in range(3))]
    np.testing.assert_allclose(t["planner_time"], [0.0, 0.5, 1.0])
    assert st.has_scene("push", 1, 1) and not st.has_scene("push", 1, 2)
    assert st.scene_ids() == {"lift/v0/s0", "push/v1/s1", "lift/v2/s2"}
    with pytest.raises(IndexError):
        st.episode(3)
    with pytest.raises(IndexError):
        st.frames("rgb", 0, st.n_frames + 1)
    assert st.verify() == []


def test_layout_is_diffusion_policy_replay_buffer(path):
    filled(path, 2).close()
    root = zarr.open_group(path, mode="r")
    assert root.attrs["format"] == FORMAT and root.attrs["orientation"] == ORIENTATION
    assert root.attrs["robot"] == "panda" and root.attrs["fps"] == 5
    assert root.attrs["camera"]["width"] == 16 and "zarr" in root.attrs["package_versions"]
    assert root.attrs["config"] == ATTRS["config"]
    assert root["meta/episode_ends"].dtype == np.int64
    assert root["data/rgb"].shape[1:] == (16, 16, 3) and root["data/rgb"].dtype == np.uint8
    assert root["data/sim_state"].dtype == np.float64 and root["data/state"].dtype == np.float32
    assert root["data/rgb"].chunks[1:] == (16, 16, 3)
    meta = json.loads((path / "meta/episode_task/zarr.json").read_text())
    assert meta["data_type"] == "string" and meta["zarr_format"] == 3


def test_canonical_dtypes_and_all_black_frames(path):
    data, meta = make_episode(0)
    data["state"] = data["state"].astype(np.float64)  # stored as float32
    data["rgb"][:] = 0                                 # chunks equal to the fill value are still written
    with EpisodeStore.create(path, ATTRS) as st:
        st.append_episode(data, meta)
    st = EpisodeStore.open(path)
    assert st.episode(0)["state"].dtype == np.float32
    assert st.verify() == []


def test_episode_validation(path):
    st = filled(path, 1)
    data, meta = make_episode(1)
    with pytest.raises(StoreError, match=r"missing \['sim_state'\], extra \['depth'\]"):
        st.append_episode({**{k: v for k, v in data.items() if k != "sim_state"}, "depth": data["gripper"]}, meta)
    with pytest.raises(StoreError, match="frame shape"):
        st.append_episode({**data, "rgb": np.zeros((len(data["state"]), 8, 8, 3), np.uint8)}, meta)
    with pytest.raises(StoreError, match="same length"):
        st.append_episode({**data, "state": data["state"][:-1]}, meta)
    with pytest.raises(StoreError, match="needs 'success'"):
        st.append_episode(data, {k: v for k, v in meta.items() if k != "success"})
    with pytest.raises(StoreError, match="meta fields"):
        st.append_episode(data, {**meta, "extra": 1})
    with pytest.raises(StoreError, match="length"):
        st.append_episode(data, {**meta, "length": 99})
    with pytest.raises(StoreError, match="at least one frame"):
        st.append_episode({k: v[:0] for k, v in data.items()}, meta)
    assert st.n_episodes == 1 and st.verify() == []
    with pytest.raises(StoreError, match="read-only"):
        EpisodeStore.open(path, "r").append_episode(data, meta)


# ------------------------------------------------------------------------------ resume
class Killed(BaseException):
    """Stands in for the process dying at a given point."""


def test_resume_after_kill_before_commit(path, monkeypatch):
    st = filled(path, 2)
    frames_before = st.n_frames

    def die(*a, **k):
        raise Killed

    monkeypatch.setattr(store_commit, "commit_value", die)
    with pytest.raises(Killed):
        st.append_episode(*make_episode(2))   # data rows and meta written, episode_ends not
    st.close()                                # the dead process' lock goes with it
    monkeypatch.undo()

    raw = zarr.open_group(path, mode="r")
    assert raw["data/rgb"].shape[0] > frames_before and raw["meta/episode_task"].shape[0] == 3
    reader = EpisodeStore.open(path)
    assert reader.n_episodes == 2 and reader.n_frames == frames_before
    assert not reader.has_scene("lift", 2, 2)

    with EpisodeStore.create(path, ATTRS) as st:   # the rerun: same config -> resume
        assert st.n_episodes == 2
        assert raw["data/rgb"].shape[0] == frames_before  # trimmed
        assert zarr.open_group(path, mode="r")["meta/episode_task"].shape[0] == 2
        assert st.verify() == []
        assert st.append_episode(*make_episode(2)) == 2
        assert st.append_episode(*make_episode(3)) == 3
    st = EpisodeStore.open(path)
    assert st.n_episodes == 4 and st.verify() == []
    for i in range(4):
        assert_episode_equal(st.episode(i), make_episode(i)[0])
    assert st.meta_table()["seed"].tolist() == [0, 1, 2, 3]


def test_kill_during_first_episode(path, monkeypatch):
    st = EpisodeStore.create(path, ATTRS)
    monkeypatch.setattr(store_commit, "commit_value", lambda *a, **k: (_ for _ in ()).throw(Killed))
    with pytest.raises(Killed):
        st.append_episode(*make_episode(0))
    st.close()
    monkeypatch.undo()
    assert EpisodeStore.open(path).n_episodes == 0
    # ... and killed while creating an array: a directory with only zarr's temp file in it
    (path / "data/half").mkdir()
    (path / "data/half/zarr.json.1f2e.partial").write_text("{")
    with EpisodeStore.open(path, "a") as st:
        assert not (path / "data/half").exists()
        assert st.verify() == []
        st.append_episode(*make_episode(5))
    assert_episode_equal(EpisodeStore.open(path).episode(0), make_episode(5)[0])


def test_interrupted_two_step_commit_is_trimmed(path):
    filled(path, 2).close()
    ends = zarr.open_array(path / "meta/episode_ends", mode="r+")
    ends.resize((3,))  # grown, value never written: reads as 0
    assert EpisodeStore.open(path).n_episodes == 2
    assert any("not strictly increasing" in p for p in verify_store(path))
    with EpisodeStore.open(path, "a") as st:
        assert st.n_episodes == 2 and st.verify() == []


def test_single_writer(path):
    st = filled(path, 1)
    with pytest.raises(StoreError, match="another process"):
        EpisodeStore.open(path, "a")
    assert EpisodeStore.open(path, "r").n_episodes == 1   # readers are welcome
    st.close()
    EpisodeStore.open(path, "a").close()


SIGKILL_CHILD = textwrap.dedent("""
    import sys
    sys.path.insert(0, sys.argv[2])
    from tests.test_store import ATTRS, make_episode
    from pipelines.store import EpisodeStore
    st = EpisodeStore.create(sys.argv[1], ATTRS)
    i = st.n_episodes
    while True:
        st.append_episode(*make_episode(i, length=40))
        print(i, flush=True)
        i += 1
""")


def test_sigkill_mid_write_leaves_consistent_store(path):
    child = subprocess.Popen([sys.executable, "-c", SIGKILL_CHILD, str(path), str(REPO)],
                             stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        for _ in range(3):
            line = child.stdout.readline()
            assert line, "writer died early"
        time.sleep(0.013)  # land somewhere inside a later episode's writes
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(timeout=10)
        child.stdout.close()
    st = EpisodeStore.open(path)
    n = st.n_episodes
    assert n >= 3 and st.verify() == []
    for i in range(n):
        assert_episode_equal(st.episode(i), make_episode(i, length=40)[0])
    with EpisodeStore.open(path, "a") as st:
        assert st.n_episodes == n and st.verify() == []
        raw = zarr.open_group(path, mode="r")
        assert raw["data/rgb"].shape[0] == st.n_frames == 40 * n
        assert st.append_episode(*make_episode(n, length=40)) == n
    assert EpisodeStore.open(path).meta_table()["seed"].tolist() == list(range(n + 1))


# ------------------------------------------------------------------------------ create / open
def test_config_mismatch_refused_then_overwritten(path):
    filled(path, 2).close()
    other = {**ATTRS, "config": {**ATTRS["config"], "camera": {"width": 32}, "tasks": ["lift"]}}
    with pytest.raises(StoreMismatchError, match="--overwrite") as err:
        EpisodeStore.create(path, other)
    assert "config.camera.width: store has 16, requested 32" in str(err.value)
    assert set(err.value.fields) == {"config.camera.width", "config.tasks"}
    assert isinstance(err.value, ValueError)
    with pytest.raises(StoreMismatchError, match="robot"):
        EpisodeStore.create(path, {**ATTRS, "robot": "sawyer"})
    assert EpisodeStore.open(path).n_episodes == 2          # untouched
    with EpisodeStore.create(path, other, overwrite=True) as st:
        assert st.n_episodes == 0 and st.attrs["config"]["camera"] == {"width": 32}
    # tuples and lists in a config compare equal (both are JSON lists)
    EpisodeStore.create(path, {**other, "config": {**other["config"], "tasks": ("lift",)}}).close()


def test_create_refuses_foreign_paths(tmp_path):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "keep.txt").write_text("precious")
    for overwrite in (False, True):
        with pytest.raises(StoreError, match="not a Zarr store"):
            EpisodeStore.create(d, ATTRS, overwrite=overwrite)
    assert (d / "keep.txt").read_text() == "precious"
    zarr.open_group(tmp_path / "other.zarr", mode="w").attrs["format"] = "something-else"
    with pytest.raises(StoreError, match="--overwrite"):
        EpisodeStore.create(tmp_path / "other.zarr", ATTRS)
    EpisodeStore.create(tmp_path / "other.zarr", ATTRS, overwrite=True).close()
    with pytest.raises(StoreError, match="need 'config'"):
        EpisodeStore.create(tmp_path / "x.zarr", {"robot": "panda", "fps": 5})


def test_unwritable_path(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(StoreError, match=str(blocker / "s.zarr")):
        EpisodeStore.create(blocker / "s.zarr", ATTRS)


def test_open_errors(tmp_path):
    with pytest.raises(StoreError, match="does not exist"):
        EpisodeStore.open(tmp_path / "nope.zarr")
    (tmp_path / "plain").mkdir()
    with pytest.raises(StoreError, match="not a Zarr v3 episode store"):
        EpisodeStore.open(tmp_path / "plain")
    zarr.open_group(tmp_path / "g.zarr", mode="w")
    with pytest.raises(StoreError, match="not a djepa episode store"):
        EpisodeStore.open(tmp_path / "g.zarr")
    with pytest.raises(ValueError, match="mode"):
        EpisodeStore.open(tmp_path / "g.zarr", "w")


# ------------------------------------------------------------------------------ damage
def test_verify_truncated_array(path):
    filled(path, 3).close()
    zarr.open_array(path / "data/state", mode="r+").resize((5, 7))
    problems = verify_store(path)
    assert any("data/state" in p and "truncated" in p for p in problems), problems
    assert EpisodeStore.open(path).n_episodes == 1   # readers only see what is intact
    with pytest.raises(StoreError, match="damaged"):
        EpisodeStore.open(path, "a")


def test_verify_deleted_chunk(path):
    st = filled(path, 3)
    (path / "data/rgb/c/0/0/0/0").unlink()
    problems = st.verify()
    assert any("data/rgb" in p and "missing" in p for p in problems), problems


def test_verify_corrupt_chunk(path):
    st = filled(path, 3)
    (path / "data/sim_state/c/0/0").write_bytes(b"\x00garbage" * 10)
    problems = st.verify()
    assert any("data/sim_state" in p and "decode" in p for p in problems), problems


def test_verify_non_monotonic_episode_ends(path):
    filled(path, 3).close()
    ends = zarr.open_array(path / "meta/episode_ends", mode="r+")
    ends[1] = ends[0]
    problems = verify_store(path)
    assert any("episode_ends is not strictly increasing" in p for p in problems), problems
    ends[:] = [-1, 5, 9]
    assert any("episode_ends[0] = -1" in p for p in verify_store(path))


def test_verify_short_meta_field(path):
    filled(path, 3).close()
    zarr.open_array(path / "meta/episode_success", mode="r+").resize((2,))
    problems = verify_store(path)
    assert any("meta/episode_success has 2 entries" in p for p in problems), problems


def test_verify_missing_or_corrupt_zarr_json(path):
    st = filled(path, 2)
    (path / "data/action/zarr.json").write_text("{not json")
    assert any("data/action/zarr.json" in p for p in st.verify())
    (path / "data/action/zarr.json").unlink()
    assert any("data/action/zarr.json" in p for p in st.verify())
    (path / "zarr.json").unlink()
    assert "not a Zarr v3 episode store" in verify_store(path)[0]
    with pytest.raises(StoreError):
        EpisodeStore.open(path)


def test_disk_full_mid_episode(path, monkeypatch):
    st = filled(path, 2)
    calls = {"n": 0}
    real_set = zarr.storage.LocalStore.set

    async def full_after_3(self, key, value):
        calls["n"] += 1
        if calls["n"] > 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return await real_set(self, key, value)

    monkeypatch.setattr(zarr.storage.LocalStore, "set", full_after_3)
    with pytest.raises(StoreError, match="remains readable up to episode 1") as err:
        st.append_episode(*make_episode(2))
    assert "No space left" in str(err.value)
    assert st.n_episodes == 2
    monkeypatch.undo()
    st.close()
    reader = EpisodeStore.open(path)
    assert reader.n_episodes == 2 and reader.verify() == []
    with EpisodeStore.open(path, "a") as st:
        assert st.verify() == []
        st.append_episode(*make_episode(2))
    st = EpisodeStore.open(path)
    assert st.n_episodes == 3
    assert_episode_equal(st.episode(2), make_episode(2)[0])


# ------------------------------------------------------------------------------ summary, arrays
def test_summary(path):
    st = filled(path, 4)
    s = st.summary()
    assert s["robot"] == "panda" and s["fps"] == 5 and s["resolution"] == [16, 16]
    assert s["episodes"] == 4 and s["frames"] == st.n_frames and s["path"] == str(path)
    assert s["keys"] == sorted(make_episode(0)[0])
    # episodes 0, 2 are lift (both succeed); 1, 3 push (3 fails); no `kind` meta: all are demos
    assert s["tasks"] == {"lift": {"episodes": 2, "success": 1.0, "demo": 2, "play": 0, "play_lifted": 0, "onpolicy": 0},
                          "push": {"episodes": 2, "success": 0.5, "demo": 2, "play": 0, "play_lifted": 0, "onpolicy": 0}}
    json.dumps(s)


def test_summary_counts_play_episodes_that_lift_an_object(path):
    """`play_lifted`: play episodes in which one of the episode's own objects rises more than LIFT_M
    above where it started; a demo's lift, a smaller rise and a padding row's do not count."""
    st = EpisodeStore.create(path, ATTRS)
    rises = [("play", 2, 0, 0.05), ("play", 2, 1, 0.02), ("play", 1, 1, 0.10), ("demo", 2, 0, 0.05), ("play", 2, 1, 0.04)]
    for i, (kind, n_obj, obj, rise) in enumerate(rises):
        data, meta = make_episode(i, length=6)
        data["object_pose"][:] = 0.0
        data["object_pose"][:, :, 2] = 0.8
        data["object_pose"][3:, obj, 2] += rise
        st.append_episode(data, {**meta, "task": "lift", "kind": kind, "n_objects": n_obj})
    t = st.summary()["tasks"]["lift"]
    assert LIFT_M == 0.03 and (t["play"], t["demo"], t["play_lifted"]) == (4, 1, 2)


def test_write_array_adds_and_replaces(path):
    st = filled(path, 2)
    n = st.n_frames
    big = np.arange(n * 4 * 4 * 3, dtype=np.uint64).reshape(n, 4, 4, 3).astype(np.uint8)
    st.write_array("rgb_4", big)
    np.testing.assert_array_equal(st.frames("rgb_4"), big)
    st.write_array("rgb_4", big[::-1])                      # replace
    np.testing.assert_array_equal(EpisodeStore.open(path).frames("rgb_4"), big[::-1])
    assert "rgb_4" in st.keys and st.verify() == []
    assert not (path / "_staging").exists()
    with pytest.raises(StoreError, match="wrote 1 rows"):
        st.write_array("rgb_4", big[:1])
    np.testing.assert_array_equal(st.frames("rgb_4"), big[::-1])  # unchanged
    with pytest.raises(RuntimeError):
        with st.array_writer("extra", (2,), np.float32) as w:
            w.write(np.zeros((1, 2)))
            raise RuntimeError("render crashed")
    assert "extra" not in EpisodeStore.open(path).keys
    # later episodes must carry the new key
    with pytest.raises(StoreError, match=r"missing \['rgb_4'\]"):
        st.append_episode(*make_episode(2))
    data, meta = make_episode(2)
    st.append_episode({**data, "rgb_4": np.zeros((len(data["rgb"]), 4, 4, 3), np.uint8)}, meta)
    assert st.verify() == []


def test_write_array_streaming_and_kill_between_renames(path):
    st = filled(path, 3)
    with st.array_writer("rgb_8", (8, 8, 3), np.uint8) as w:
        for i in range(st.n_episodes):
            w.write(st.episode(i)["rgb"][:, ::2, ::2])
    np.testing.assert_array_equal(st.frames("rgb_8"), st.frames("rgb")[:, ::2, ::2])
    st.close()
    # a writer killed after moving the old array aside and before moving the new one in
    (path / "_staging").mkdir()
    os.replace(path / "data/rgb_8", path / "_staging/rgb_8.old")
    with EpisodeStore.open(path, "a") as st:
        assert "rgb_8" in st.keys and st.verify() == []
        assert not (path / "_staging").exists()
