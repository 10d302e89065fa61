"""The training stack on a real (small) Panda store: data windows, losses fall, exact resume,
checkpoint formats, bad input, the CLI, the world-model evaluation."""

import csv
import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from demojepa.checkpoint import CheckpointError, load_model, save_model
from demojepa.config import load_config
from demojepa.data import DataError, EpochBatchSampler, StoreFrames, WindowDataset, split_episodes
from demojepa.train.encoder import train_encoder
from demojepa.runs import load_world_model
from demojepa.train.stage0 import train_stage0
from pipelines.store import EpisodeStore

SMALL = {"encoder.img_size": 64, "encoder.embed_dim": 48, "encoder.depth": 2, "encoder.heads": 4,
         "world_model.dim": 48, "world_model.depth": 2, "world_model.heads": 4,
         "pretrain.predictor_dim": 32, "pretrain.predictor_depth": 1,
         "pretrain.optim.batch_size": 4, "pretrain.optim.total": 12, "pretrain.optim.warmup": 2,
         "stage0.optim.batch_size": 8, "stage0.optim.total": 40, "stage0.optim.warmup": 4,
         "stage0.optim.lr": 2e-3, "run.log_every": 2, "run.ckpt_every": 6, "data.val_fraction": 0.25}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from pipelines.camera import CameraSpec
    from pipelines.generate import GenerateConfig, generate

    path = tmp_path_factory.mktemp("wm") / "panda.zarr"
    generate(GenerateConfig(robot="panda", tasks=["push_button", "pick_and_lift"], episodes=3,
                            camera=CameraSpec(width=64, height=64)), str(path))
    return str(path)


@pytest.fixture(scope="module")
def cfg():
    return load_config("tiny", SMALL)


@pytest.fixture(scope="module")
def encoder_run(store, cfg, tmp_path_factory):
    run = tmp_path_factory.mktemp("enc")
    result = train_encoder(store, cfg, run)
    return run, result


def test_split_holds_out_whole_episodes_per_task(store):
    with EpisodeStore.open(store) as s:
        split = split_episodes(s, 0.25, seed=0)
        tasks = s.meta_table()["task"]
    assert not set(split.train) & set(split.val)
    assert sorted(split.train + split.val) == list(range(6))
    assert {tasks[i] for i in split.val} == {"push_button", "pick_and_lift"}      # one per task
    assert split == split_episodes(EpisodeStore.open(store), 0.25, seed=0)


def test_split_seed_keeps_the_held_out_scenes_under_another_run_seed(store, encoder_run, tmp_path):
    # a rerun with another run.seed (init, batch order) holds out the first run's scenes when told to
    with EpisodeStore.open(store) as s:
        first = split_episodes(s, 0.25, seed=0)
        other = next(k for k in range(1, 50) if split_episodes(s, 0.25, seed=k).val != first.val)
    cfg = load_config("tiny", {**SMALL, "stage0.optim.total": 2, "stage0.optim.warmup": 1,
                                "run.seed": other, "data.split_seed": 0})
    train_stage0(store, cfg, tmp_path / "s0", encoder_run[0])
    assert load_world_model(tmp_path / "s0")[2]["split"]["val"] == first.val


def test_windows_never_cross_episodes(store):
    with EpisodeStore.open(store) as s:
        lengths = [s.episode_slice(i).stop - s.episode_slice(i).start for i in range(s.n_episodes)]
    src = StoreFrames(store, [0, 1, 2], in_memory=False)
    ds = WindowDataset(src, 4)
    assert len(ds) == sum(n - 3 for n in lengths[:3])
    last = ds[len(ds) - 1]
    ep = src.episodes[-1]
    with EpisodeStore.open(store) as s:
        truth = s.episode(ep, ["rgb", "state"])
    assert np.array_equal(last["rgb"].numpy(), truth["rgb"][-4:])
    assert np.allclose(last["state"].numpy(), truth["state"][-4:])


