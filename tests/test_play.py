"""Task-agnostic play episodes: the play plan, generation next to demos (kind, seed range, actions,
honest success, resume), retargeting that pairs demos only, and stores written before `kind` existed."""

import json
import subprocess
import sys

import numpy as np
import pytest

from pipelines.actions import actions_from_states
from pipelines.camera import CameraSpec
from pipelines.episode import SceneCache, Stream, reset_scene, scene_rng
from pipelines.generate import GenerateConfig, generate, store_attrs
from pipelines.planner.plan import Grip, MoveFree, MoveLinear, Pause
from pipelines.play import MIN_FRAMES, PLAY_SEED_OFFSET, is_play_seed, play_plan, play_seed
from pipelines.sim import Sim
from pipelines.store import EpisodeStore, StoreError, episode_kinds
from pipelines.tasks import get_task

DJEPA = [sys.executable, "-m", "cli.app"]
TASK = "push_button"


def cfg(**kw):
    base = dict(robot="panda", tasks=[TASK], episodes=1, play=2, camera=CameraSpec(width=32, height=32))
    base.update(kw)
    return GenerateConfig(**base)


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    """A store with 1 demo and 2 play episodes of push_button (1 worker) and its summary."""
    path = tmp_path_factory.mktemp("play") / "mixed.zarr"
    summary = generate(cfg(), str(path), workers=1)
    return path, summary


def test_play_plan_is_a_seeded_mix_of_planner_steps():
    task = get_task(TASK)
    sim = Sim(SceneCache().scene("panda", TASK, 0))
    reset_scene(sim, task, 0, play_seed(0, 0))
    plans = [play_plan(sim, task, scene_rng(TASK, 0, play_seed(0, 0), Stream.PLAY)) for _ in range(2)]
    (steps, names), (again, names2) = plans
    assert names == names2 and [s.label for s in steps] == [s.label for s in again]  # deterministic
    assert 3 <= len(names) <= 6 and set(names) <= {"replay", "reach_object", "reach_free", "push", "grasp"}
    assert all(isinstance(s, (MoveFree, MoveLinear, Grip, Pause)) for s in steps)
    assert all(s.expect is None for s in steps if isinstance(s, Grip))  # play never requires a grasp
    kinds = set()
    for seed in range(12):
        kinds.update(play_plan(sim, task, np.random.default_rng(seed))[1])
    assert kinds == {"replay", "reach_object", "reach_free", "push", "grasp"}


def test_play_seeds_never_meet_demo_seeds():
    assert play_seed(0, 0) == PLAY_SEED_OFFSET and is_play_seed(play_seed(7, 3)) and not is_play_seed(PLAY_SEED_OFFSET - 1)
    c = cfg(seed0=5)
    demo = [s for _, s in c.candidates(TASK, "demo")]
    play = [s for _, s in c.candidates(TASK, "play")]
    assert max(demo) < PLAY_SEED_OFFSET <= min(play)
    with pytest.raises(ValueError, match="below"):
        cfg(seed0=PLAY_SEED_OFFSET - 3).check()
    cfg(episodes=0, play=1).check()  # play only
    with pytest.raises(ValueError, match="nothing to generate"):
        cfg(episodes=0, play=0).check()


def test_generation_writes_demos_and_play_with_their_kind(mixed):
    path, summary = mixed
    assert summary.written == {TASK: 1} and summary.play_written == {TASK: 2}
    d = summary.to_dict()
    assert d["complete"] and d["play_frames_per_episode"] >= MIN_FRAMES
    s = EpisodeStore.open(str(path))
    meta = s.meta_table()
    kinds = s.kinds()
    assert sorted(kinds.tolist()) == ["demo", "play", "play"] and not s.verify()
    seeds = meta["seed"]
    assert all(is_play_seed(x) for x in seeds[kinds == "play"]) and not any(is_play_seed(x) for x in seeds[kinds == "demo"])
    assert len(set(meta["scene_id"])) == 3
    assert s.summary()["tasks"][TASK]["demo"] == 1 and s.summary()["tasks"][TASK]["play"] == 2
    task = get_task(TASK)
    for i in range(s.n_episodes):
        ep = s.episode(i, ["state", "action", "sim_state", "rgb"])
        assert len(ep["state"]) == meta["length"][i] >= MIN_FRAMES and ep["rgb"].shape[1:] == (32, 32, 3)
        np.testing.assert_allclose(ep["action"], actions_from_states(ep["state"]), atol=1e-6)
        # The success flag is the task's own check on the final recorded state.
        sim = Sim(SceneCache().scene("panda", TASK, int(meta["variation"][i])))
        sim.set_state(ep["sim_state"][-1, : int(meta["sim_state_size"][i])])
        assert bool(meta["success"][i]) == task.success(sim)
    assert all(meta["success"][kinds == "demo"])


