"""What makes the closed loop steer: the state probe and the proprioceptive CEM term, holding the last
goal, stage 0's data (play + stage-II demos), the evaluation's intervals."""

import numpy as np
import pytest
import torch

from demojepa.config import EncoderConfig, ImitateConfig, PlanConfig, WorldModelConfig
from demojepa.data import split_episodes
from demojepa.evaluate.report import wilson
from demojepa.imitate import NaiveGoals, imitate
from demojepa.cem import CEMPlanner
from demojepa.world_model import WorldModel, integrate_states
from pipelines.store import EpisodeStore

N_TOK, DIM = 4, 6


class BlindWorldModel:
    """Latents that never change (the energy's latent term is flat) and a state probe that reads
    `target` off any goal: only the proprioceptive term can tell actions apart."""

    def __init__(self, target):
        self.state_probe = object()
        self.target = torch.as_tensor(target, dtype=torch.float32)
        self.probe_std = torch.tensor([0.1, 0.1, 0.1, 0.5])

    def rollout(self, z_t, s_t, actions):
        return z_t.expand(actions.shape[0], actions.shape[1], *z_t.shape[-2:])

    def probe_state(self, z):
        return self.target

    state_distance = WorldModel.state_distance


def test_the_state_term_steers_cem_to_the_goal_latents_probed_tool_position():
    s_t = torch.tensor([0.1, 0.0, 1.0, np.pi, 0.0, 0.0, 0.0])
    target = [0.13, -0.02, 0.99, 0.0]                      # 3 cm, -2 cm, -1 cm away; gripper as it is
    cfg = PlanConfig(horizon=1, samples=200, elites=20, iterations=8, state_weight=1.0,
                     init_std=(0.02, 0.02, 0.02, 0.0, 0.0, 0.0, 0.0))
    z = torch.zeros(N_TOK, DIM)
    res = CEMPlanner(cfg, BlindWorldModel(target)).plan(z, s_t, z, torch.Generator().manual_seed(0))
    reached = integrate_states(s_t[None], res.actions[None])[0, -1]
    assert torch.allclose(reached[:3], torch.tensor(target[:3]), atol=3e-3), reached
    # without the term the energy is flat and CEM goes nowhere in particular
    flat = CEMPlanner(cfg.model_copy(update={"state_weight": 0.0}), BlindWorldModel(target))
    moved = flat.plan(z, s_t, z, torch.Generator().manual_seed(0)).actions[0, :3]
    assert (moved - (torch.tensor(target[:3]) - s_t[:3])).norm() > 0.01


def test_the_state_term_needs_a_world_model_with_a_probe():
    class NoProbe:
        state_probe = None

    with pytest.raises(ValueError, match="state probe"):
        CEMPlanner(PlanConfig(state_weight=1.0), NoProbe())
    with pytest.raises(ValueError, match="state_weight"):
        PlanConfig(state_weight=-1.0)


def test_the_state_probe_learns_the_tool_state_and_leaves_the_predictor_alone():
    torch.manual_seed(0)
    enc = EncoderConfig(img_size=32, patch_size=16, embed_dim=24, depth=1, heads=2)
    wm = WorldModel(WorldModelConfig(dim=24, depth=1, heads=2, state_probe=True), enc)
    B, T, N = 64, 3, enc.grid ** 2
    mix = torch.randn(N * 24, 7) * 0.2
    h = torch.nn.functional.layer_norm(torch.randn(B, T, N, 24), (24,))
    s = h.flatten(2) @ mix                                  # the state is a function of the frame
    a = torch.randn(B, T, 7) * 0.01
    wm.set_normalisation(s.flatten(0, 1), a.flatten(0, 1))
    opt = torch.optim.Adam(wm.state_probe.parameters(), lr=3e-3)
    first = None
    for _ in range(300):
        loss = wm.probe_loss(h, s)
        first = first if first is not None else float(loss.detach())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss.detach()) < 0.1 * first, (float(loss.detach()), first)
    err = (wm.probe_state(h)[..., :3] - s[..., :3]).abs().mean()
    assert err < 0.1 * s[..., :3].std()
    # the probe's loss sends no gradient into the predictor
    wm.zero_grad()
    wm.probe_loss(h, s).backward()
    assert all(p.grad is None or not p.grad.any() for n, p in wm.named_parameters() if not n.startswith("state_probe"))


