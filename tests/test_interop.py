"""Import / export: robomimic and ALOHA HDF5 written here, exact round trips, LeRobot v3 layout checked
field by field, and every bad input the importers must refuse."""

import json
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipelines.camera import CameraSpec
from pipelines.generate import GenerateConfig, generate
from pipelines.interop.aloha import import_aloha
from pipelines.interop.common import ImportFormatError
from pipelines.interop.lerobot import export_lerobot, import_lerobot
from pipelines.interop.robomimic import export_robomimic, import_robomimic
from pipelines.store import EpisodeStore

DJEPA = [sys.executable, "-m", "cli.app"]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("io") / "panda.zarr"
    generate(GenerateConfig(robot="panda", tasks=["pick_and_lift", "push_button"], episodes=1,
                            camera=CameraSpec(width=32, height=32)), str(path))
    return path


def write_robomimic(path, lengths=(12, 10), image=True, eef=True, bad=None):
    """A robosuite-style robomimic file: eef quaternions xyzw, two-finger gripper qpos."""
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": 20}})
        data.attrs["total"] = sum(lengths)
        for i, n in enumerate(lengths):
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = n
            obs = g.create_group("obs")
            if image:
                obs["agentview_image"] = rng.integers(0, 255, (n, 16, 16, 3), dtype=np.uint8) \
                    if bad != ("dtype", i) else rng.random((n, 16, 16, 3))
            if eef:
                obs["robot0_eef_pos"] = np.cumsum(rng.normal(0, 0.01, (n, 3)), 0) + [0.0, 0.0, 1.0]
                if bad != ("missing", i):
                    obs["robot0_eef_quat"] = Rotation.from_euler("xyz", rng.normal(0, 0.1, (n, 3))).as_quat()  # xyzw
                width = np.linspace(0.08, 0.02, n)
                obs["robot0_gripper_qpos"] = np.stack([width / 2, -width / 2], axis=1)
                obs["robot0_joint_pos"] = rng.normal(0, 1, (n, 7))
            g["actions"] = rng.uniform(-1, 1, (n, 7))
            g["states"] = rng.normal(0, 1, (n, 30))
    return path


def test_robomimic_import_maps_poses_and_gripper_to_our_state(tmp_path):
    src = write_robomimic(tmp_path / "lift.hdf5")
    summary = import_robomimic(str(src), str(tmp_path / "s.zarr"), robot="panda", fps=10, size=8)
    assert summary.episodes == 2 and summary.keys_used["state"].startswith("obs/robot0_eef_pos")
    s = EpisodeStore.open(str(tmp_path / "s.zarr"))
    ep = s.episode(0)
    with h5py.File(src) as f:
        obs = f["data/demo_0/obs"]
        idx = np.arange(0, 12, 2)  # 20 fps -> 10 fps
        np.testing.assert_allclose(ep["state"][:, :3], obs["robot0_eef_pos"][()][idx], atol=1e-6)
        rpy = Rotation.from_quat(obs["robot0_eef_quat"][()][idx]).as_euler("xyz")
        np.testing.assert_allclose(ep["state"][:, 3:6], rpy, atol=1e-6)
        np.testing.assert_allclose(ep["native_action"], f["data/demo_0/actions"][()][idx], atol=1e-6)
    assert ep["rgb"].shape == (6, 8, 8, 3) and s.attrs["fps"] == 10
    grip = ep["state"][:, 6]
    assert grip[0] == pytest.approx(0.0, abs=1e-6) and np.all(np.diff(grip) > 0)  # widest = open = 0
    d = np.diff(ep["state"], axis=0)  # actions follow DESIGN.md: deltas of our states
    np.testing.assert_allclose(ep["action"][:-1, [0, 1, 2, 6]], d[:, [0, 1, 2, 6]], atol=1e-6)
    assert "native_state" in ep and "sim_state" not in ep  # another model's MuJoCo states stay apart


