"""The action-policy baselines (Diffusion Policy, Demo-DP) on a real (small) Panda store replayed
on a Sawyer: they learn the recorded actions, resume, run through `eval imitate` on a held-out
scene, and refuse bad input with the problem named."""

import json

import pytest
import torch
from typer.testing import CliRunner

from demojepa.checkpoint import CheckpointError
from demojepa.config import EncoderConfig, PolicyConfig, load_config
from demojepa.data import DataError
from demojepa.latents import PairLatents
from demojepa.policy import DiffusionPolicy, PolicyActor
from demojepa.runs import load_policy
from demojepa.latents import policy_windows
from demojepa.train.policy import train_policy
from conftest import SMALL

POLICY = {"policy.dim": 32, "policy.heads": 4, "policy.depth": 1, "policy.cond_depth": 1, "policy.horizon": 4,
          "policy.execute": 2, "policy.inference_steps": 4, "policy.ema_decay": 0.9,
          "policy.optim.batch_size": 16, "policy.optim.total": 240, "policy.optim.warmup": 5, "policy.optim.lr": 2e-3}


def _cfg(**extra):
    return load_config("tiny", {**SMALL, **POLICY, **extra})


@pytest.fixture(scope="module")
def policy_runs(paired_runs, tmp_path_factory):
    """(data dir, runs dir with s1 / dp / demo_dp, the dp FitResult, the demo-dp FitResult) on the
    shared tiny paired store."""
    from demojepa.train.stage1 import train_stage1

    d, cfg = paired_runs
    out = tmp_path_factory.mktemp("policies")
    train_stage1(str(d / "pairs.zarr"), cfg, out / "s1", d / "s0")
    dp = train_policy(str(d / "pairs.zarr"), _cfg(), out / "dp", encoder_spec=d / "s0")
    demo = train_policy(str(d / "pairs.zarr"), _cfg(**{"policy.optim.total": 40}), out / "demo_dp", stage1=out / "s1")
    return d, out, dp, demo


def _windows_error(policy, ds, n=24):
    """Mean distance (mm) of the sampled first action to the recorded one on the first n samples."""
    batch = {k: torch.stack([ds[i][k] for i in range(n)]) for k in ("obs_hist", "state", "actions")}
    a = policy.sample(policy.condition(batch["obs_hist"], batch["state"]), torch.Generator().manual_seed(0))[:, 0]
    return float(1e3 * (a[:, :3] - batch["actions"][:, 0, :3]).norm(dim=-1).mean())


def test_dp_learns_the_recorded_actions(policy_runs):
    d, out, result, _ = policy_runs
    assert result.steps == 240 and result.history[-1]["loss"] < result.history[0]["loss"]
    assert result.val["val_action_mm"] < result.val_initial["val_action_mm"]
    encoder, policy, meta = load_policy(out / "dp")
    assert meta["method"] == "dp" and meta["train_scenes"] and not policy.cfg.goal
    # on its own training windows the trained policy's actions are closer to the recorded ones than
    # an untrained policy's with the same normalisation
    from demojepa.latents import pair_latents

    cfg = _cfg()
    latents = pair_latents(str(d / "pairs.zarr"), encoder, cfg, torch.device("cpu"))
    ds, _ = policy_windows(latents, cfg, cfg.stage1.n)
    untrained = DiffusionPolicy(policy.cfg, encoder.cfg).eval()
    for name in ("action_low", "action_high", "state_mean", "state_std"):
        getattr(untrained, name).copy_(getattr(policy, name))
    assert _windows_error(policy, ds) < 0.7 * _windows_error(untrained, ds)