class PointArm:
    def __init__(self):
        self.x = 0.0

    def observe(self):
        return np.array(self.x), np.array([self.x, 0, 0, 0, 0, 0, 0], dtype=np.float32)

    def execute(self, action):
        self.x += float(action[0])

    def success(self):
        return self.x > 0.2          # beyond the demo's last frame (0.14)


class PointWorldModel:
    def rollout(self, z_t, s_t, actions):
        return z_t + actions[:, :, :1].cumsum(dim=1)[..., None] * torch.ones(1, 1, N_TOK, DIM)


def _loop(cfg: ImitateConfig, length=8):
    z_s = torch.arange(length, dtype=torch.float32)[:, None, None].expand(length, N_TOK, DIM) * 0.02
    plan = PlanConfig(horizon=1, samples=64, elites=8, iterations=4, init_std=(0.02, 0, 0, 0, 0, 0, 0))
    encode = lambda x: torch.full((N_TOK, DIM), float(x))  # noqa: E731
    return imitate(PointArm(), encode, NaiveGoals(z_s, 1), CEMPlanner(plan, PointWorldModel()), length, 1, cfg)


def test_hold_last_keeps_planning_to_the_last_goal_until_the_step_limit():
    stop = _loop(ImitateConfig(epsilon=0.005, max_steps=20))
    assert stop.reason == "demo_end" and stop.steps == 7
    held = _loop(ImitateConfig(epsilon=0.005, max_steps=20, hold_last=True))
    assert held.reason == "step_limit" and held.steps == 20          # the last goal (0.14) never succeeds
    assert held.summary()["progress"] == 1.0
    assert all(s.i == 6 for s in held.log[7:])                        # i stays on the last goal
    assert abs(float(held.log[-1].action[0])) < 0.01                  # ... and the arm holds still there


def _store(path, kinds_tasks):
    st = EpisodeStore.create(str(path), {"robot": "panda", "fps": 5, "camera": {"width": 16, "height": 16},
                                         "config": {"robot": "panda"}})
    for i, (kind, task) in enumerate(kinds_tasks):
        st.append_episode({"state": np.zeros((3, 7), np.float32), "action": np.zeros((3, 7), np.float32)},
                          {"task": task, "variation": 0, "seed": i, "success": kind == "demo", "kind": kind})
    st.close()
    return EpisodeStore.open(str(path))


def test_stage0_trains_on_play_and_stage2_demos_and_play_never_changes_the_held_out_scenes(tmp_path):
    demos = [("demo", t) for t in ("reach", "push_button") for _ in range(6)]
    with _store(tmp_path / "a.zarr", demos) as s:
        before = split_episodes(s, 0.34, 0)
    mixed = demos + [("play", "reach"), ("play", "push_button"), ("play", "reach")]
    with _store(tmp_path / "b.zarr", mixed) as s:
        every = split_episodes(s, 0.34, 0)
        only_reach = split_episodes(s, 0.34, 0, ("reach",))
    play = [12, 13, 14]
    assert every.val == before.val and len(before.val) == 4          # 2 demos of each task held out
    assert set(play) <= set(every.train) and not set(play) & set(every.val)
    assert only_reach.val == before.val                               # the evaluation's scenes stay held out
    assert set(only_reach.train) == set(play) | {e for e in before.train if e < 6}   # push_button: no demos