def test_sampler_shards_and_resumes_mid_epoch():
    s = EpochBatchSampler(40, 4, seed=3)
    full = list(s)
    s.set_position(0, 4)
    assert list(s) == full[4:]
    r0, r1 = EpochBatchSampler(40, 4, 3, rank=0, world=2), EpochBatchSampler(40, 4, 3, rank=1, world=2)
    flat = [i for b in list(r0) + list(r1) for i, _ in b]
    assert len(flat) == len(set(flat)) == 40
    with pytest.raises(DataError, match="fewer than one batch"):
        EpochBatchSampler(3, 4, 0)


def test_encoder_pretraining_lowers_the_loss_and_exports(encoder_run):
    run, result = encoder_run
    losses = [r["loss"] for r in result.history]
    assert result.steps == 12 and np.mean(losses[-2:]) < losses[0]
    tensors, meta = load_model(run, "encoder")
    assert meta["kind"] == "encoder" and meta["encoder"]["img_size"] == 64
    assert "blocks.0.attn.qkv.weight" in tensors
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    assert [int(r["step"]) for r in rows] == list(range(2, 13, 2))
    assert rows[2]["val_loss"] and not rows[1]["val_loss"]                 # validation at each checkpoint
    assert (run / "tb").is_dir()


def test_stage0_loss_falls_and_the_run_loads(store, encoder_run, tmp_path):
    # the V-JEPA 2-AC parameterisation (no residual) starts far from the targets: the loss must fall
    cfg = load_config("tiny", {**SMALL, "world_model.residual": False})
    run = tmp_path / "s0"
    result = train_stage0(store, cfg, run, encoder_run[0])
    losses = [r["loss"] for r in result.history]
    assert result.steps == 40
    assert np.mean(losses[-3:]) < 0.8 * np.mean(losses[:3])
    encoder, wm, meta = load_world_model(run)
    assert meta["split"]["val"] and meta["robot"] == "panda"
    with EpisodeStore.open(store) as s:
        rgb = torch.from_numpy(s.frames("rgb", 0, 1))[None]
        state = torch.from_numpy(s.frames("state", 0, 1)[0])
    z = torch.nn.functional.layer_norm(encoder.encode_frames(rgb)[0, 0], (48,))
    pred = wm.rollout(z, state, torch.zeros(5, 2, 7))
    assert pred.shape == (5, 2, 16, 48) and torch.isfinite(pred).all()


def test_resume_gives_the_same_next_loss(store, cfg, encoder_run, tmp_path):
    c = load_config("tiny", {**SMALL, "stage0.optim.total": 12})
    straight = train_stage0(store, c, tmp_path / "a", encoder_run[0])
    first = train_stage0(store, c, tmp_path / "b", encoder_run[0], max_steps=6)      # killed after the checkpoint
    assert first.steps == 6 and not (tmp_path / "b" / "world_model.json").exists()
    resumed = train_stage0(store, c, tmp_path / "b", encoder_run[0])
    assert resumed.resumed_from == 6 and resumed.steps == 12
    a = {r["step"]: r["loss"] for r in straight.history}
    b = {r["step"]: r["loss"] for r in resumed.history}
    assert set(b) == {8, 10, 12}
    for step in b:
        assert b[step] == pytest.approx(a[step], rel=1e-5, abs=1e-7)
    rows = [int(r["step"]) for r in csv.DictReader((tmp_path / "b" / "metrics.csv").open())]
    assert rows == sorted(set(rows)) == [2, 4, 6, 8, 10, 12]                       # no duplicate rows


