import numpy as np
import pytest

from pipelines.actions import actions_from_states, apply_action
from pipelines.camera import CameraSpec
from pipelines.episode import check_fps


def test_actions_integrate_back_to_states(rng):
    states = np.concatenate([rng.normal(size=(6, 3)), rng.uniform(-1, 1, size=(6, 3)), rng.uniform(0, 1, size=(6, 1))], 1)
    actions = actions_from_states(states)
    assert np.all(actions[-1] == 0)
    for k in range(5):
        np.testing.assert_allclose(apply_action(states[k], actions[k]), states[k + 1], atol=1e-9)


def test_camera_jitter_is_seeded_and_bounded():
    cam = CameraSpec()
    a = cam.jittered(np.random.default_rng(3), 1.0)
    b = cam.jittered(np.random.default_rng(3), 1.0)
    assert a == b and a != cam
    assert np.linalg.norm(a.position() - cam.position()) < 0.2
    assert cam.jittered(np.random.default_rng(3), 0.0) == cam


def test_camera_rotation_is_proper_and_looks_at_target():
    cam = CameraSpec()
    R = cam.rotation()
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    to_target = np.asarray(cam.lookat) - cam.position()
    np.testing.assert_allclose(-R[:, 2], to_target / np.linalg.norm(to_target), atol=1e-12)


@pytest.mark.parametrize("bad", [0, 8, 4096])
def test_impossible_resolution_is_refused(bad):
    with pytest.raises(ValueError, match="width"):
        CameraSpec(width=bad, height=128)


@pytest.mark.parametrize("fps", [0, 3, 7, 30])
def test_fps_must_divide_control_rate(fps):
    with pytest.raises(ValueError, match="divide"):
        check_fps(fps)


def test_twin_camera_stacks_its_two_views_in_one_frame():
    """A twin camera's frame is its two views, each rendered alone, one above the other; its
    description round-trips through store attributes, its jitter turns both views alike, and a
    one-view camera reads as before (no `twin_azimuth` key: old stores keep their identity)."""
    from pipelines.episode import SceneCache, stage_scene

    cam = CameraSpec(width=64, height=64, twin_azimuth=40.0)
    top, bottom = cam.views()
    assert (top.height, top.fovy, bottom.azimuth) == (32, cam.fovy / 2, 40.0) and top.azimuth == cam.azimuth
    assert CameraSpec.from_attrs(cam.to_attrs()) == cam and len(cam.to_attrs()["views"]) == 2
    assert "twin_azimuth" not in CameraSpec().as_dict()
    assert CameraSpec.from_attrs(CameraSpec().to_attrs()) == CameraSpec()
    j = cam.jittered(np.random.default_rng(1), 1.0)
    assert np.isclose(j.twin_azimuth - cam.twin_azimuth, j.azimuth - cam.azimuth)
    with pytest.raises(ValueError, match="even"):
        CameraSpec(width=64, height=63, twin_azimuth=40.0)

    cache = SceneCache()
    frame = stage_scene("panda", "reach", 0, 0, cam, cache=cache).renderer.render(
        stage_scene("panda", "reach", 0, 0, cam, cache=cache).sim.data).copy()
    assert frame.shape == (64, 64, 3)
    for k, view in enumerate((top, bottom)):
        staged = stage_scene("panda", "reach", 0, 0, view, cache=cache)
        alone = staged.renderer.render(staged.sim.data)
        assert np.abs(frame[32 * k:32 * (k + 1)].astype(int) - alone).mean() < 1.0
    assert np.abs(frame[:32].astype(int) - frame[32:]).mean() > 5.0   # two different views


