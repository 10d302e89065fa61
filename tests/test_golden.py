"""Behaviour is unchanged: a small seeded generate + retarget + align run writes the same arrays as
the ones recorded from main before the architecture work (tests/golden/pipeline.py), within what
another CPU's rounding moves them (`tests.golden.pipeline.TOLERANCE`)."""

import numpy as np

from tests.golden.pipeline import GOLDEN, differences, run


def test_seeded_pipeline_writes_the_recorded_arrays(tmp_path):
    expected = dict(np.load(GOLDEN))
    assert differences(run(tmp_path), expected) == []


def test_the_comparison_tells_another_cpus_rounding_from_a_change_of_behaviour():
    expected = dict(np.load(GOLDEN))
    assert differences(expected, expected) == []
    rng = np.random.default_rng(0)
    # rounding of the size measured on another CPU, at a contact: the same behaviour
    same = dict(expected)
    for k, size in (("panda/data/action", 2.4e-4), ("panda/data/object_pose", 2e-5), ("panda/data/sim_state", 0.16),
                    ("gtcc/data/progress", 1.4e-3)):
        a = expected[k].copy()
        a[len(a) // 2:len(a) // 2 + 5] += size * rng.choice([-1, 1], size=a[len(a) // 2:len(a) // 2 + 5].shape)
        same[k] = a.astype(expected[k].dtype)
    fm = expected["gtcc/data/frame_map"].copy()
    fm[3:8] = np.maximum(fm[3:8] - 2, 0)
    same["gtcc/data/frame_map"] = fm
    assert differences(same, expected) == []
    # a motion 2 mm off from one frame on, a match 3 frames away, a recolored frame, a lost array
    for k, change in (("panda/data/eef_pose", lambda a: a + np.where(np.arange(len(a))[:, None] >= 200, 2e-3, 0)),
                      ("gtcc/data/frame_map", lambda a: np.where(np.arange(len(a)) == 10, a + 3, a)),
                      ("sawyer/data/rgb", lambda a: 255 - a),
                      ("pairs/meta/episode_scene_id", None)):
        changed = dict(expected)
        if change is None:
            del changed[k]
        else:
            changed[k] = change(expected[k]).astype(expected[k].dtype)
        found = differences(changed, expected)
        assert len(found) == 1 and found[0].startswith(k), (k, found)