def test_demo_dp_is_conditioned_on_the_predictors_goal_and_a_run_resumes(policy_runs, tmp_path):
    d, out, _, demo = policy_runs
    _, policy, meta = load_policy(out / "demo_dp")
    assert meta["method"] == "demo-dp" and policy.cfg.goal and (out / "demo_dp" / "dreamer.json").exists()
    assert demo.val["val_loss"] < demo.val_initial["val_loss"]
    with pytest.raises(ValueError, match="goal"):
        policy.condition(torch.zeros(1, 2, 16, 48), torch.zeros(1, 7))
    # resume: a run stopped half-way finishes where an uninterrupted one does, its EMA continued
    cfg = _cfg(**{"policy.optim.total": 12, "run.ckpt_every": 6})
    half = train_policy(str(d / "pairs.zarr"), cfg, tmp_path / "r", stage1=out / "s1", max_steps=6)
    assert half.steps == 6 and not (tmp_path / "r" / "policy.json").exists()
    full = train_policy(str(d / "pairs.zarr"), cfg, tmp_path / "r", stage1=out / "s1")
    assert full.resumed_from == 6 and full.steps == 12
    once = train_policy(str(d / "pairs.zarr"), cfg, tmp_path / "once", stage1=out / "s1")
    a, b = load_policy(tmp_path / "r")[1], load_policy(tmp_path / "once")[1]
    assert all(torch.allclose(x, y, atol=1e-5) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    assert once.loss == pytest.approx(full.loss, rel=1e-4)


def test_the_actor_runs_chunks_receding_horizon():
    enc = EncoderConfig(img_size=32, patch_size=16, embed_dim=12, depth=1, heads=2)
    policy = DiffusionPolicy(PolicyConfig(dim=16, heads=2, depth=1, cond_depth=0, horizon=4, execute=3,
                                          obs_frames=2, inference_steps=2), enc).eval()
    chunks, seen = [], []
    sample, condition = policy.sample, policy.condition

    def spy_sample(memory, g=None):
        chunks.append(sample(memory, g)[0])
        return chunks[-1][None]

    def spy_condition(z_hist, state, goal=None, extra=None):
        seen.append(z_hist[0].clone())
        return condition(z_hist, state, goal, extra)

    policy.sample, policy.condition = spy_sample, spy_condition
    actor = PolicyActor(policy)
    zs = [torch.full((4, 12), float(k)) for k in range(7)]
    actions = [actor.act(z, torch.zeros(7), None).actions[0] for z in zs]
    assert len(chunks) == 3                                                  # chunks predicted at steps 0, 3, 6
    executed = torch.stack(actions)
    assert torch.equal(executed[:3], chunks[0][:3]) and torch.equal(executed[3:6], chunks[1][:3])
    assert torch.equal(executed[6], chunks[2][0])                            # each chunk's first `execute`, in order
    # the history: the first frame repeated at the start, then the last two frames, newest last
    assert torch.equal(seen[0], torch.stack([zs[0], zs[0]])) and torch.equal(seen[1], torch.stack([zs[2], zs[3]]))
    actor.reset()
    actor.act(zs[5], torch.zeros(7), None)
    assert len(chunks) == 4 and torch.equal(seen[-1], torch.stack([zs[5], zs[5]]))   # reset: a new chunk, new history


def test_dp_and_demo_dp_run_through_eval_imitate_on_a_held_out_scene(policy_runs, tmp_path):
    from cli.app import app

    d, out, _, _ = policy_runs
    args = ["eval", "imitate", "--world-model", str(d / "s0"), "--pairs", str(d / "pairs.zarr"),
            "--dp", str(out / "dp"), "--demo-dp", str(out / "demo_dp"), "-o", str(tmp_path / "ev"),
            "-t", "push_button", "-n", "1", "-m", "dp", "-m", "demo-dp", "--set", "imitate.max_steps=40", "--json"]
    runner = CliRunner()
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    recs = [json.loads(x) for x in (tmp_path / "ev" / "rollouts.jsonl").read_text().splitlines()]
    assert sorted(r["method"] for r in recs) == ["demo-dp", "dp"]
    for r in recs:
        assert r["reason"] in ("success", "step_limit", "demo_end"), r["reason"]
        assert 1 <= r["steps"] <= 40 and len(r["log"]) == r["steps"]
        assert all(len(s["action"]) == 7 and len(s["state"]) == 7 for s in r["log"])
    dp = next(r for r in recs if r["method"] == "dp")
    demo = next(r for r in recs if r["method"] == "demo-dp")
    assert all(s["distance"] is None and s["i"] == 0 for s in dp["log"])     # no goal, no goal index
    assert dp["reason"] != "demo_end" and not dp["follows_goals"] and dp["tcp_error_median_mm"] is None
    assert all(isinstance(s["distance"], float) for s in demo["log"])         # the predictor's goal, tested
    summary = json.loads(res.stdout[res.stdout.index("{"):])
    assert set(summary["per_task"]["push_button"]) >= {"dp", "demo-dp"}
    assert runner.invoke(app, args).exit_code == 0                            # resume: no duplicates
    assert len((tmp_path / "ev" / "rollouts.jsonl").read_text().splitlines()) == 2
    # bad input, named
    res = runner.invoke(app, [*args[:6], "-m", "dp", "-o", str(tmp_path / "x")])
    assert res.exit_code != 0 and "needs --dp" in res.output
    res = runner.invoke(app, [*args[:6], "--dp", str(out / "demo_dp"), "-m", "dp", "-o", str(tmp_path / "y")])
    assert res.exit_code != 0 and "is a demo-dp run" in res.output
    res = runner.invoke(app, [*args[:6], "--dp", str(d / "s0"), "-m", "dp", "-o", str(tmp_path / "z")])
    assert res.exit_code != 0 and "no policy model" in res.output


def test_bad_input_is_refused_with_the_problem_named(policy_runs, tmp_path):
    from demojepa.encoder import VisionTransformer
    from demojepa.evaluate.imitation import eval_imitation
    from demojepa.imitate import ImitationError
    from demojepa.runs import save_encoder

    d, out, _, _ = policy_runs
    pairs = str(d / "pairs.zarr")
    # frames of another size than the encoder's
    cfg32 = load_config("tiny", {**SMALL, "encoder.img_size": 32})
    save_encoder(tmp_path / "enc32", VisionTransformer(cfg32.encoder), cfg32, {"store": "x"})
    with pytest.raises(ValueError, match="frames are 64x64 px but the encoder expects 32x32"):
        train_policy(pairs, _cfg(), tmp_path / "a", encoder_spec=tmp_path / "enc32")
    # a policy that needs actions, on pairs without them
    none = PairLatents(torch.zeros(4, 16, 48), torch.zeros(4, 16, 48), [], ["push_button"], [0], [])
    with pytest.raises(DataError, match="no actions"):
        policy_windows(none, _cfg(), 2)
    with pytest.raises(DataError, match="no training pairs"):
        train_policy(pairs, _cfg(**{"split.stage2_tasks": ["lift"]}), tmp_path / "b", encoder_spec=d / "s0")
    with pytest.raises(ValueError, match="demo-dp"):
        train_policy(pairs, _cfg(**{"policy.goal": True}), tmp_path / "c", encoder_spec=d / "s0")
    with pytest.raises(CheckpointError, match="no dreamer model"):
        train_policy(pairs, _cfg(), tmp_path / "d", stage1=d / "s0")
    with pytest.raises(ValueError, match="split differs from the stage-1 run"):
        train_policy(pairs, _cfg(**{"split.stage2_tasks": ["push_button"]}), tmp_path / "e", stage1=out / "s1")
    with pytest.raises(ValueError, match="exactly one"):
        train_policy(pairs, _cfg(), tmp_path / "f")
    # a policy that trained on the evaluation's scenes (another split) is refused before any rollout
    train_policy(pairs, _cfg(**{"data.val_fraction": 0.0, "policy.optim.total": 2, "policy.optim.warmup": 0}),
                 tmp_path / "all", encoder_spec=d / "s0")
    with pytest.raises(ImitationError, match="trained on .* of the evaluation's scenes"):
        eval_imitation(str(d / "s0"), pairs, tmp_path / "ev", _cfg(), methods=["dp"], policies={"dp": str(tmp_path / "all")},
                       tasks=["push_button"], episodes=1)
    # suites reported by another split than the policy's actions came from
    with pytest.raises(ImitationError, match="trained on split"):
        eval_imitation(str(d / "s0"), pairs, tmp_path / "ev", _cfg(**{"split.stage2_tasks": ["push_button"]}),
                       methods=["dp"], policies={"dp": str(out / "dp")}, tasks=["push_button"], episodes=1)
    assert not (tmp_path / "ev").exists()


def test_a_pixels_policy_learns_from_frames_and_acts_on_the_live_frame(policy_runs, tmp_path):
    from cli.app import app

    d, _, _, _ = policy_runs
    result = train_policy(str(d / "pairs.zarr"), _cfg(**{"policy.vision": "pixels", "policy.optim.total": 40}),
                          tmp_path / "px", encoder_spec=d / "s0")
    assert result.history[-1]["loss"] < result.history[0]["loss"]
    _, policy, _ = load_policy(tmp_path / "px")
    assert policy.cfg.vision == "pixels"
    with pytest.raises(ValueError, match="sees 64x64 RGB frames"):
        policy.condition(torch.zeros(1, 2, 32, 32, 3, dtype=torch.uint8), torch.zeros(1, 7))
    with pytest.raises(ValueError, match="needs the frame"):
        PolicyActor(policy).act(torch.zeros(16, 48), torch.zeros(7), None)
    res = CliRunner().invoke(app, ["eval", "imitate", "--world-model", str(d / "s0"), "--pairs", str(d / "pairs.zarr"),
                                   "--dp", str(tmp_path / "px"), "-m", "dp", "-o", str(tmp_path / "ev"), "-t",
                                   "push_button", "-n", "1", "--set", "imitate.max_steps=12", "--json"])
    assert res.exit_code == 0, res.output
    rec = json.loads((tmp_path / "ev" / "rollouts.jsonl").read_text().splitlines()[0])
    assert rec["reason"] in ("success", "step_limit") and 1 <= rec["steps"] <= 12


def test_eval_policy_compares_sampled_and_recorded_actions_open_loop(policy_runs, tmp_path):
    from cli.app import app

    d, out, _, _ = policy_runs
    res = CliRunner().invoke(app, ["eval", "policy", "--checkpoint", str(out / "dp"), "--pairs", str(d / "pairs.zarr"),
                                   "--samples", "32", "--json"])
    assert res.exit_code == 0, res.output
    r = json.loads(res.stdout[res.stdout.index("{"):])
    assert r["method"] == "dp" and r["held_out"]["windows"] > 0 and r["train"]["windows"] == 32
    assert r["train"]["zero_chunk_mm"] > 0 and -1 <= r["train"]["cosine"] <= 1
    # an untrained policy of the same run (fresh weights, the same normalisation) is farther off
    import shutil

    from demojepa.evaluate.policy import eval_policy
    from demojepa.runs import save_policy

    shutil.copytree(out / "dp", tmp_path / "untrained", ignore=shutil.ignore_patterns("checkpoints", "tb"))
    _, policy, meta = load_policy(out / "dp")
    fresh = DiffusionPolicy(policy.cfg, policy.enc)
    for name in ("action_low", "action_high", "state_mean", "state_std"):
        getattr(fresh, name).copy_(getattr(policy, name))
    save_policy(tmp_path / "untrained", fresh, {k: v for k, v in meta.items() if k not in ("kind", "format")})
    u = eval_policy(str(tmp_path / "untrained"), str(d / "pairs.zarr"), samples=32)
    assert r["train"]["first_mm"] < u["train"]["first_mm"] and r["train"]["chunk_mm"] < u["train"]["chunk_mm"]
    res = CliRunner().invoke(app, ["eval", "policy", "--checkpoint", str(d / "s0"), "--pairs", str(d / "pairs.zarr")])
    assert res.exit_code != 0 and "no policy model" in res.output
