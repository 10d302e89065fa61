"""Behaviour is unchanged: a small seeded generate + retarget + align run writes the same arrays as
the ones recorded from main before the architecture work (tests/golden/pipeline.py)."""

import numpy as np

from tests.golden.pipeline import GOLDEN, run

TIMINGS = ("duration_s", "ik_ms")  # wall-clock figures, not behaviour


def test_seeded_pipeline_writes_the_recorded_arrays(tmp_path):
    expected = np.load(GOLDEN)
    got = run(tmp_path)
    names = [k for k in expected.files if not any(t in k for t in TIMINGS)]
    assert sorted(k for k in got if not any(t in k for t in TIMINGS)) == sorted(names)
    for k in names:
        a, b = got[k], expected[k]
        assert a.shape == b.shape and a.dtype == b.dtype, k
        if k.endswith("/rgb"):
            # renderers may differ by a rounding step; any change of scene, camera or motion is far larger
            assert np.abs(a.astype(np.int16) - b).mean() < 0.5, k
        elif a.dtype.kind == "f":
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5 if k.startswith("gtcc/") else 1e-6, err_msg=k)
        else:
            np.testing.assert_array_equal(a, b, err_msg=k)