def test_the_state_probe_clipped_apart_leaves_the_world_model_its_own_update(store, encoder_run, tmp_path):
    # F_wm and the probe share no weight; apart, F_wm trains the same whatever the probe's loss weighs,
    # under one global clip a heavier probe scales F_wm's update down (README, a stage 0 stuck at copy-last)
    def wm_after(name, **over):
        c = load_config("tiny", {**SMALL, "stage0.optim.total": 6, "stage0.probe_weight": 10.0, **over})
        result = train_stage0(store, c, tmp_path / name, encoder_run[0])
        wm = load_world_model(tmp_path / name)[1]
        return result, {k: v for k, v in wm.state_dict().items() if not k.startswith("state_probe.")}

    apart, a = wm_after("apart", **{"stage0.clip_probe_apart": True})
    light = wm_after("light", **{"stage0.clip_probe_apart": True, "stage0.probe_weight": 1.0})[1]
    shared, b = wm_after("shared", **{"stage0.clip_probe_apart": False})
    assert all(torch.equal(a[k], light[k]) for k in a)
    assert not all(torch.equal(a[k], b[k]) for k in a)
    row = apart.history[-1]
    assert row["grad_norm_probe"] > 1.0 > row["grad_norm"]       # the probe's own norm, and F_wm's under the clip
    assert "grad_norm_probe" not in shared.history[-1] and shared.history[-1]["grad_norm"] > 1.0


def test_bad_input_is_named(store, cfg, encoder_run, tmp_path):
    # a store without actions (a source store)
    src = tmp_path / "noact.zarr"
    with EpisodeStore.open(store) as s, EpisodeStore.create(str(src), {"robot": "sawyer", "fps": 5, "config": {}}) as d:
        ep = s.episode(0, ["rgb", "state"])
        meta = {k: v[0] for k, v in s.meta_table().items() if k in ("task", "variation", "seed", "success")}
        d.append_episode(ep, meta)
    with pytest.raises(DataError, match="no 'action'"):
        train_stage0(str(src), cfg, tmp_path / "x", encoder_run[0])
    # loss weights for two views on a one-view encoder: named before anything is written
    with pytest.raises(ValueError, match=r"stage0\.view_weights has 2 weight\(s\), but the encoder encodes 1"):
        train_stage0(store, load_config("tiny", {**SMALL, "stage0.view_weights": [1.0, 0.25]}), tmp_path / "w",
                     encoder_run[0])
    assert not (tmp_path / "w").exists()
    # frames of another size than the encoder's
    big = load_config("tiny", {**SMALL, "encoder.img_size": 128})
    with pytest.raises(ValueError, match="expects 128x128"):
        train_encoder(store, big, tmp_path / "y")
    # a run directory of another config is not silently resumed
    with pytest.raises(CheckpointError, match="another config"):
        train_encoder(store, load_config("tiny", {**SMALL, "encoder.depth": 1}), encoder_run[0])
    # a checkpoint of another kind / architecture / torn write
    with pytest.raises(CheckpointError, match="no world_model model"):
        load_model(encoder_run[0], "world_model")
    with pytest.raises(CheckpointError, match="expected 'world_model'"):
        load_model(encoder_run[0] / "encoder.safetensors", "world_model")
    tensors, meta = load_model(encoder_run[0], "encoder")
    save_model(tmp_path / "enc" / "encoder", tensors, {**meta, "encoder": {**meta["encoder"], "embed_dim": 96, "heads": 4}})
    from demojepa.encoder_io import load_encoder
    with pytest.raises(CheckpointError, match="shape mismatch"):
        load_encoder(tmp_path / "enc")
    (tmp_path / "enc" / "encoder.json").write_text(json.dumps({**meta, "step": 999, "format": "djepa-model"}))
    with pytest.raises(CheckpointError, match="interrupted"):
        load_model(tmp_path / "enc", "encoder")


