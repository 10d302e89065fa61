"""Dreamer Predictor, stage 1 and stage 2 on a real (small) Panda store replayed on a Sawyer."""

import json
import shutil

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from demojepa.checkpoint import CheckpointError, load_model
from demojepa.config import SplitConfig, load_config
from demojepa.data import DataError, PairWindows
from demojepa.dreamer import DreamerPredictor
from demojepa.runs import load_dreamer, load_world_model
from demojepa.train.stage1 import Stage1Objective, train_stage1
from demojepa.train.stage2 import Stage2Objective, train_stage2
from pipelines.pairs import PairsError
from conftest import SMALL

@pytest.fixture(scope="module")
def runs(paired_runs):
    return paired_runs


def test_predictor_shapes_and_both_fusions():
    cfg = load_config("tiny", SMALL)
    torch.manual_seed(0)
    z = [torch.randn(3, 16, 48) for _ in range(3)]
    for fusion in ("conv3d", "meanpool"):
        p = DreamerPredictor(cfg.dreamer.model_copy(update={"fusion": fusion}), cfg.encoder)
        goal = p(*z)
        assert goal.shape == (3, 16, 48)
        assert torch.allclose(goal.mean(-1), torch.zeros(3, 16), atol=1e-5)       # layer-normed like the targets
        assert hasattr(p, "fusion") == (fusion == "conv3d")
    with pytest.raises(ValueError, match="tokens per frame"):
        p(torch.randn(1, 9, 48), torch.randn(1, 9, 48), torch.randn(1, 9, 48))


def test_temporal_perturbation_stays_in_the_episode():
    fm = np.array([0, 0, 1, 2, 4, 5, 7, 8])                      # a monotone map into a 9-frame source episode
    h = torch.arange(20, dtype=torch.float32).view(20, 1, 1).expand(20, 4, 2)
    ds = PairWindows(h, h, [(0, 10, fm)], n=2, r=3)
    assert len(ds) == len(fm) - 2
    seen = set()
    for i in range(len(ds)):
        for seed in range(60):
            x = ds[(i, seed)]
            assert -3 <= x["delta"] <= 3
            si, sj = ds.source_index(0, x["k"], x["delta"])
            assert 0 <= si <= fm.max() and sj == fm[x["k"] + 2]
            assert x["z_s"][0, 0] == 10 + si and x["goal"][0, 0] == x["k"] + 2
            seen.add(x["delta"])
    assert seen == set(range(-3, 4))
    assert ds[0]["delta"] == 0                                     # no seed (validation): no perturbation


def test_split_suites():
    s = SplitConfig()                                              # the paper's split
    assert (s.suite("close_box"), s.suite("pick_up_cup"), s.suite("close_drawer"), s.suite("lift")) == \
        ("grounding", "bridging", "zero_shot", "zero_shot")
    assert SplitConfig(stage1_tasks=(), stage2_tasks=()).suite("lift") == "grounding"
    with pytest.raises(ValueError, match="unknown task"):
        SplitConfig(stage1_tasks=("nope",))


def test_stage1_loss_falls_trains_only_the_predictor_and_meanpool_shares_the_path(runs, tmp_path):
    d, cfg = runs
    result = train_stage1(str(d / "pairs.zarr"), cfg, tmp_path / "s1", d / "s0")
    losses = [r["loss"] for r in result.history]
    assert np.mean(losses[-3:]) < 0.7 * np.mean(losses[:3])
    encoder, predictor, meta = load_dreamer(tmp_path / "s1")
    assert meta["pairs_split"]["val"] and not set(meta["pairs_split"]["val"]) & set(meta["pairs_split"]["train"])
    # gradients reach P only: the encoder is frozen (its latents are inputs)
    predictor.requires_grad_(True)
    x = [torch.randn(2, 16, 48) for _ in range(4)]
    loss, _ = Stage1Objective(predictor).loss({"z_t": x[0], "z_s": x[1], "z_sn": x[2], "goal": x[3]}, None)
    loss.backward()
    assert all(p.grad is not None for p in predictor.parameters())
    assert all(p.grad is None and not p.requires_grad for p in encoder.parameters())
    mp = load_config("tiny", {**SMALL, "dreamer.fusion": "meanpool", "stage1.optim.total": 6})
    r2 = train_stage1(str(d / "pairs.zarr"), mp, tmp_path / "mp", d / "s0")
    assert r2.steps == 6 and load_model(tmp_path / "mp", "dreamer")[1]["dreamer"]["fusion"] == "meanpool"