def test_robosuite_gripper_is_read_from_the_recorded_command(tmp_path):
    """A file as robosuite's `gather_demonstrations_as_hdf5` + robomimic's `dataset_states_to_obs.py`
    write it: the Panda starts half-open (0.042 m between the fingers), narrower than around a
    grasped cube (0.061 m, demo 0) or wider than around a thin object (0.030 m, demo 1); the gripper
    command actions[:, -1] (-1 open, +1 close) says what the finger widths cannot."""
    src = write_robomimic(tmp_path / "lift.hdf5", lengths=(12, 10))
    with h5py.File(src, "r+") as f:
        for i, n in enumerate((12, 10)):
            g = f[f"data/demo_{i}"]
            closed = np.arange(n) >= n // 2
            width = np.where(closed, 0.061 if i == 0 else 0.030, 0.042)
            del g["obs/robot0_gripper_qpos"]
            g["obs/robot0_gripper_qpos"] = np.stack([width / 2, -width / 2], axis=1)
            a = g["actions"][()]
            a[:, -1] = np.where(closed, 1.0, -1.0)
            g["actions"][...] = a
    summary = import_robomimic(str(src), str(tmp_path / "s.zarr"), robot="panda")
    assert "actions[:, -1]" in summary.keys_used["state"]
    s = EpisodeStore.open(str(tmp_path / "s.zarr"))
    for i, n in enumerate((12, 10)):
        grip = s.episode(i)["state"][:, 6]
        np.testing.assert_array_equal(grip, (np.arange(n) >= n // 2).astype(np.float32))   # open idle, closed holding


def test_raw_robosuite_demo_file_says_how_to_get_an_importable_one(tmp_path):
    path = tmp_path / "demo.hdf5"
    with h5py.File(path, "w") as f:   # gather_demonstrations_as_hdf5: states + actions, no obs
        g = f.create_group("data/demo_1")
        g["states"] = np.zeros((5, 30))
        g["actions"] = np.zeros((5, 7))
        g.create_group("obs")
    with pytest.raises(ImportFormatError, match="dataset_states_to_obs.py"):
        import_robomimic(str(path), str(tmp_path / "x.zarr"), robot="panda")
    assert not (tmp_path / "x.zarr").exists()


def test_exported_env_args_build_the_robosuite_environment(tmp_path):
    """A store of a task robosuite has (`lift`): robosuite's own `make` builds the environment from
    the exported env_args, as a robomimic rollout does."""
    import robosuite

    path = tmp_path / "lift.zarr"
    generate(GenerateConfig(robot="panda", tasks=["lift"], episodes=1, camera=CameraSpec(width=32, height=32)), str(path))
    export_robomimic(str(path), str(tmp_path / "lift.hdf5"))
    with h5py.File(tmp_path / "lift.hdf5") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
    assert env_args["env_name"] == "Lift"
    env = robosuite.make(env_args["env_name"], **env_args["env_kwargs"], has_renderer=False,
                         has_offscreen_renderer=False, use_camera_obs=False)
    assert [r.name for r in env.robots] == ["Panda"]
    env.close()


def test_observation_only_file_imports_as_an_action_free_store(tmp_path):
    src = write_robomimic(tmp_path / "video.hdf5", eef=False)
    summary = import_robomimic(str(src), str(tmp_path / "v.zarr"), robot="ur5e")
    keys = EpisodeStore.open(str(tmp_path / "v.zarr")).keys
    assert "rgb" in keys and "state" not in keys and "action" not in keys
    assert "state" in summary.skipped


def _aloha(path, n=10, compress=False):
    rng = np.random.default_rng(1)
    qpos = rng.uniform(0, 1, (n, 14)).astype(np.float32)
    yy, xx = np.mgrid[0:24, 0:32]
    images = np.stack([np.stack([xx * 8, yy * 10, (xx + yy + 4 * t) * 4], -1) for t in range(n)]).astype(np.uint8)
    with h5py.File(path, "w") as f:
        f.attrs["sim"] = True
        f.attrs["compress"] = compress
        f["action"] = rng.normal(0, 1, (n, 14)).astype(np.float32)
        f["observations/qpos"] = qpos
        f["observations/qvel"] = np.zeros((n, 14), np.float32)
        if compress:
            import cv2

            enc = [cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].reshape(-1) for im in images]
            pad = max(len(e) for e in enc)
            f["observations/images/top"] = np.stack([np.pad(e, (0, pad - len(e))) for e in enc])
            f["compress_len"] = np.array([[len(e) for e in enc]], dtype=np.float32)
        else:
            f["observations/images/top"] = images
    return qpos, images


@pytest.mark.parametrize("compress", [False, True])
def test_aloha_import_joints_grippers_images(tmp_path, compress):
    d = tmp_path / "aloha"
    d.mkdir()
    qpos, images = _aloha(d / "episode_0.hdf5", compress=compress)
    _aloha(d / "episode_1.hdf5", compress=compress)
    summary = import_aloha([str(d)], str(tmp_path / "a.zarr"), fps=25)
    assert summary.episodes == 2
    ep = EpisodeStore.open(str(tmp_path / "a.zarr")).episode(0)
    idx = np.arange(0, 10, 2)  # 50 -> 25 fps
    np.testing.assert_array_equal(ep["joint_pos"], qpos[idx])
    np.testing.assert_allclose(ep["gripper"], 1 - qpos[idx][:, [6, 13]], atol=1e-6)
    err = np.abs(ep["rgb"].astype(int) - images[idx]).mean()
    assert (err == 0) if not compress else (err < 3)  # JPEG quality 95
    assert "state" not in ep


def test_robomimic_export_then_import_is_exact(store, tmp_path):
    out = tmp_path / "x.hdf5"
    result = export_robomimic(str(store), str(out))
    with h5py.File(out) as f:
        train = [s.decode() for s in f["mask/train"][()]]
        valid = [s.decode() for s in f["mask/valid"][()]]
        assert sorted(train + valid, key=lambda s: int(s[5:])) == ["demo_0", "demo_1"] and not set(train) & set(valid)
        assert f["data"].attrs["total"] == result["frames"]
        env_args = json.loads(f["data"].attrs["env_args"])
        assert env_args["type"] == 1 and env_args["env_kwargs"]["robots"] == ["Panda"]   # robosuite's class name
        assert f["data/demo_0/obs/agentview_image"].dtype == np.uint8
        for name in train + valid:   # what robomimic's SequenceDataset reads (load_next_obs=True by default)
            g = f[f"data/{name}"]
            assert set(g["next_obs"].keys()) == set(g["obs"].keys())
            for k in g["obs"]:
                o, nx = g["obs"][k][()], g["next_obs"][k][()]
                assert nx.shape == o.shape and np.array_equal(nx[:-1], o[1:]) and np.array_equal(nx[-1], o[-1])
            r = g["rewards"][()]   # robosuite's sparse reward: 1 where the task check holds, at least at the end
            assert r.shape == (g.attrs["num_samples"],) and set(np.unique(r)) <= {0.0, 1.0} and r[-1] == 1.0
            assert r[0] == 0.0 and g["dones"][-1] == 1
        assert result["rewards"] == "success_check" and result["tasks"] == ["pick_and_lift", "push_button"]
    import_robomimic(str(out), str(tmp_path / "back.zarr"), robot="panda")
    a, b = EpisodeStore.open(str(store)), EpisodeStore.open(str(tmp_path / "back.zarr"))
    assert sorted(a.keys) == sorted(b.keys)
    for k in a.keys:
        np.testing.assert_array_equal(a.frames(k), b.frames(k), err_msg=k)
    for k in ("task", "variation", "seed", "scene_id", "length"):
        np.testing.assert_array_equal(a.meta_table()[k], b.meta_table()[k])
    assert b.attrs["fps"] == a.attrs["fps"]


def test_lerobot_export_layout_field_by_field_and_round_trip(store, tmp_path):
    import av
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = tmp_path / "lerobot"
    export_lerobot(str(store), str(out))
    s = EpisodeStore.open(str(store))
    n = s.n_frames
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 5 and info["robot_type"] == "panda"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (2, n, 2)
    assert info["splits"] == {"train": "0:2"} and info["chunks_size"] == 1000
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    f = info["features"]
    for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert f[k]["shape"] == [1] and f[k]["names"] is None
    assert f["timestamp"]["dtype"] == "float32" and f["index"]["dtype"] == "int64"
    assert f["observation.state"] == {"dtype": "float32", "shape": [7],
                                      "names": ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]}
    vid = f["observation.images.front"]
    assert vid["dtype"] == "video" and vid["shape"] == [32, 32, 3] and vid["names"] == ["height", "width", "channels"]
    assert vid["info"]["video.codec"] == "h264" and vid["info"]["video.pix_fmt"] == "yuv420p" and vid["info"]["video.fps"] == 5

    table = pq.read_table(out / "data/chunk-000/file-000.parquet")
    assert table.schema.field("observation.state").type == pa.list_(pa.float32(), 7)
    assert table.schema.field("timestamp").type == pa.float32()
    assert all(table.schema.field(c).type == pa.int64() for c in ("frame_index", "episode_index", "index", "task_index"))
    assert table.num_rows == n and table.column("index").to_pylist() == list(range(n))
    np.testing.assert_array_equal(np.stack(table.column("observation.state").to_numpy(zero_copy_only=False)), s.frames("state"))

    eps = pd.read_parquet(out / "meta/episodes/chunk-000/file-000.parquet")
    assert list(eps["dataset_to_index"] - eps["dataset_from_index"]) == list(eps["length"])
    key = "videos/observation.images.front"
    np.testing.assert_allclose(eps[f"{key}/to_timestamp"] - eps[f"{key}/from_timestamp"], eps["length"] / 5)
    assert eps[f"{key}/from_timestamp"][1] == pytest.approx(eps[f"{key}/to_timestamp"][0])
    assert {"stats/observation.state/mean", "meta/episodes/chunk_index", "tasks", "data/file_index"} <= set(eps.columns)
    tasks = pd.read_parquet(out / "meta/tasks.parquet")
    assert tasks.index.name == "task" and sorted(tasks.index) == ["pick_and_lift", "push_button"]
    stats = json.loads((out / "meta/stats.json").read_text())
    assert np.array(stats["observation.images.front"]["mean"]).shape == (3, 1, 1)
    assert stats["observation.state"]["count"] == [n] and len(stats["action"]["q99"]) == 7
    with av.open(str(out / "videos/observation.images.front/chunk-000/file-000.mp4")) as c:
        assert c.streams.video[0].codec_context.name == "h264"
        assert sum(1 for _ in c.decode(video=0)) == n

    import_lerobot(str(out), str(tmp_path / "back.zarr"))
    b = EpisodeStore.open(str(tmp_path / "back.zarr"))
    np.testing.assert_array_equal(b.frames("state"), s.frames("state"))
    np.testing.assert_array_equal(b.frames("action"), s.frames("action"))
    assert "native_action" not in b.keys
    err = np.abs(b.frames("rgb").astype(float) - s.frames("rgb")).mean()
    assert err < 4.0  # H.264 at crf 18 on 32x32 frames (mean absolute error, 0..255)