def test_a_stage0_no_better_than_copy_last_is_reported_and_warned():
    from types import SimpleNamespace

    from cli.train import _stage0_verdict
    from demojepa.train.stage0 import ESCAPE_RATIO, ESCAPE_STEP, LEARNT_RATIO, copy_last_ratio, not_learnt

    assert copy_last_ratio({"val_tf": 0.02, "val_copy_last": 0.04}) == pytest.approx(0.5)
    assert copy_last_ratio(None) is None and copy_last_ratio({"val_loss": 0.2}) is None
    done = dict(steps=6000, total_steps=6000)
    # the twin camera's rerun: 6000 steps at copy-last's error (runs/tf/stage0.json's figures)
    stuck = SimpleNamespace(val={"val_tf": 0.034292, "val_copy_last": 0.034076}, **done)
    fields, warning = _stage0_verdict(stuck)
    assert fields["copy_last_ratio"] == pytest.approx(1.00634, abs=1e-4) and "learnt next to nothing" in warning
    assert _stage0_verdict(SimpleNamespace(val={"val_tf": 0.0156, "val_copy_last": 0.0272}, **done))[1] is None
    # an unfinished run (it resumes) and a run without validation are not judged
    assert _stage0_verdict(SimpleNamespace(val=stuck.val, steps=500, total_steps=6000))[1] is None
    assert _stage0_verdict(SimpleNamespace(val=None, **done)) == ({"copy_last_ratio": None}, None)
    assert 0.5 < LEARNT_RATIO < 1
    # the recipe's early look at step ESCAPE_STEP (1500): the stuck run is set aside there (1.013),
    # the slowest run that left copy-last (the wrist camera's, 0.945 at 1500; 0.683 at 6000) is not
    at_1500 = {"val_tf": 0.0345208, "val_copy_last": 0.0340760}
    assert ESCAPE_STEP == 1500 and "(>= 0.98)" in not_learnt(at_1500, ESCAPE_RATIO)
    assert not_learnt({"val_tf": 0.0195594, "val_copy_last": 0.0207075}, ESCAPE_RATIO) is None


def test_cli_train_and_eval(store, tmp_path):
    from cli.app import app

    runner = CliRunner()
    sets = [a for k, v in SMALL.items() for a in ("--set", f"{k}={v}")] + ["--set", "stage0.optim.total=20"]
    # without --encoder, stage 0 pretrains one first (OUT/encoder_pretrain)
    res = runner.invoke(app, ["train", "stage0", "--store", store, "--out", str(tmp_path / "s0"), "--json", *sets])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout[res.stdout.index("{"):])
    assert summary["complete"] and summary["steps"] == 20
    v = summary["validation"]
    assert summary["copy_last_ratio"] == pytest.approx(v["val_tf"] / v["val_copy_last"])
    assert load_model(tmp_path / "s0" / "encoder_pretrain", "encoder")[1]["step"] == 12
    res = runner.invoke(app, ["eval", "world-model", "--checkpoint", str(tmp_path / "s0"), "--store", store,
                              "--steps", "2", "--windows", "16", "--random-actions", "4", "--plan-windows", "4",
                              "--set", "plan.samples=16", "--json"])
    assert res.exit_code == 0, res.output
    ev = json.loads(res.stdout[res.stdout.index("{"):])
    assert ev["held_out"] == "validation split" and [r["step"] for r in ev["rollout"]] == [1, 2]
    assert all(r["copy_last"] > 0 and r["error"] > 0 for r in ev["rollout"])
    assert ev["per_view"] is None   # one view (stacked views: each view's ratio per step)
    assert 0 <= ev["action_sensitivity"]["fraction_recorded_lower"] <= 1
    assert set(ev["gripper_sensitivity"]["tasks"]) == {"push_button", "pick_and_lift"}   # both close the gripper
    for g in ev["gripper_sensitivity"]["tasks"].values():   # transitions where the gripper moves, per task
        assert g["transitions"] >= 1 and 0 <= g["fraction_recorded_lower"] <= 1
    plan = ev["planning_to_recorded_goals"]
    assert plan["windows"] == 4 and plan["horizon"] == 2 and plan["translation_error_mm_median"] >= 0
    assert 0 <= plan["fraction_plan_energy_below_recorded"] <= 1
    # split along the store camera's ray, across it and up: components of each window's vector, so
    # each direction's median is at most the norm's
    assert set(plan["by_direction"]) == {"v0_ray", "v0_across", "v0_up"}
    for d in plan["by_direction"].values():
        assert 0 <= d["error_mm_median"] <= plan["translation_error_mm_median"] + 1e-6
        assert 0 <= d["recorded_mm_median"] <= plan["recorded_translation_mm_median"] + 1e-6
    # an ensemble of the run with itself predicts as the run; the disagreement penalty needs an ensemble
    small = ["--steps", "2", "--windows", "16", "--random-actions", "4", "--plan-windows", "4", "--set", "plan.samples=16"]
    base = ["eval", "world-model", "--checkpoint", str(tmp_path / "s0"), "--store", store, *small,
            "--set", "plan.disagreement=1"]
    res = runner.invoke(app, [*base, "--ensemble", str(tmp_path / "s0"), "--json"])
    assert res.exit_code == 0, res.output
    ens = json.loads(res.stdout[res.stdout.index("{"):])
    assert ens["ensemble"] == [str(tmp_path / "s0")] and ev["ensemble"] == []
    assert [r["error"] for r in ens["rollout"]] == pytest.approx([r["error"] for r in ev["rollout"]], rel=1e-4)
    res = runner.invoke(app, base)
    assert res.exit_code == 2 and "needs an ensemble" in res.output and "Traceback" not in res.output
    res = runner.invoke(app, ["train", "encoder", "--store", store, "--out", str(tmp_path / "e"),
                              "--set", "encoder.dept=3"])
    assert res.exit_code == 2 and "encoder.dept" in res.output and "unknown field" in res.output
    assert not (tmp_path / "e").exists()