def test_stage2_updates_only_the_world_model_and_exports_what_the_planner_needs(runs, tmp_path):
    d, cfg = runs
    train_stage1(str(d / "pairs.zarr"), load_config("tiny", {**SMALL, "stage1.optim.total": 6}), tmp_path / "s1", d / "s0")
    _, wm0, _ = load_world_model(d / "s0")
    result = train_stage2(str(d / "pairs.zarr"), cfg, tmp_path / "s2", d / "s0", tmp_path / "s1")
    assert result.steps == 6 and {"plan", "stage0"} <= set(result.history[-1])
    encoder, wm, meta = load_world_model(tmp_path / "s2")                 # loads like a stage-0 run
    assert any(not torch.equal(a, b) for a, b in zip(wm0.state_dict().values(), wm.state_dict().values()))
    _, p_before, _ = load_dreamer(tmp_path / "s1")
    _, p_after, _ = load_dreamer(tmp_path / "s2")
    assert all(torch.equal(a, b) for a, b in zip(p_before.state_dict().values(), p_after.state_dict().values()))
    # one step by hand: gradient on F_wm, none on P
    wm.requires_grad_(True)
    obj = Stage2Objective(wm, p_after, cfg)
    B = 2
    batch = {"z_t": torch.randn(B, 16, 48), "z_s": torch.randn(B, 16, 48), "z_sn": torch.randn(B, 16, 48),
             "h": torch.randn(B, 3, 16, 48), "state": torch.rand(B, 3, 7), "action": 0.01 * torch.randn(B, 3, 7)}
    obj.loss(batch, None)[0].backward()
    assert wm.predictor_blocks[0].attn.qkv.weight.grad is not None
    assert all(p.grad is None for p in p_after.parameters())


def test_bad_input_is_named(runs, tmp_path):
    d, cfg = runs
    with pytest.raises(DataError, match="not shorter than any paired episode"):
        train_stage1(str(d / "pairs.zarr"), load_config("tiny", {**SMALL, "stage1.n": 500}), tmp_path / "a", d / "s0")
    moved = tmp_path / "pairs.zarr"
    shutil.copytree(d / "pairs.zarr", moved)
    with pytest.raises(PairsError, match="does not exist"):
        train_stage1(str(moved), cfg, tmp_path / "b", d / "s0")
    with pytest.raises(DataError, match="no training pairs"):
        train_stage1(str(d / "pairs.zarr"), load_config("tiny", {**SMALL, "split.stage1_tasks": ["lift"]}),
                     tmp_path / "c", d / "s0")
    # a stage-1 run on another encoder cannot drive stage 2
    other = load_config("tiny", {**SMALL, "run.seed": 1, "stage1.optim.total": 3})
    from demojepa.train.encoder import train_encoder
    train_encoder(str(d / "panda.zarr"), other, tmp_path / "enc1")
    train_stage1(str(d / "pairs.zarr"), other, tmp_path / "s1x", tmp_path / "enc1")
    with pytest.raises(CheckpointError, match="another encoder"):
        train_stage2(str(d / "pairs.zarr"), cfg, tmp_path / "s2", d / "s0", tmp_path / "s1x")
    # stage 2's stage-0 loss with weights for two views on a one-view world model
    with pytest.raises(ValueError, match=r"stage0\.view_weights has 2 weight\(s\)"):
        train_stage2(str(d / "pairs.zarr"), load_config("tiny", {**SMALL, "stage0.view_weights": [1.0, 0.5]}),
                     tmp_path / "s2w", d / "s0", tmp_path / "s1x")
    assert not (tmp_path / "s2w").exists()


def test_cli_stage1_and_eval_predictor(runs, tmp_path):
    from cli.app import app

    d, _ = runs
    sets = [a for k, v in {**SMALL, "stage1.optim.total": 20}.items() for a in ("--set", f"{k}={v}")]
    runner = CliRunner()
    res = runner.invoke(app, ["train", "stage1", "--pairs", str(d / "pairs.zarr"), "--encoder", str(d / "s0"),
                              "--out", str(tmp_path / "s1"), "--json", *sets])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["eval", "predictor", "--checkpoint", str(tmp_path / "s1"), "--pairs",
                              str(d / "pairs.zarr"), "--json"])
    assert res.exit_code == 0, res.output
    ev = json.loads(res.stdout[res.stdout.index("{"):])
    a = ev["suites"]["all"]
    assert ev["held_out"] == "validation split" and a["pairs"] >= 2 and a["samples"] > 0
    assert a["goal_mse"] < a["naive_mse"]          # the source latent is no goal for the target arm
    assert 0 <= a["retrieval_at_1"] <= a["retrieval_within_1"] <= 1
    res = runner.invoke(app, ["train", "stage1", "--pairs", str(d / "panda.zarr"), "--encoder", str(d / "s0"),
                              "--out", str(tmp_path / "x")])
    assert res.exit_code == 2 and "not a pairs store" in res.output