def test_held_out_scenes_are_known_wherever_the_evaluation_runs(tmp_path, monkeypatch):
    from demojepa.data import DataError
    from demojepa.evaluate.world_model import is_training_store

    store = tmp_path / "runs" / "panda.zarr"
    store.mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    assert is_training_store(store, {"store": "runs/panda.zarr"})           # recorded relative, run from there
    assert not is_training_store(tmp_path / "other.zarr", {"store": str(store)})
    monkeypatch.chdir(store)                                                 # elsewhere: not "another store"
    with pytest.raises(DataError, match="relative to where it was trained"):
        is_training_store(store, {"store": "runs/panda.zarr"})


def test_another_store_never_counts_the_models_training_scenes_held_out(tmp_path):
    """On its own store a world model is evaluated on its validation split; on another store (here a
    copy with one more episode) on every episode whose scene it did not train on: the copy's training
    scenes stay out, its unseen ones are in."""
    from demojepa.evaluate.world_model import held_out_episodes

    eps = [("demo", "reach")] * 4
    with _store(tmp_path / "a.zarr", eps):
        pass
    with _store(tmp_path / "b.zarr", eps + [("demo", "reach")]):
        pass
    meta = {"store": str(tmp_path / "a.zarr"), "split": {"train": [0, 1], "val": [2, 3]}}
    assert held_out_episodes(tmp_path / "a.zarr", meta) == ([2, 3], "validation split")
    assert held_out_episodes(tmp_path / "b.zarr", meta) == ([2, 3, 4], "episodes of scenes it did not train on")
    gone = {**meta, "store": str(tmp_path / "moved.zarr")}
    assert held_out_episodes(tmp_path / "b.zarr", gone) == ([0, 1, 2, 3, 4], "all episodes")


def test_wilson_interval():
    lo, hi = wilson(5, 10)
    assert abs(lo - 0.2366) < 1e-3 and abs(hi - 0.7634) < 1e-3
    assert wilson(0, 10)[0] == 0.0 and abs(wilson(0, 10)[1] - 0.2775) < 1e-3
    assert wilson(10, 10)[1] == 1.0
    # 10 rollouts tell 0.3 from 0.6 only barely; 3 do not
    assert wilson(3, 10)[1] < wilson(6, 10)[1] and wilson(1, 3)[1] > 0.6


def test_the_disagreement_error_correlation_ranks_the_steps_of_every_rollout():
    """Pooled over rollouts, a spread that grows with the error correlates 1, one that shrinks with it -1;
    without an ensemble's spread (None) there is no figure."""
    from demojepa.evaluate.report import disagreement_error_correlation as corr

    def rollouts(spread):
        return [{"log": [{"disagreement": spread(e), "model_error": e} for e in errs]}
                for errs in ([0.1, 0.4], [0.2, 0.3, 0.9])]
    assert corr(rollouts(lambda e: e ** 2)) == pytest.approx(1.0)
    assert corr(rollouts(lambda e: 1 - e)) == pytest.approx(-1.0)
    assert corr(rollouts(lambda e: None)) is None and corr([{}]) is None
    # tied spreads share their mean rank (1.5, 1.5, 3 against 1, 2, 3), and a spread that never varies says nothing
    tied = [{"log": [{"disagreement": d, "model_error": e} for d, e in ((1, 1), (1, 2), (2, 3))]}]
    assert corr(tied) == pytest.approx(3 ** 0.5 / 2)
    assert corr(rollouts(lambda e: 0.5)) is None