def test_torchrun_two_processes_train_data_parallel(store, encoder_run, tmp_path):
    """`torchrun --nproc-per-node 2` on the CPU (gloo): both ranks train, rank 0 writes the run."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    sets = [a for k, v in {**SMALL, "stage0.optim.total": 4, "stage0.optim.warmup": 1, "stage0.optim.batch_size": 4}.items()
            for a in ("--set", f"{k}={v}")]
    torchrun = Path(sys.executable).with_name("torchrun")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run([str(torchrun), "--standalone", "--nproc-per-node", "2", "-m", "cli.app", "train", "stage0",
                          "--store", store, "--encoder", str(encoder_run[0]), "--out", str(tmp_path / "ddp"),
                          "--json", *sets], capture_output=True, text=True, env=env, timeout=300,
                         cwd=Path(__file__).resolve().parents[1])
    assert res.returncode == 0, res.stderr[-3000:]
    _, meta = load_model(tmp_path / "ddp", "world_model")
    assert meta["step"] == 4
    rows = list(csv.DictReader((tmp_path / "ddp" / "metrics.csv").open()))
    assert [int(r["step"]) for r in rows] == [2, 4]
    assert float(rows[-1]["samples_per_s"]) > 0


def test_worker_processes_read_the_store_lazily_and_load_the_same_batches(store):
    from torch.utils.data import DataLoader

    src = StoreFrames(store, [0, 2, 4], in_memory=False)
    ds = WindowDataset(src, 3)
    batches = {}
    for workers in (2, 0):
        loader = DataLoader(ds, batch_sampler=EpochBatchSampler(len(ds), 4, seed=1), num_workers=workers)
        batches[workers] = [b for _, b in zip(range(5), loader)]
        if workers:
            assert src._store is None              # the parent opened no reader; each worker its own
    for a, b in zip(batches[0], batches[2]):
        assert torch.equal(a["rgb"], b["rgb"]) and torch.equal(a["action"], b["action"])


def test_on_the_fly_encoding_from_zarr_matches_cached_latents(store, encoder_run, tmp_path):
    """The `paper` path (frames read from Zarr by loader workers, encoded per batch) trains exactly
    like the cached-latents path."""
    base = {**SMALL, "stage0.optim.total": 3, "stage0.optim.warmup": 1, "run.log_every": 1}
    cached = train_stage0(store, load_config("tiny", base), tmp_path / "c", encoder_run[0])
    lazy = train_stage0(store, load_config("tiny", {**base, "stage0.cache_latents": False, "data.in_memory": False,
                                                    "data.workers": 2}), tmp_path / "l", encoder_run[0])
    assert [r["step"] for r in lazy.history] == [1, 2, 3]
    for a, b in zip(cached.history, lazy.history):
        assert b["loss"] == pytest.approx(a["loss"], rel=1e-4)
