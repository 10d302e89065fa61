"""The GTCC aligner: the loss falls, a warped episode is aligned back to itself, frame maps are monotone
and in bounds, pairs from both paths load through one reader, bad input is refused."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from alignment.dtw import align_embedded, dtw_path, frame_map  # noqa: E402
from alignment.frames import Episode, to_tensor  # noqa: E402
from alignment.losses import gtcc_loss  # noqa: E402
from alignment.metrics import frame_errors  # noqa: E402
from alignment.model import AlignerConfig  # noqa: E402
from alignment.train import train_aligner  # noqa: E402
from alignment.warps import random_warp  # noqa: E402


def square_video(n: int, colour, background, rng, size: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """A square moving along a curved path at a varying speed (a toy 'demonstration'): frames and the
    square's 'tool state' (x, y in [0, 1], 0, 0)."""
    speed = np.cumsum(rng.uniform(0.5, 1.5, n))
    t = (speed - speed[0]) / (speed[-1] - speed[0])
    frames = np.empty((n, size, size, 3), np.uint8)
    frames[:] = background
    state = np.zeros((n, 4), np.float32)
    for k, s in enumerate(t):
        x, y = int(4 + s * (size - 12)), int(4 + (size - 12) * (0.5 + 0.4 * np.sin(3 * s)))
        frames[k, y:y + 6, x:x + 6] = colour
        state[k, :2] = x / size, y / size
    return frames, state


@pytest.fixture(scope="module")
def toy():
    rng = np.random.default_rng(0)
    a = [Episode("a", i, "toy", *square_video(int(rng.integers(24, 34)), (230, 40, 40), (40, 40, 40), rng)) for i in range(4)]
    b = [Episode("b", i, "toy", *square_video(int(rng.integers(24, 34)), (40, 220, 60), (90, 90, 120), rng)) for i in range(4)]
    cfg = AlignerConfig(size=32, dim=16, width=16)
    model, losses = train_aligner(a, b, cfg, steps=150, seed=0)
    return a, b, cfg, model, losses


def test_cycle_consistency_loss_decreases(toy):
    *_, losses = toy
    for key in ("cycle", "total"):  # the GTCC term on its own, and with the progress / tool-state heads
        assert np.mean(losses[key][-20:]) < 0.6 * np.mean(losses[key][:20]), key


def test_warped_episode_is_aligned_back_to_itself_within_a_frame(toy):
    a, _, cfg, model, _ = toy
    rng = np.random.default_rng(1)
    errors = []
    for ep in a:
        w = random_warp(len(ep.frames), rng)
        e = model.embed(to_tensor(ep.frames))
        fmap, conf, _ = align_embedded(e, e[w], cfg)
        errors.append(frame_errors(fmap, w))
        assert conf.min() >= 0 and conf.max() <= 1
    assert np.concatenate(errors).mean() <= 1.0


def test_frame_maps_are_monotone_and_in_bounds():
    rng = np.random.default_rng(2)
    for _ in range(50):
        n, m = rng.integers(1, 40, size=2)
        cost = rng.random((n, m)) ** 3
        path = dtw_path(cost)
        assert path[0] == (0, 0) and path[-1] == (n - 1, m - 1)
        assert all(0 <= i2 - i1 <= 1 and 0 <= j2 - j1 <= 1 for (i1, j1), (i2, j2) in zip(path, path[1:]))
        fm = frame_map(path, n)
        assert len(fm) == n and fm.min() >= 0 and fm.max() <= m - 1 and np.all(np.diff(fm) >= 0)


def test_losses_are_finite_and_uniform_drops_leave_the_cycle_loss_unchanged():
    g = torch.Generator().manual_seed(0)
    u, v = torch.randn(12, 8, generator=g), torch.randn(15, 8, generator=g)
    base = AlignerConfig(dim=8, mixture=1, drop_weight=0.0)
    zero = torch.full((12,), -20.0), torch.full((15,), -20.0)
    tcc = gtcc_loss(u, v, *zero, base)
    assert torch.isfinite(tcc)
    dropped = gtcc_loss(u, v, torch.full((12,), 3.0), torch.full((15,), -20.0), base)
    assert torch.allclose(dropped, tcc, atol=1e-4)  # uniform drop weights leave the weighted mean unchanged
    mix = gtcc_loss(u, v, *zero, AlignerConfig(dim=8, mixture=3, drop_weight=0.0))
    assert torch.isfinite(mix)


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    from conftest import panda_and_sawyer

    return panda_and_sawyer(tmp_path_factory.mktemp("align"), ["pick_and_lift"], 2, 48, pairs="rt_pairs.zarr")


