"""Cross-embodiment replay: Sawyer and UR5e replays of a planned Panda episode, pairs, Pinocchio FK,
exclusions with reasons, resume, bad input."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from pipelines.camera import CameraSpec
from pipelines.generate import GenerateConfig, generate
from pipelines.pairs import PairsError, open_pairs
from pipelines.retarget import stage
from pipelines.retarget.calibration import pose_error, tool_frame
from pipelines.retarget.stage import RetargetConfig, RetargetError, retarget
from pipelines.store import EpisodeStore

DJEPA = [sys.executable, "-m", "cli.app"]
SMALL = CameraSpec(width=48, height=48)


@pytest.fixture(scope="module")
def target(tmp_path_factory):
    path = tmp_path_factory.mktemp("tgt") / "panda.zarr"
    summary = generate(GenerateConfig(robot="panda", tasks=["pick_and_lift"], episodes=1, camera=SMALL), str(path))
    assert summary.written == {"pick_and_lift": 1}
    return path


@pytest.fixture(scope="module")
def sawyer(target):
    d = target.parent
    summary = retarget(RetargetConfig(source="sawyer"), str(target), str(d / "sawyer.zarr"), str(d / "sawyer_pairs.zarr"))
    return summary, d / "sawyer.zarr", d / "sawyer_pairs.zarr"


def _check_replay(target, source_path, pairs_path):
    src, tgt = EpisodeStore.open(str(source_path)), EpisodeStore.open(str(target))
    assert src.n_episodes == 1 and not src.verify()
    a, b = src.episode(0), tgt.episode(0)
    assert len(a["rgb"]) == len(b["rgb"])  # frame k of the source shows the moment of target frame k
    assert not np.array_equal(a["rgb"], b["rgb"])  # ... with another arm in the picture
    np.testing.assert_array_equal(a["camera_pose"], b["camera_pose"])
    # The source arm moved the cube itself: it ends lifted in both episodes, at nearly the same place.
    lift_src = a["object_pose"][-1, 0, 2] - a["object_pose"][0, 0, 2]
    assert lift_src > 0.04
    assert np.linalg.norm(a["object_pose"][-1, 0, :3] - b["object_pose"][-1, 0, :3]) < 0.01
    assert np.median(a["track_pos_err"]) <= 2.0 and a["track_pos_err"][~a["track_contact"]].max() <= 20.0
    p = open_pairs(str(pairs_path))
    pair = p.pair(0)
    np.testing.assert_array_equal(pair["frame_map"], np.arange(len(b["rgb"])))
    np.testing.assert_array_equal(pair["confidence"], 1.0)
    assert (pair["source_episode"], pair["target_episode"]) == (0, 0)
    assert p.store.attrs["method"] == "retarget"


def test_sawyer_replay_succeeds_and_pairs_frame_for_frame(target, sawyer):
    summary, source_path, pairs_path = sawyer
    assert summary.paired == {"pick_and_lift": 1} and summary.excluded == {}
    _check_replay(target, source_path, pairs_path)
    assert summary.tracking["pick_and_lift"]["ik_ms_median"] < 1.0


def test_ur5e_replay_succeeds_and_pairs_frame_for_frame(target):
    d = target.parent
    summary = retarget(RetargetConfig(source="ur5e"), str(target), str(d / "ur5e.zarr"), str(d / "ur5e_pairs.zarr"))
    assert summary.paired == {"pick_and_lift": 1}, summary.excluded
    _check_replay(target, d / "ur5e.zarr", d / "ur5e_pairs.zarr")
    assert EpisodeStore.open(str(d / "ur5e.zarr")).episode(0)["joint_pos"].shape[1] == 6


def test_pinocchio_fk_of_recorded_joints_reproduces_recorded_tcp(sawyer):
    """Independent of MuJoCo's and mink's kinematics: Pinocchio's model of the arm's MJCF."""
    pin = pytest.importorskip("pinocchio")
    import mujoco

    from pipelines.robots import get_robot
    from pipelines.scene import build_scene, set_base_offset
    from pipelines.tasks import get_task

    _, source_path, _ = sawyer
    src = EpisodeStore.open(str(source_path))
    ep, meta = src.episode(0), src.meta_table()
    arm, _ = get_robot("sawyer").build()
    model = pin.buildModelFromMJCF(arm.file)
    data = model.createData()
    hand = model.getFrameId("right_hand")
    # Fixed transforms from the scene: world <- arm base (incl. the replay's base offset), hand -> grip site.
    scene = build_scene("sawyer", get_task("pick_and_lift"), int(meta["variation"][0]))
    set_base_offset(scene, (float(meta["base_dx"][0]), float(meta["base_dy"][0])))
    d = mujoco.MjData(scene.model)
    mujoco.mj_forward(scene.model, d)
    base = d.body("robot0_base")
    T_world_base = pin.SE3(base.xmat.reshape(3, 3).copy(), base.xpos.copy())
    pin.forwardKinematics(model, data, np.zeros(model.nq))
    pin.updateFramePlacements(model, data)
    T_pin_base = data.oMf[model.getFrameId("base")]
    h, site = d.body("robot0_right_hand"), d.site("gripper0_right_grip_site")
    T_hand_site = pin.SE3(h.xmat.reshape(3, 3).copy(), h.xpos.copy()).inverse() * \
        pin.SE3(site.xmat.reshape(3, 3).copy(), site.xpos.copy())
    for q, eef in zip(ep["joint_pos"].astype(np.float64), ep["eef_pose"].astype(np.float64)):
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        T = T_world_base * T_pin_base.inverse() * data.oMf[hand] * T_hand_site
        quat = pin.Quaternion(T.rotation)
        pos_err, rot_err = pose_error(np.r_[T.translation, quat.w, quat.x, quat.y, quat.z], eef)
        assert pos_err < 0.01 and rot_err < 0.01  # mm, deg (float32 storage)


def test_tool_frames_share_approach_and_closing_axes_across_grippers():
    import mujoco
    from scipy.spatial.transform import Rotation

    from pipelines.scene import build_scene
    from pipelines.sim import Sim
    from pipelines.tasks import get_task
    from pipelines.tasks.common import _settled_home, fingerpad_geoms

    poses = np.array([[0.1, -0.2, 1.0, 0.5, 0.5, -0.5, 0.5], [0.0, 0.1, 0.9, 0.0, 1.0, 0.0, 0.0]])
    for robot in ("panda", "sawyer", "ur5e"):
        sim = Sim(build_scene(robot, get_task("pick_and_lift"), 0))
        tf = tool_frame(sim)
        np.testing.assert_allclose(tf.tool_to_site(tf.site_to_tool(poses)), poses, atol=1e-12)
        # In the tool frame of the home grasp, the approach axis points down (world -z) and a finger
        # pad moves along the tool's y axis when the gripper closes.
        pads = []
        for closed in (False, True):
            d = _settled_home(sim, closed)
            mujoco.mj_kinematics(sim.model, d)
            site = np.r_[d.site_xpos[sim.scene.tcp_site], np.zeros(4)]
            mujoco.mju_mat2Quat(site[3:], d.site_xmat[sim.scene.tcp_site])
            tool = tf.site_to_tool(site)
            R = Rotation.from_quat(tool[3:], scalar_first=True).as_matrix()
            assert R[2, 2] < -0.99
            g = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, fingerpad_geoms(sim)[0][0])
            pads.append(R.T @ (d.geom_xpos[g] - tool[:3]))
        move = pads[1] - pads[0]
        assert abs(move[1]) > 5 * abs(move[0]) and abs(move[1]) > 2 * abs(move[2]), (robot, move)  # linkages swing a little along z
        assert 0.005 < tf.tip_depth < 0.03


def _copy_store(src_path, dst_path, edit):
    src = EpisodeStore.open(str(src_path))
    dst = EpisodeStore.create(str(dst_path), dict(src.attrs))
    for i in range(src.n_episodes):
        data = src.episode(i)
        meta = {k: v[i].item() for k, v in src.meta_table().items()}
        dst.append_episode(edit(data), meta)
    dst.close()


def test_unreachable_episode_is_excluded_with_its_reason_and_not_retried(target, tmp_path):
    far = tmp_path / "far.zarr"

    def shift(data):
        data["tcp_track"] = data["tcp_track"].copy()
        data["tcp_track"][..., 0] += 1.5  # 1.5 m beyond the table: out of reach from any base offset
        return data

    _copy_store(target, far, shift)
    out, pairs = tmp_path / "s.zarr", tmp_path / "p.zarr"
    summary = retarget(RetargetConfig(source="sawyer"), str(far), str(out), str(pairs))
    assert summary.paired == {} and summary.excluded == {"pick_and_lift": {"unreachable": 1}}
    excluded = EpisodeStore.open(str(pairs)).attrs["excluded"]
    assert excluded[0]["target_episode"] == 0 and excluded[0]["reason"].startswith("unreachable")
    assert EpisodeStore.open(str(out)).n_episodes == 0
    again = retarget(RetargetConfig(source="sawyer"), str(far), str(out), str(pairs))
    assert again.attempted == {}  # the exclusion is remembered


def test_run_killed_between_source_and_pair_commit_resumes_without_duplicates(target, tmp_path, monkeypatch):
    out, pairs = tmp_path / "s.zarr", tmp_path / "p.zarr"

    def boom(*a, **k):
        raise KeyboardInterrupt  # the run dies right after the source episode was committed

    with monkeypatch.context() as m:
        m.setattr(stage, "_append_pair", boom)
        with pytest.raises(KeyboardInterrupt):
            retarget(RetargetConfig(source="sawyer"), str(target), str(out), str(pairs))
    assert EpisodeStore.open(str(out)).n_episodes == 1 and EpisodeStore.open(str(pairs)).n_episodes == 0
    summary = retarget(RetargetConfig(source="sawyer"), str(target), str(out), str(pairs))
    assert summary.attempted == {} and summary.existing == 1  # nothing replayed twice
    p = open_pairs(str(pairs))
    assert p.n_pairs == 1 and p.source.n_episodes == 1
    assert p.pair(0)["target_episode"] == 0


def test_bad_input_is_refused_before_anything_is_written(target, tmp_path):
    out, pairs = str(tmp_path / "s.zarr"), str(tmp_path / "p.zarr")
    with pytest.raises(RetargetError, match="both 'panda'"):
        retarget(RetargetConfig(source="panda"), str(target), out, pairs)
    with pytest.raises(RetargetError, match="valid robots: panda, sawyer"):
        retarget(RetargetConfig(source="baxter"), str(target), out, pairs)
    with pytest.raises(RetargetError, match="recorded by 'panda'"):
        retarget(RetargetConfig(source="ur5e", target="sawyer"), str(target), out, pairs)
    with pytest.raises(RetargetError, match="three different paths"):
        retarget(RetargetConfig(source="sawyer"), str(target), out, out)
    with pytest.raises(RetargetError, match="does not exist"):
        retarget(RetargetConfig(source="sawyer"), str(tmp_path / "nope.zarr"), out, pairs)
    old = tmp_path / "old.zarr"
    _copy_store(target, old, lambda d: {k: v for k, v in d.items() if k != "tcp_track"})
    with pytest.raises(RetargetError, match="tcp_track"):
        retarget(RetargetConfig(source="sawyer"), str(old), out, pairs)
    assert not os.path.exists(out) and not os.path.exists(pairs)
    r = subprocess.run(DJEPA + ["data", "retarget", "--src", "panda", "--store", str(target), "--out", out,
                                "--pairs", pairs], capture_output=True, text=True)
    assert r.returncode == 2 and "two different arms" in r.stderr
    assert not os.path.exists(out)


def test_pairs_store_pointing_at_missing_or_mismatched_stores_is_refused(sawyer, tmp_path):
    import shutil

    _, source_path, pairs_path = sawyer
    moved = tmp_path / "pairs_moved.zarr"
    shutil.copytree(pairs_path, moved)  # the relative paths now point next to the copy: nothing there
    with pytest.raises(PairsError, match="does not exist"):
        open_pairs(str(moved))
    r = subprocess.run(DJEPA + ["data", "video", "--pairs", str(moved), "-o", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2 and "does not exist" in r.stderr
    with pytest.raises(PairsError, match="not a pairs store"):
        open_pairs(str(source_path))


def test_cli_inspect_and_side_by_side_video_of_a_pair(sawyer, tmp_path):
    from pipelines.video import read_video

    _, _, pairs_path = sawyer
    r = subprocess.run(DJEPA + ["data", "inspect", str(pairs_path), "--json"], capture_output=True, text=True)
    info = json.loads(r.stdout)
    assert r.returncode == 0 and info["pairs"] == 1 and info["method"] == "retarget"
    assert info["source_store"].endswith("sawyer.zarr") and info["target_store"].endswith("panda.zarr")
    r = subprocess.run(DJEPA + ["data", "video", "--pairs", str(pairs_path), "--episode", "0", "-o", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    files = json.loads(r.stdout)
    frames, _ = read_video(files["mp4"])
    assert frames.shape[1:3] == (48, 96) and os.path.getsize(files["png"]) > 0


def test_recorded_tcp_track_starts_each_frame_at_its_pose(target):
    ep = EpisodeStore.open(str(target)).episode(0)
    np.testing.assert_allclose(ep["tcp_track"][:, 0, :7], ep["eef_pose"], atol=1e-6)
    assert ep["tcp_track"].shape[1] == 4  # 20 Hz control / 5 fps
