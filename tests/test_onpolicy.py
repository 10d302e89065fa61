"""`djepa data onpolicy`: the world model's own closed-loop episodes, recorded in the scenes of its
training episodes and appended to its store as episodes of kind onpolicy (always trained on, never
held out); resumable without duplicates; a store it did not train on is refused."""

import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from demojepa.data import split_episodes
from pipelines.actions import actions_from_states
from pipelines.store import EpisodeStore

FAST = ["--set", "plan.samples=16", "--set", "plan.iterations=2", "--set", "imitate.epsilon=0.06",
        "--set", "imitate.max_steps_factor=1.2"]


@pytest.fixture
def own_copy(paired_runs, tmp_path):
    """A copy of the paired runs' Panda store and its stage-0 run, the run recorded as trained on the copy
    (as if it had been trained there: same episodes, same split)."""
    d, cfg = paired_runs
    shutil.copytree(d / "panda.zarr", tmp_path / "panda.zarr")
    shutil.copytree(d / "s0", tmp_path / "s0")
    meta_path = tmp_path / "s0" / "world_model.json"
    meta = json.loads(meta_path.read_text())
    meta["store"] = str((tmp_path / "panda.zarr").resolve())
    meta_path.write_text(json.dumps(meta))
    return tmp_path, meta, cfg


def _onpolicy(d, *extra):
    from cli.app import app

    res = CliRunner().invoke(app, ["data", "onpolicy", "--world-model", str(d / "s0"), "--store", str(d / "panda.zarr"),
                                   "-t", "push_button", "-n", "2", *FAST, *extra, "--json"])
    return res, (json.loads(res.stdout[res.stdout.index("{"):]) if res.exit_code == 0 else None)


def test_onpolicy_episodes_are_the_planners_own_in_training_scenes_and_resume_without_duplicates(own_copy):
    d, meta, cfg = own_copy
    with EpisodeStore.open(str(d / "panda.zarr")) as s:
        before, split_before = s.n_episodes, split_episodes(s, cfg.data.val_fraction, 0)
    res, summary = _onpolicy(d)
    assert res.exit_code == 0, res.output
    row = summary["tasks"]["push_button"]
    assert row["recorded"] == 2 and row["steps"] >= 2 and row["frames"] == row["steps"] + 2   # k steps: k + 1 frames
    with EpisodeStore.open(str(d / "panda.zarr")) as s:
        assert s.n_episodes == before + 2
        m, kinds = s.meta_table(), s.kinds()
        new = list(range(before, before + 2))
        assert [str(k) for k in kinds[new]] == ["onpolicy", "onpolicy"]
        trained = {str(m["scene_id"][e]): e for e in meta["split"]["train"]}
        for e in new:
            sid = str(m["scene_id"][e])
            assert sid in trained and str(m["task"][e]) == "push_button"           # a training scene, never a held-out one
            ep, followed = s.episode(e), s.episode(trained[sid], ["rgb"])
            np.testing.assert_array_equal(ep["rgb"][0], followed["rgb"][0])       # same scene, same camera, arm at home
            np.testing.assert_allclose(ep["action"], actions_from_states(ep["state"]), atol=1e-6)   # the store's actions
            assert ep["rgb"].shape[0] == ep["sim_state"].shape[0] == int(m["length"][e])
            assert np.abs(ep["state"][-1, :3] - ep["state"][0, :3]).max() > 1e-3   # the planner moved the arm
        split_after = split_episodes(s, cfg.data.val_fraction, 0)
    assert split_after.val == split_before.val                                  # held-out scenes unchanged
    assert set(split_after.train) == set(split_before.train) | set(new)          # on-policy episodes train
    res, again = _onpolicy(d)                                                    # resume: nothing left to do
    assert res.exit_code == 0 and again["tasks"]["push_button"] == {"existing": 2}
    with EpisodeStore.open(str(d / "panda.zarr")) as s:
        assert s.n_episodes == before + 2


def test_onpolicy_refuses_a_store_the_world_model_did_not_train_on(own_copy, paired_runs, tmp_path):
    d, _, _ = own_copy
    shutil.copytree(d / "panda.zarr", tmp_path / "other.zarr")
    from cli.app import app

    res = CliRunner().invoke(app, ["data", "onpolicy", "--world-model", str(d / "s0"), "--store",
                                   str(tmp_path / "other.zarr"), "-n", "1"])
    assert res.exit_code == 2 and "is not the store" in res.output and "Traceback" not in res.output
    res, _ = _onpolicy(d, "-t", "close_drawer")
    assert res.exit_code == 2 and "trained on no episode of task 'close_drawer'" in res.output
    with EpisodeStore.open(str(tmp_path / "other.zarr")) as s:
        assert "onpolicy" not in set(s.kinds().tolist())
