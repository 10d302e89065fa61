"""XSkill and VPP (issue 19) on the shared small Panda store replayed on a Sawyer: each phase learns
(skills that tell near clips from far ones, a video model that beats copying the frame, policies
whose validation error falls), a run stopped inside either phase resumes to the weights of an
uninterrupted one, both act through `eval imitate` on a held-out scene, and bad input is named."""

import json

import pytest
import torch
from typer.testing import CliRunner

from demojepa.config import load_config
from demojepa.data import DataError
from demojepa.runs import load_policy_run
from demojepa.train.policy import train_policy
from demojepa.xskill import sinkhorn
from conftest import SMALL

HEAD = {"policy.dim": 32, "policy.heads": 4, "policy.depth": 1, "policy.cond_depth": 1, "policy.horizon": 4,
        "policy.execute": 2, "policy.inference_steps": 4, "policy.ema_decay": 0.9,
        "policy.optim.batch_size": 16, "policy.optim.total": 60, "policy.optim.warmup": 5, "policy.optim.lr": 2e-3}
XSKILL = {"xskill.pool": 2, "xskill.dim": 32, "xskill.heads": 4, "xskill.depth": 1, "xskill.skill_dim": 16,
          "xskill.prototypes": 8, "xskill.snapshot": 8, "xskill.align_depth": 1, "xskill.tcn_negatives": 4,
          "xskill.optim.batch_size": 16, "xskill.optim.total": 80, "xskill.optim.warmup": 5, "xskill.optim.lr": 2e-3}
VPP = {"vpp.pool": 2, "vpp.dim": 32, "vpp.heads": 4, "vpp.depth": 2, "vpp.feature_blocks": [0, 1],
       "vpp.former_queries": 4, "vpp.former_depth": 1,
       "vpp.optim.batch_size": 16, "vpp.optim.total": 150, "vpp.optim.warmup": 5, "vpp.optim.lr": 2e-3}


def _cfg(**extra):
    return load_config("tiny", {**SMALL, **HEAD, **XSKILL, **VPP, **extra})


@pytest.fixture(scope="module")
def baseline_runs(paired_runs, tmp_path_factory):
    d, _ = paired_runs
    out = tmp_path_factory.mktemp("baselines")
    runs = {b: train_policy(str(d / "pairs.zarr"), _cfg(), out / b, encoder_spec=d / "s0", baseline=b)
            for b in ("xskill", "vpp")}
    return d, out, runs


def test_sinkhorn_balances_prototypes_over_the_batch():
    scores = torch.randn(64, 8, generator=torch.Generator().manual_seed(0))
    scores[:, 0] += 5                                  # every sample prefers prototype 0 (a softmax gives it all 64)
    assert torch.softmax(scores / 0.05, -1).sum(0)[0] > 63
    q = sinkhorn(scores, 0.05, 3)                      # XSkill's 3 iterations: no prototype takes the batch
    assert torch.allclose(q.sum(1), torch.ones(64), atol=1e-4) and q.sum(0).max() < 64 / 2
    assert torch.allclose(sinkhorn(scores, 0.05, 100).sum(0), torch.full((8,), 8.0), atol=0.5)   # converged: equal shares


def test_xskill_discovers_skills_and_its_policy_learns(baseline_runs):
    d, out, runs = baseline_runs
    r = runs["xskill"]
    skills = r.phases["xskill"]
    assert skills["complete"] and skills["validation"]["val_tcn_acc"] > 1 / 5 + 0.2   # chance: 1 of 5 clips
    assert skills["validation"]["val_loss"] < skills["validation_before"]["val_loss"]
    assert 0 <= skills["validation"]["prototype_agreement"] <= 1
    assert r.steps == 60 and r.val["val_loss"] < r.val_initial["val_loss"]
    assert r.val["val_align_cos"] > r.val_initial["val_align_cos"]                 # the aligner learns z_t
    encoder, loaded = load_policy_run(out / "xskill")
    assert loaded.meta["method"] == "xskill" and loaded.policy.cfg.extra_tokens == 1
    z = loaded.adapter.skills.clip_skills(torch.randn(10, 4, 48))
    assert z.shape == (10, 16) and torch.allclose(z.norm(dim=-1), torch.ones(10), atol=1e-5)