def test_a_failure_that_waited_on_one_goal_short_of_the_last_is_stalled():
    """`stalled`: 20+ final steps on one goal before the demo's last (source_length - 1 - delta); a failure
    that walked to the last goal, one that moved on late, a success or a goal-less method is not."""
    from demojepa.config import SplitConfig
    from demojepa.evaluate.report import markdown_table, stalled, summarise

    def rollout(goals, success=False, method="oracle"):
        return {"method": method, "task": "reach", "pair": 0, "success": success, "reason": "step_limit",
                "source_length": 12, "delta": 2, "final_index": goals[-1], "log": [{"i": i} for i in goals]}
    assert stalled(rollout([0] * 5 + [3] * 20))
    assert not stalled(rollout([0] * 5 + [3] * 19))                 # moved on 19 steps ago
    assert not stalled(rollout([0] * 5 + [9] * 30))                 # waiting on the last goal: not short of it
    assert not stalled(rollout([3] * 30, success=True)) and not stalled(rollout([3] * 30, method="random"))
    assert not stalled({**rollout([3] * 30), "log": []})
    rs = [rollout([0] * 5 + [3] * 20), rollout([9] * 30), rollout([3] * 30, success=True)]
    summary = summarise(rs, ["oracle"], SplitConfig(stage1_tasks=("reach",), stage2_tasks=("reach",)))
    assert (summary["per_method"]["oracle"]["failures"], summary["per_method"]["oracle"]["stalled_failures"]) == (2, 1)
    assert "| failures stalled on a goal short of the last (20+ steps) | 1 of 2 |" in markdown_table(summary, ["oracle"])


def test_epsilon_on_the_wrong_scale_is_refused_and_a_calibrated_one_is_per_demo():
    from demojepa.imitate import ImitationError, check_epsilon, demo_epsilon, demo_motion

    z_s = torch.arange(8, dtype=torch.float32)[:, None, None].expand(8, N_TOK, DIM) * 0.02
    motion = demo_motion(z_s, "l1")
    assert abs(motion - 0.02) < 1e-6
    check_epsilon(0.03, motion, "l1")
    with pytest.raises(ImitationError, match="latent motion per frame"):
        check_epsilon(0.6, motion, "l1")                      # every goal "reached" standing still
    with pytest.raises(ImitationError, match="squared scale"):
        check_epsilon(1e-5, motion, "l2")
    # a calibrated epsilon (scale x motion) walks the demo exactly as the same fixed value does
    a = _loop(ImitateConfig(epsilon=0.005, max_steps=20))
    calibrated = ImitateConfig(epsilon=1.0, epsilon_scale=0.25, max_steps=20)   # 0.25 x 0.02 = 0.005
    assert demo_epsilon(z_s, calibrated, "l1") == pytest.approx((0.005, 0.02))
    b = imitate(PointArm(), lambda x: torch.full((N_TOK, DIM), float(x)), NaiveGoals(z_s, 1),
                CEMPlanner(PlanConfig(horizon=1, samples=64, elites=8, iterations=4,
                                      init_std=(0.02, 0, 0, 0, 0, 0, 0)), PointWorldModel()),
                8, 1, calibrated, epsilon=demo_epsilon(z_s, calibrated, "l1")[0])
    assert [s.advanced for s in a.log] == [s.advanced for s in b.log]


def test_tracking_measures_the_arm_against_the_recording_at_the_goal_planned_toward():
    """Per step the tool position is compared with the paired recording's at the frame of the goal
    in effect *during* the step (source index i before it, + Delta, through the frame map); the
    final error is against the recording's last frame."""
    from demojepa.evaluate.tracking import tracking
    from demojepa.imitate import StepLog, matched_target_frame

    T, delta = 8, 2
    target = np.zeros((T, 7))
    target[:, 0] = 0.01 * np.arange(T)                           # the recording moves 1 cm per frame in x
    frame_map = np.arange(T)                                     # same pace as the source
    assert matched_target_frame(frame_map, 3) == 3 and matched_target_frame(frame_map, 99) == T - 1
    # the arm is exactly where the recording is at each planned-toward goal frame, goals advancing every step
    log = [StepLog(k, k + 1, 0.0, [], [0.0] * 7, True, target[min(k + delta, T - 1)].tolist()) for k in range(5)]
    out = tracking(log, target, frame_map, delta)
    assert out["tcp_error_median_mm"] == pytest.approx(0.0, abs=1e-9)
    assert out["tcp_error_final_mm"] == pytest.approx(10.0 * (T - 1 - (4 + delta)))   # 1 frame short of the end
    # stuck at i = 0: every step is measured against goal frame Delta, here 5 mm off in y
    stuck = [StepLog(k, 0, 0.1, [], [0.0] * 7, False, (target[delta] + [0, 0.005, 0, 0, 0, 0, 0]).tolist())
             for k in range(3)]
    assert tracking(stuck, target, frame_map, delta)["tcp_error_median_mm"] == pytest.approx(5.0)
    assert tracking([], target, frame_map, delta) == {"tcp_error_median_mm": None, "tcp_error_final_mm": None}
    # the final offset (10 mm short in -x) split along a camera ray at 45 deg in x-z and across it
    ray = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    split = tracking(log, target, frame_map, delta, ray=ray)
    assert split["tcp_final_along_ray_mm"] == pytest.approx(-10.0 / np.sqrt(2))
    assert split["tcp_final_across_ray_mm"] == pytest.approx(10.0 / np.sqrt(2))


