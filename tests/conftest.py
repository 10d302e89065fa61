import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402


class InlineTask:
    """A minimal task for tests of the scene/planner machinery: objects given as an MJCF snippet."""

    def __init__(self, name: str, snippet: str):
        self.name = name
        self.snippet = snippet

    def check_variation(self, v):
        pass

    def mjcf(self, v):
        return self.snippet


CUBE = """<mujoco><worldbody>
<body name="cube" pos="0.0 0.05 0.825"><freejoint name="cube_joint"/>
<geom type="box" size="0.022 0.022 0.022" rgba="1 0 0 1" mass="0.1" friction="1 0.005 0.0001" condim="4"/></body>
</worldbody></mujoco>"""


@pytest.fixture(scope="session")
def cube_task():
    return InlineTask("test_cube", CUBE)


@pytest.fixture
def rng():
    return np.random.default_rng(0)