def test_gtcc_pairs_and_retarget_pairs_load_through_the_same_reader(stores):
    from alignment.stage import align_stores
    from pipelines.pairs import open_pairs

    d = stores
    summary = align_stores(str(d / "sawyer.zarr"), str(d / "panda.zarr"), str(d / "gtcc_pairs.zarr"), steps=20,
                           cfg=AlignerConfig(size=32, dim=16, width=16))
    assert summary["pairs_written"] == 4  # 2 source x 2 target episodes of the task
    for name, method in (("rt_pairs.zarr", "retarget"), ("gtcc_pairs.zarr", "gtcc")):
        p = open_pairs(str(d / name))
        assert p.store.attrs["method"] == method
        src, tgt = p.frames(0)
        assert src.shape == tgt.shape and src.dtype == np.uint8
        fm = p.pair(0)["frame_map"]
        assert np.all(np.diff(fm) >= 0) and fm.max() < p.source.meta_table()["length"][p.pair(0)["source_episode"]]
    again = align_stores(str(d / "sawyer.zarr"), str(d / "panda.zarr"), str(d / "gtcc_pairs.zarr"), steps=20,
                         cfg=AlignerConfig(size=32, dim=16, width=16))
    assert again["pairs_written"] == 0 and again["pairs_existing"] == 4  # resumed, no duplicates


def test_align_eval_reports_all_methods(stores):
    from alignment.evaluate import align_eval

    r = align_eval(str(stores / "rt_pairs.zarr"), steps=20, cfg=AlignerConfig(size=32, dim=16, width=16))
    assert set(r["overall"]) == {"gtcc", "uniform", "pixel_dtw"}
    for m in r["overall"].values():
        assert 0 <= m["within_1_frame"] <= 1 and -1 <= m["kendall_tau"] <= 1 and m["frames"] > 0


def test_bad_input_is_refused(stores, tmp_path):
    from alignment.evaluate import align_eval
    from alignment.stage import align_stores
    from pipelines.camera import CameraSpec
    from pipelines.generate import GenerateConfig, generate

    d = stores
    generate(GenerateConfig(robot="panda", tasks=["pick_and_lift"], episodes=1, fps=10,
                            camera=CameraSpec(width=32, height=32)), str(tmp_path / "fast.zarr"))
    with pytest.raises(ValueError, match="different frame rates"):
        align_stores(str(tmp_path / "fast.zarr"), str(d / "panda.zarr"), str(tmp_path / "p.zarr"))
    from pipelines.store import EpisodeStore

    one = EpisodeStore.create(str(tmp_path / "one.zarr"), dict(EpisodeStore.open(str(d / "panda.zarr")).attrs))
    src = EpisodeStore.open(str(d / "panda.zarr"))
    one.append_episode(src.episode(0), {k: v[0].item() for k, v in src.meta_table().items()})
    one.close()
    with pytest.raises(ValueError, match="at least 2 episodes per store"):
        align_stores(str(tmp_path / "one.zarr"), str(d / "sawyer.zarr"), str(tmp_path / "q.zarr"))
    const = EpisodeStore.create(str(tmp_path / "const.zarr"), dict(src.attrs))
    ep = src.episode(0)
    ep["rgb"] = np.repeat(ep["rgb"][:1], len(ep["rgb"]), axis=0)
    for i in range(2):
        const.append_episode(ep, {**{k: v[0].item() for k, v in src.meta_table().items()}, "seed": 100 + i,
                                  "scene_id": f"c{i}"})
    const.close()
    with pytest.raises(ValueError, match="constant"):
        align_stores(str(tmp_path / "const.zarr"), str(d / "sawyer.zarr"), str(tmp_path / "r.zarr"))
    align_stores(str(d / "sawyer.zarr"), str(d / "panda.zarr"), str(tmp_path / "g.zarr"), steps=2,
                 cfg=AlignerConfig(size=32, dim=16, width=16))
    with pytest.raises(ValueError, match="needs exact"):
        align_eval(str(tmp_path / "g.zarr"), steps=2)


