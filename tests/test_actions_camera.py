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