def test_closest_approach_tells_a_grasp_that_arrived_closed_from_one_that_never_arrived():
    """Per object: the tool's smallest distance to its starting position, the step, and the gripper
    there; an arm that passes 5 mm over the cube with the gripper already shut reads as such."""
    from demojepa.evaluate.tracking import closest_approach
    from demojepa.imitate import StepLog

    cube = np.array([0.1, 0.0, 0.02, 1, 0, 0, 0])
    path = [[0.1, 0.0, 0.2], [0.1, 0.0, 0.025], [0.1, 0.0, 0.1]]          # down to 5 mm above it, up again
    grip = [0.0, 1.0, 1.0]
    log = [StepLog(k, 0, 0.1, [], [0.0] * 7, False, p + [0, 0, 0, g]) for k, (p, g) in enumerate(zip(path, grip))]
    out = closest_approach(log, {"cube": cube, "far": cube + [0.3, 0, 0, 0, 0, 0, 0]})["closest_approach"]
    assert out["cube"] == {"mm": pytest.approx(5.0), "step": 1, "gripper": 1.0}
    assert out["far"]["mm"] == pytest.approx(1e3 * np.hypot(0.3, 0.005)) and out["far"]["step"] == 1
    assert closest_approach([], {"cube": cube}) == {} and closest_approach(log, {}) == {}


def test_first_shut_times_the_gripper_against_the_recording():
    """The first step whose gripper is shut, the recording frame of the goal planned toward then, and
    the recording's own first shut frame: a gripper that closes while the goal still shows it open
    is `early`; one that never shuts, or a recording that never does, gives nothing."""
    from demojepa.evaluate.tracking import first_shut
    from demojepa.imitate import StepLog

    rec = np.zeros((10, 7))
    rec[6:, 6] = 0.5                                         # the recording grasps at frame 6
    frame_map, delta = np.arange(10), 2
    def log(grips, idx):                                     # idx: the goal index i after each step
        return [StepLog(k, i, 0.1, [], [0.0] * 7, False, [0.0] * 6 + [g]) for k, (g, i) in enumerate(zip(grips, idx))]
    early = first_shut(log([0.0, 0.0, 1.0, 1.0], [1, 2, 3, 4]), rec, frame_map, delta)["first_shut"]
    assert early == {"step": 2, "goal_frame": 4, "recording_frame": 6, "early": True}    # planned toward i 2 + 2
    late = first_shut(log([0.0, 0.0, 0.0, 0.3], [2, 3, 4, 5]), rec, frame_map, delta)["first_shut"]
    assert late["step"] == 3 and late["goal_frame"] == 6 and not late["early"]
    assert first_shut(log([0.0, 0.2], [1, 2]), rec, frame_map, delta) == {}
    assert first_shut(log([1.0], [1]), np.zeros((10, 7)), frame_map, delta) == {}