def test_held_out_pairs_are_a_seeded_per_task_split():
    from alignment.evaluate import held_out_pairs

    tasks = ["a"] * 10 + ["b"] * 4
    held = held_out_pairs(tasks, 0.3, seed=0)
    assert held == held_out_pairs(tasks, 0.3, seed=0)  # deterministic
    assert sum(tasks[i] == "a" for i in held) == 3 and sum(tasks[i] == "b" for i in held) == 1
    assert held_out_pairs(tasks, 0.0, seed=0) == set()
    with pytest.raises(ValueError, match="fewer than two training episodes"):
        held_out_pairs(["a", "a"], 0.5, seed=0)


def test_aligner_settings_name_the_field():
    cfg = AlignerConfig().replace({"state_weight": "0", "per_task": "false", "size": "32"})
    assert cfg.state_weight == 0.0 and cfg.per_task is False and cfg.size == 32
    with pytest.raises(ValueError, match="unknown aligner setting 'stat_weight'.*state_weight"):
        AlignerConfig().replace({"stat_weight": 1})
    with pytest.raises(ValueError, match="window=4"):
        AlignerConfig().replace({"window": 4})
    with pytest.raises(ValueError, match="expects a float"):
        AlignerConfig().replace({"step_penalty": "lots"})


def test_the_step_penalty_keeps_a_steady_pace_where_costs_are_flat():
    rng = np.random.default_rng(0)
    flat = rng.uniform(0, 1e-3, (12, 12))  # nothing tells the frames apart
    diagonal = [(k, k) for k in range(12)]
    assert dtw_path(flat, step_penalty=0.0) != diagonal  # plain DTW wanders through the noise
    assert dtw_path(flat, step_penalty=0.1) == diagonal  # with the penalty: a steady pace
    truth = np.array([0, 1, 2, 2, 2, 3, 4])  # target frames 2-4 show one source moment (a pause)
    cost = np.ones((7, 5))
    cost[np.arange(7), truth] = 0.0
    assert np.array_equal(frame_map(dtw_path(cost, step_penalty=0.1), 7), truth)  # evidence beats the penalty


def test_the_tool_state_head_reads_the_state_off_unseen_frames(toy):
    a, b, cfg, model, _ = toy
    rng = np.random.default_rng(5)
    frames, state = square_video(30, (230, 40, 40), (40, 40, 40), rng)  # an episode it never saw
    pred = model.embed(to_tensor(frames)).state
    for k in (0, 1):  # standardised x, y against the true position: same order
        assert np.corrcoef(pred[:, k], state[:, k])[0, 1] > 0.9


def test_cli_align_eval_saves_and_rescores_a_model(stores, tmp_path):
    import json

    from typer.testing import CliRunner

    from cli.app import app

    runner = CliRunner()
    common = ["data", "align-eval", "--pairs", str(stores / "rt_pairs.zarr"), "--json"]
    res = runner.invoke(app, [*common, "--steps", "5", "--size", "32", "--dim", "16", "--set", "width=16",
                              "--save-model", str(tmp_path / "a.pt")])
    assert res.exit_code == 0, res.output
    first = json.loads(res.stdout[res.stdout.index("{"):])
    assert first["config"]["width"] == 16 and first["pairs_evaluated"] == 2 and (tmp_path / "a.pt").exists()
    res = runner.invoke(app, [*common, "--model", str(tmp_path / "a.pt"), "--set", "step_penalty=0",
                              "--set", "context=0"])
    assert res.exit_code == 0, res.output
    again = json.loads(res.stdout[res.stdout.index("{"):])
    assert again["config"]["step_penalty"] == 0 and again["config"]["width"] == 16  # the model's own settings kept
    res = runner.invoke(app, [*common, "--model", str(tmp_path / "a.pt"), "--set", "dim=8"])
    assert res.exit_code == 2 and "cannot change" in res.output
    res = runner.invoke(app, [*common, "--set", "contxt=2"])
    assert res.exit_code == 2 and "unknown aligner setting 'contxt'" in res.output


def test_a_head_trained_with_weight_zero_adds_no_alignment_cost():
    from alignment.model import Embedded

    rng = np.random.default_rng(3)
    z = np.cumsum(rng.normal(size=(20, 4)), 0)
    junk = Embedded(z, np.zeros(20), rng.random(20), rng.normal(size=(20, 4)) * 100)  # untrained heads' output
    w = random_warp(20, rng)
    off = AlignerConfig(state_weight=0.0, progress_weight=0.0, context=0)
    plain = AlignerConfig(state_cost=0.0, progress_cost=0.0, context=0)
    assert np.array_equal(align_embedded(junk, junk[w], off)[0], align_embedded(junk, junk[w], plain)[0])
    assert frame_errors(align_embedded(junk, junk[w], off)[0], w).mean() <= 1.0