def test_wrist_camera_stacks_the_hands_own_view_below_the_fixed_one():
    """`wrist`: the frame is the fixed view (rendered alone, half the height and fovy) above the arm's
    eye-in-hand camera, which moves with the hand; the description round-trips, a one-view camera
    reads as before, and a twin and a wrist view together are refused."""
    from pipelines.episode import SceneCache, stage_scene

    cam = CameraSpec(width=64, height=64, wrist=True)
    (top,) = cam.views()
    assert (top.height, top.fovy, cam.n_views) == (32, cam.fovy / 2, 2) and not top.wrist
    assert CameraSpec.from_attrs(cam.to_attrs()) == cam and cam.to_attrs()["wrist_camera"] == "robot0_eye_in_hand"
    assert "wrist" not in CameraSpec().as_dict() and CameraSpec().n_views == 1
    with pytest.raises(ValueError, match="not both"):
        CameraSpec(width=64, height=64, wrist=True, twin_azimuth=40.0)
    with pytest.raises(ValueError, match="even"):
        CameraSpec(width=64, height=63, wrist=True)

    cache = SceneCache()
    staged = stage_scene("panda", "reach", 0, 0, cam, cache=cache)
    frame = staged.renderer.render(staged.sim.data).copy()
    assert frame.shape == (64, 64, 3)
    alone = stage_scene("panda", "reach", 0, 0, top, cache=cache)
    assert np.abs(frame[:32].astype(int) - alone.renderer.render(alone.sim.data)).mean() < 1.0
    # the wrist view follows the hand: move the arm and it changes far more than the fixed view does
    sim = staged.sim
    q = sim.arm_q().copy()
    q[0] += 0.3
    sim.data.qpos[sim.scene.arm_qpos] = q
    sim.refresh()
    moved = staged.renderer.for_camera(cam).render(sim.data).astype(int)   # (the cache's renderer drew `top` last)
    assert np.abs(moved[32:] - frame[32:]).mean() > 2 * np.abs(moved[:32] - frame[:32]).mean()


def test_ray_share_is_the_part_of_a_motion_along_each_views_ray():
    """A vertical motion seen from 40 deg elevation lies sin^2(40 deg) along the ray, whatever the
    azimuth; a horizontal motion across the ray, none of it; a twin reports both views."""
    from demojepa.evaluate.views import ray_share

    cam = CameraSpec(azimuth=-40.0, elevation=40.0)
    down = np.tile([0.0, 0.0, -0.01], (5, 1))
    assert ray_share(down, cam)["v0"] == pytest.approx(np.sin(np.radians(40.0)) ** 2)
    across = np.cross([0.0, 0.0, 1.0], cam.ray())
    assert ray_share(np.tile(0.01 * across, (3, 1)), cam)["v0"] == pytest.approx(0.0, abs=1e-12)
    twin = ray_share(down, CameraSpec(azimuth=-40.0, elevation=40.0, twin_azimuth=40.0, width=64, height=64))
    assert set(twin) == {"v0", "v1"} and twin["v1"] == pytest.approx(twin["v0"])


def test_twin_view_sees_the_first_views_ray(paired_runs):
    """Near a demo's end the tool moved 40 mm along the camera's ray changes one view's pixels about
    half as much as moved across it (the depth a single view cannot see); the twin view, whose ray is
    60 deg away, sees the same motion nearly as well as the motion across (the same scenes, each
    seen through both cameras)."""
    from demojepa.evaluate.views import pixel_embed, view_sensitivity

    store = str(paired_runs[0] / "panda.zarr")
    one = CameraSpec(lookat=(-0.1, 0.0, 0.85), distance=1.15, azimuth=-40.0, elevation=40.0, width=64, height=64)
    single = view_sensitivity(store, pixel_embed, tasks=["push_button"], episodes=1, offsets_mm=(40.0,), camera=one)
    twin = view_sensitivity(store, pixel_embed, tasks=["push_button"], episodes=1, offsets_mm=(40.0,),
                            camera=CameraSpec(**{**one.as_dict(), "lookat": one.lookat, "fovy": 52.0, "twin_azimuth": 40.0}))
    moved = single["tasks"]["push_button"]["moved_mm"]
    assert all(35 < m["40"] < 45 for m in moved.values())     # the arm really moved 40 mm each way
    assert set(moved) == {"v0_ray", "v0_across", "v0_up", "approach"} and single["approach_change"] > 0
    assert 0 < single["tasks"]["push_button"]["last_third_along_ray"]["v0"] < 1
    assert single["views"] == 1 and twin["views"] == 2
    # the gripper toggled in place changes the frame (the fingers move); held as long, hardly at all
    grip = single["tasks"]["push_button"]["gripper"]
    assert grip["toggle"] > 10 * grip["hold"] and 0 < single["gripper_over_across"] < 1
    assert single["ray_over_across"]["v0"] < 0.6
    assert twin["ray_over_across"]["v0"] > single["ray_over_across"]["v0"] + 0.15