def test_rerun_writes_nothing_new(mixed):
    path, _ = mixed
    before = EpisodeStore.open(str(path)).n_episodes
    again = generate(cfg(), str(path), workers=1)
    assert again.attempts == 0 and again.written == {TASK: 0} and again.play_written == {TASK: 0}
    assert again.play_existing == {TASK: 2} and again.existing == {TASK: 1}
    assert EpisodeStore.open(str(path)).n_episodes == before


def test_retarget_pairs_demos_only(mixed):
    from pipelines.retarget.stage import RetargetConfig, retarget

    path, _ = mixed
    d = path.parent
    summary = retarget(RetargetConfig(source="sawyer"), str(path), str(d / "sawyer.zarr"), str(d / "pairs.zarr"))
    assert summary.skipped == {TASK: {"play": 2}}
    assert summary.paired == {TASK: 1} and summary.excluded == {} and summary.attempted == {TASK: 1}
    t_idx = int(np.flatnonzero(EpisodeStore.open(str(path)).kinds() == "demo")[0])
    assert EpisodeStore.open(str(d / "pairs.zarr")).meta_table()["target_episode"].tolist() == [t_idx]


def test_store_without_kind_is_all_demos_takes_demos_and_refuses_play(mixed, tmp_path):
    src = EpisodeStore.open(str(mixed[0]))
    i = int(np.flatnonzero(src.kinds() == "demo")[0])
    old = tmp_path / "old.zarr"
    meta = {k: v[i].item() for k, v in src.meta_table().items() if k != "kind"}  # as written before `kind`
    with EpisodeStore.create(str(old), store_attrs(cfg())) as s:
        s.append_episode(src.episode(i), meta)
    s = EpisodeStore.open(str(old))
    assert "kind" not in s.meta_table() and s.kinds().tolist() == ["demo"]
    assert episode_kinds(s.meta_table(), 1).tolist() == ["demo"] and s.summary()["tasks"][TASK]["demo"] == 1
    with pytest.raises(StoreError, match="new store"):
        generate(cfg(episodes=1, play=1), str(old))
    assert EpisodeStore.open(str(old)).n_episodes == 1
    r = subprocess.run(DJEPA + ["data", "generate", "--out", str(old), "--task", TASK, "--episodes", "1",
                                "--play", "1", "--size", "32"], capture_output=True, text=True)
    assert r.returncode == 2 and "new store" in " ".join(r.stderr.split())
    assert len(r.stderr.strip().splitlines()) == 1
    # Demos can still be appended to it (resuming an old run), without a `kind`.
    more = generate(cfg(episodes=2, play=0), str(old))
    assert more.written == {TASK: 1} and more.existing == {TASK: 1}
    s = EpisodeStore.open(str(old))
    assert s.n_episodes == 2 and "kind" not in s.meta_table() and s.kinds().tolist() == ["demo", "demo"]


def test_cli_play_only_run_reports_play_separately(tmp_path):
    out = tmp_path / "play.zarr"
    r = subprocess.run(DJEPA + ["data", "generate", "--out", str(out), "--task", "reach", "--episodes", "0",
                                "--play", "1", "--size", "32", "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["written"] == {"reach": 0} and d["play_written"] == {"reach": 1} and d["complete"]
    assert EpisodeStore.open(str(out)).kinds().tolist() == ["play"]
    # a play store where demos are required: retargeting refuses it, writing nothing
    r = subprocess.run(DJEPA + ["data", "retarget", "--src", "sawyer", "--tgt", "panda", "--store", str(out),
                                "--out", str(tmp_path / "s.zarr"), "--pairs", str(tmp_path / "p.zarr")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "play episodes only" in " ".join(r.stderr.split()), r.stderr
    assert not (tmp_path / "s.zarr").exists() and not (tmp_path / "p.zarr").exists()
    r = subprocess.run(DJEPA + ["data", "generate", "--out", str(tmp_path / "none.zarr"), "--episodes", "0"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "nothing to generate" in r.stderr