def test_a_wrist_camera_exports_one_key_per_view_and_imports_back_stacked(tmp_path):
    """robomimic and LeRobot clients read each camera under its own key (robosuite's
    robot0_eye_in_hand_image, LeRobot's observation.images.wrist), not a stacked frame."""
    path = tmp_path / "wrist.zarr"
    generate(GenerateConfig(robot="panda", tasks=["reach"], episodes=1,
                            camera=CameraSpec(width=32, height=64, wrist=True)), str(path))
    s = EpisodeStore.open(str(path))
    rgb = s.frames("rgb")
    assert rgb.shape[1:] == (64, 32, 3) and s.attrs["camera"]["wrist"]
    out = tmp_path / "w.hdf5"
    export_robomimic(str(path), str(out))
    with h5py.File(out) as f:
        obs = f["data/demo_0/obs"]
        np.testing.assert_array_equal(obs["agentview_image"][()], rgb[:, :32])
        np.testing.assert_array_equal(obs["robot0_eye_in_hand_image"][()], rgb[:, 32:])
        assert json.loads(f["data"].attrs["env_args"])["env_kwargs"]["camera_names"] == ["agentview", "robot0_eye_in_hand"]
    import_robomimic(str(out), str(tmp_path / "back.zarr"), robot="panda")   # our export: both views, stacked back
    back = EpisodeStore.open(str(tmp_path / "back.zarr"))
    np.testing.assert_array_equal(back.frames("rgb"), rgb)
    assert back.attrs["camera"]["wrist"]
    import_robomimic(str(out), str(tmp_path / "hand.zarr"), robot="panda", camera="robot0_eye_in_hand_image")
    hand = EpisodeStore.open(str(tmp_path / "hand.zarr"))   # one view: not the stacked camera's description
    np.testing.assert_array_equal(hand.frames("rgb"), rgb[:, 32:])
    assert not hand.attrs["camera"]
    with pytest.raises(ImportFormatError, match="no obs key 'wrist_image'"):
        import_robomimic(str(out), str(tmp_path / "bad.zarr"), camera="agentview_image,wrist_image")
    assert not (tmp_path / "bad.zarr").exists()

    export_lerobot(str(path), str(tmp_path / "lerobot"))
    info = json.loads((tmp_path / "lerobot/meta/info.json").read_text())
    for key in ("observation.images.front", "observation.images.wrist"):
        assert info["features"][key]["shape"] == [32, 32, 3]
        assert (tmp_path / "lerobot/videos" / key / "chunk-000/file-000.mp4").exists()
    import_lerobot(str(tmp_path / "lerobot"), str(tmp_path / "lr.zarr"),
                   camera="observation.images.front,observation.images.wrist")
    lr = EpisodeStore.open(str(tmp_path / "lr.zarr")).frames("rgb")
    assert lr.shape == rgb.shape and np.abs(lr.astype(float) - rgb).mean() < 6.0   # H.264 at crf 18
    export_lerobot(str(path), str(tmp_path / "novideo"), image_key="depth")   # no such images: states only
    info = json.loads((tmp_path / "novideo/meta/info.json").read_text())
    assert info["video_path"] is None and not any(f["dtype"] == "video" for f in info["features"].values())