def test_an_evaluation_written_before_a_plan_field_existed_still_resumes():
    """run.json of an older version lacks fields added since (at their defaults): not a change of
    settings; a real change still is."""
    from demojepa.config import load_config
    from demojepa.config import with_new_defaults as _with_defaults

    cfg = load_config("tiny")
    now = {"world_model": "w", "plan": cfg.plan.model_dump(mode="json"), "imitate": cfg.imitate.model_dump(mode="json")}
    old = {**now, "plan": {k: v for k, v in now["plan"].items() if k not in ("gripper", "gripper_toggle")}}
    assert _with_defaults(old) == _with_defaults(now)
    changed = {**now, "plan": {**now["plan"], "samples": 32}}
    assert _with_defaults(changed)["plan"] != _with_defaults(now)["plan"]


def test_merge_puts_evaluations_of_the_same_scenes_in_one_table_and_refuses_other_scenes(tmp_path):
    import json

    from demojepa.evaluate.imitation import merge_evaluations
    from demojepa.imitate import ImitationError

    def evaluation(name, method, successes, pairs=(0, 1, 2), task="reach", suite="grounding"):
        d = tmp_path / name
        d.mkdir()
        rows = [{"method": method, "pair": p, "task": task, "suite": suite, "success": s, "reason": "success" if s
                 else "step_limit", "steps": 10, "seconds": 1.0, "tcp_error_median_mm": 20.0,
                 "tcp_error_final_mm": 10.0, "final_index": 5, "source_length": 8, "delta": 2}
                for p, s in zip(pairs, successes)]
        (d / "rollouts.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows) + '{"torn')
        return str(d)

    a = evaluation("a", "oracle", [1, 1, 0])
    b = evaluation("b", "dp", [0, 1, 0])
    summary = merge_evaluations([a, b], tmp_path / "m")
    row = summary["per_task"]["reach"]
    assert (row["oracle"]["successes"], row["dp"]["successes"]) == (2, 1) and row["suite"] == "grounding"
    table = (tmp_path / "m" / "results.md").read_text()
    assert "| oracle | dp |" in table and "0.67 (2/3)" in table and (tmp_path / "m" / "success.png").exists()
    # one method of a directory; then the refusals, each naming the problem
    assert merge_evaluations([f"{a}:oracle"], tmp_path / "m2")["per_task"]["reach"].keys() >= {"oracle"}
    with pytest.raises(ImitationError, match="no rollout of naive"):
        merge_evaluations([f"{a}:naive"], tmp_path / "x")
    with pytest.raises(ImitationError, match="in both"):
        merge_evaluations([a, evaluation("c", "oracle", [1, 1, 1])], tmp_path / "x")
    with pytest.raises(ImitationError, match="other scenes"):
        merge_evaluations([a, evaluation("d", "naive", [0, 0, 0], pairs=(0, 1, 7))], tmp_path / "x")
    with pytest.raises(ImitationError, match="reported as grounding and as bridging"):
        merge_evaluations([a, evaluation("e", "naive", [0, 0, 0], suite="bridging")], tmp_path / "x")
    with pytest.raises(ImitationError, match="no finished rollout"):
        (tmp_path / "empty").mkdir()
        merge_evaluations([a, str(tmp_path / "empty")], tmp_path / "x")


def test_a_torn_rollout_log_is_cut_before_the_next_record(tmp_path):
    """A run killed mid-write leaves a torn last line; the next run cuts it off before appending, so
    its first record is not glued to the torn one (and lost to every later resume)."""
    import json

    from demojepa.evaluate.imitation import _drop_torn_tail, _read_done

    log = tmp_path / "rollouts.jsonl"
    row = {"method": "oracle", "task": "reach", "success": True}
    log.write_text("".join(json.dumps({**row, "pair": p}) + "\n" for p in (0, 1)) + '{"method": "ora')
    _drop_torn_tail(log)
    with open(log, "a") as f:
        f.write(json.dumps({**row, "pair": 2}) + "\n")
    assert sorted(_read_done(log)) == ["oracle/0", "oracle/1", "oracle/2"]
    _drop_torn_tail(log)                                   # a whole log is left as it is
    assert len(log.read_text().splitlines()) == 3
