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


# Tiny model sizes for tests on 64-px frames (seconds per stage on a CPU).
SMALL = {"encoder.img_size": 64, "encoder.embed_dim": 48, "encoder.depth": 2, "encoder.heads": 4,
         "world_model.dim": 48, "world_model.depth": 2, "world_model.heads": 4,
         "pretrain.predictor_dim": 32, "pretrain.predictor_depth": 1,
         "pretrain.optim.batch_size": 4, "pretrain.optim.total": 4, "pretrain.optim.warmup": 1,
         "stage0.optim.batch_size": 8, "stage0.optim.total": 6, "stage0.optim.warmup": 1,
         "dreamer.dim": 48, "dreamer.heads": 4, "dreamer.depth": 2,
         "stage1.optim.batch_size": 8, "stage1.optim.total": 40, "stage1.optim.warmup": 2, "stage1.optim.lr": 2e-3,
         "stage2.optim.batch_size": 8, "stage2.optim.total": 6, "stage2.optim.warmup": 1,
         "run.log_every": 2, "run.ckpt_every": 20, "data.val_fraction": 0.34}


def panda_and_sawyer(d, tasks, episodes, size, pairs="pairs.zarr"):
    """d/panda.zarr: `episodes` planner demos per task at `size` px; d/sawyer.zarr + d/`pairs`: their
    replay on a Sawyer (exact pairs). Returns `d`."""
    from pipelines.camera import CameraSpec
    from pipelines.generate import GenerateConfig, generate
    from pipelines.retarget.stage import RetargetConfig, retarget

    generate(GenerateConfig(robot="panda", tasks=list(tasks), episodes=episodes,
                            camera=CameraSpec(width=size, height=size)), str(d / "panda.zarr"))
    retarget(RetargetConfig(source="sawyer"), str(d / "panda.zarr"), str(d / "sawyer.zarr"), str(d / pairs))
    return d


@pytest.fixture(scope="session")
def paired_runs(tmp_path_factory):
    """A real 64-px Panda store (push_button, pick_and_lift; 3 episodes each) replayed on a Sawyer,
    with a tiny encoder and stage-0 world model trained on it: (directory, config). Read-only."""
    from demojepa.config import load_config
    from demojepa.train.encoder import train_encoder
    from demojepa.train.stage0 import train_stage0

    d = panda_and_sawyer(tmp_path_factory.mktemp("dreamer"), ["push_button", "pick_and_lift"], 3, 64)
    cfg = load_config("tiny", SMALL)
    train_encoder(str(d / "panda.zarr"), cfg, d / "enc")
    train_stage0(str(d / "panda.zarr"), cfg, d / "s0", d / "enc")
    return d, cfg