def test_bad_inputs_are_clear_errors_and_leave_only_whole_episodes(tmp_path):
    junk = tmp_path / "junk.hdf5"
    junk.write_text("not hdf5")
    with pytest.raises(ImportFormatError, match="not an HDF5 file"):
        import_robomimic(str(junk), str(tmp_path / "a.zarr"), robot="panda")
    good = write_robomimic(tmp_path / "good.hdf5")
    trunc = tmp_path / "trunc.hdf5"
    trunc.write_bytes(good.read_bytes()[: os.path.getsize(good) // 2])
    with pytest.raises(ImportFormatError):
        import_robomimic(str(trunc), str(tmp_path / "b.zarr"), robot="panda")
    with pytest.raises(ImportFormatError, match=r"demo_1: missing obs keys \['robot0_eef_quat'\]"):
        import_robomimic(str(write_robomimic(tmp_path / "m.hdf5", bad=("missing", 1))), str(tmp_path / "c.zarr"),
                         robot="panda")
    c = EpisodeStore.open(str(tmp_path / "c.zarr"))
    assert c.n_episodes == 1 and not c.verify()  # demo_0 committed whole, nothing of demo_1
    with pytest.raises(ImportFormatError, match=r"images must be \(T, H, W, 3\) uint8"):
        import_robomimic(str(write_robomimic(tmp_path / "d.hdf5", bad=("dtype", 0))), str(tmp_path / "d.zarr"),
                         robot="panda")
    with pytest.raises(ImportFormatError, match="at least 2"):
        import_robomimic(str(write_robomimic(tmp_path / "e.hdf5", lengths=(1,))), str(tmp_path / "e.zarr"),
                         robot="panda")
    with pytest.raises(ImportFormatError, match="no camera 'wrist'"):
        d = tmp_path / "al"
        d.mkdir()
        _aloha(d / "episode_0.hdf5")
        import_aloha([str(d)], str(tmp_path / "f.zarr"), camera="wrist")
    r = subprocess.run(DJEPA + ["data", "import", str(good), "--format", "csv", "-o", str(tmp_path / "g.zarr")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "valid: robomimic, aloha, lerobot" in r.stderr


def test_cli_export_and_import(store, tmp_path):
    out = tmp_path / "x.hdf5"
    r = subprocess.run(DJEPA + ["data", "export", str(store), str(out), "--format", "robomimic", "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run(DJEPA + ["data", "import", str(out), "--format", "robomimic", "--robot", "panda",
                                "-o", str(tmp_path / "y.zarr"), "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["episodes"] == 2