def test_vpp_video_model_predicts_and_its_policy_learns(baseline_runs):
    d, out, runs = baseline_runs
    r = runs["vpp"]
    video = r.phases["vpp"]["validation"]
    assert video["val_future_l1"] < r.phases["vpp"]["validation_before"]["val_future_l1"]
    assert r.val["val_loss"] < r.val_initial["val_loss"]
    _, loaded = load_policy_run(out / "vpp")
    v = loaded.adapter.video
    assert v.tasks == ["pick_and_lift", "push_button"] and v.task_ids(["push_button", "door"]).tolist() == [1, 2]
    obs = torch.randn(3, 4, 48)
    f = v.features(obs, v.task_ids(["push_button"] * 3))
    assert f.shape == (3, 3 * 4, 2 * 32) and torch.equal(f, v.features(obs, v.task_ids(["push_button"] * 3)))


@pytest.mark.parametrize("baseline", ["xskill", "vpp"])
def test_a_run_stopped_in_either_phase_resumes_to_the_uninterrupted_weights(paired_runs, baseline_runs, tmp_path,
                                                                             baseline):
    d, out, _ = baseline_runs
    first = "xskill.optim.total" if baseline == "xskill" else "vpp.optim.total"
    cfg = _cfg(**{first: 8, "policy.optim.total": 8, "run.ckpt_every": 4})
    args = dict(encoder_spec=d / "s0", baseline=baseline)
    straight = train_policy(str(d / "pairs.zarr"), cfg, tmp_path / "a", **args)
    stop1 = train_policy(str(d / "pairs.zarr"), cfg, tmp_path / "b", **args, max_steps=4)
    assert stop1.steps == 4 and stop1.run_dir.endswith(("skill_discovery", "video_model"))
    stop2 = train_policy(str(d / "pairs.zarr"), cfg, tmp_path / "b", **args, max_steps=4)   # phase 1 ends, phase 2 stops
    assert stop2.steps == 4 and not (tmp_path / "b" / "policy.json").exists()
    done = train_policy(str(d / "pairs.zarr"), cfg, tmp_path / "b", **args)
    assert done.steps == straight.steps == 8
    a, b = load_policy_run(tmp_path / "a")[1], load_policy_run(tmp_path / "b")[1]
    for x, y in ((a.policy, b.policy), (a.adapter.module, b.adapter.module)):
        for (k, p), q in zip(x.state_dict().items(), y.state_dict().values()):
            assert torch.equal(p, q), k


def test_xskill_and_vpp_act_through_eval_imitate_on_a_held_out_scene(baseline_runs, tmp_path):
    from cli.app import app

    d, out, _ = baseline_runs
    args = ["eval", "imitate", "--world-model", str(d / "s0"), "--pairs", str(d / "pairs.zarr"),
            "--xskill", str(out / "xskill"), "--vpp", str(out / "vpp"), "-o", str(tmp_path / "ev"),
            "-t", "push_button", "-n", "1", "-m", "xskill", "-m", "vpp", "--set", "imitate.max_steps=12", "--json"]
    runner = CliRunner()
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    recs = [json.loads(x) for x in (tmp_path / "ev" / "rollouts.jsonl").read_text().splitlines()]
    assert sorted(r["method"] for r in recs) == ["vpp", "xskill"]
    for r in recs:
        assert r["reason"] in ("success", "step_limit"), r["reason"]
        assert 1 <= r["steps"] <= 12 and not r["follows_goals"]
        assert all(len(s["action"]) == 7 and s["distance"] is None for s in r["log"])
    # bad input, named: a run of another method, pixels for a latent baseline, a pool off the grid
    res = runner.invoke(app, [*args[:6], "--xskill", str(out / "vpp"), "-m", "xskill", "-o", str(tmp_path / "x")])
    assert res.exit_code != 0 and "is a vpp run" in res.output
    with pytest.raises(DataError, match="policy.vision must be latents"):
        train_policy(str(d / "pairs.zarr"), _cfg(**{"policy.vision": "pixels"}), tmp_path / "p",
                     encoder_spec=d / "s0", baseline="xskill")
    with pytest.raises(DataError, match="must divide the encoder's 4x4 patch grid"):
        train_policy(str(d / "pairs.zarr"), _cfg(**{"vpp.pool": 3}), tmp_path / "q", encoder_spec=d / "s0",
                     baseline="vpp")
