"""CEM planning (Algorithm 1), the imitation loop (Algorithm 3) and closed-loop evaluation."""

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from demojepa.config import ImitateConfig, PlanConfig
from demojepa.imitate import ImitationError, NaiveGoals, OracleGoals, imitate, step_limit
from demojepa.target_arm import TargetArm
from demojepa.cem import CEMPlanner, project
from demojepa.world_model import energy

N_TOK, DIM = 4, 6


class LinearWorldModel:
    """A fake world model whose latents move linearly with the summed actions: z_{t+h} = z_t +
    (a_1 + .. + a_h) W. With the l2 distance the energy is a known quadratic in the actions."""

    def __init__(self, seed=0):
        g = torch.Generator().manual_seed(seed)
        self.W = torch.randn(7, N_TOK * DIM, generator=g) * 10.0

    def effect(self, a):  # (..., 7) -> (..., N, D)
        return (a @ self.W).view(*a.shape[:-1], N_TOK, DIM)

    def rollout(self, z_t, s_t, actions):
        return z_t + self.effect(actions.cumsum(dim=1))


def test_cem_finds_the_minimum_of_a_quadratic_energy():
    wm = LinearWorldModel()
    z_t = torch.zeros(N_TOK, DIM)
    a_star = torch.tensor([0.012, -0.02, 0.015, 0.0, 0.0, 0.0, 0.3])
    goal = z_t + wm.effect(a_star)
    cfg = PlanConfig(horizon=1, samples=200, elites=20, iterations=8, distance="l2",
                     init_std=(0.02, 0.02, 0.02, 0.0, 0.0, 0.0, 0.3))
    res = CEMPlanner(cfg, wm).plan(z_t, torch.zeros(7), goal, torch.Generator().manual_seed(0))
    assert res.actions.shape == (1, 7)
    assert torch.allclose(res.actions[0], a_star, atol=2e-3), res.actions
    assert res.energies[-1] < 0.01 * res.energies[0]          # the energy falls over the iterations
    assert res.energy < float(energy(z_t + wm.effect(torch.zeros(7)), goal, "l2"))
    # horizon 2: only the sum of the two steps matters to the final frame
    res2 = CEMPlanner(cfg.model_copy(update={"horizon": 2}), wm).plan(z_t, torch.zeros(7), goal,
                                                                       torch.Generator().manual_seed(0))
    assert torch.allclose(res2.actions.sum(0)[:3], a_star[:3], atol=3e-3)


def test_view_weights_choose_which_view_the_energy_and_the_plan_follow():
    """Two views side by side in the channels (3 + 3 of DIM): a goal whose first view shows one
    action and second view another; CEM follows the view that `plan.view_weights` weighs."""
    wm = LinearWorldModel(seed=1)
    z_t = torch.zeros(N_TOK, DIM)
    a_one = torch.tensor([0.015, -0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    a_two = torch.tensor([-0.01, 0.02, 0.01, 0.0, 0.0, 0.0, 0.0])
    goal = torch.cat([wm.effect(a_one)[:, :3], wm.effect(a_two)[:, 3:]], dim=1)
    d = torch.randn(5, N_TOK, DIM, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(energy(d, goal, "l1", (2.0, 2.0)), energy(d, goal, "l1"))     # equal: the plain mean
    assert torch.allclose(energy(d, goal, "l1", (1.0, 3.0)), energy(d, goal, "l1", (2.0, 6.0)))  # scale-free
    first, second = ((d - goal)[..., :3].abs().mean(dim=(-2, -1)), (d - goal)[..., 3:].abs().mean(dim=(-2, -1)))
    assert torch.allclose(energy(d, goal, "l1", (1.0, 3.0)), (0.5 * first + 1.5 * second) / 2)   # weights, mean 1
    assert torch.allclose(energy(d, goal, "l1", (1.0, 0.0)), (d - goal)[..., :3].abs().mean(dim=(-2, -1)))  # one view alone
    with pytest.raises(ValueError, match="not 4 views"):
        energy(d, goal, "l1", (1.0, 1.0, 1.0, 2.0))
    with pytest.raises(ValueError, match="view_weights"):
        PlanConfig(view_weights=(1.0, -1.0))
    base = dict(horizon=1, samples=200, elites=20, iterations=8, init_std=(0.02, 0.02, 0.02, 0.0, 0.0, 0.0, 0.0))
    for weights, target in (((1.0, 0.0), a_one), ((0.0, 1.0), a_two)):
        res = CEMPlanner(PlanConfig(**base, view_weights=weights), wm).plan(z_t, torch.zeros(7), goal,
                                                                           torch.Generator().manual_seed(0))
        assert torch.allclose(res.actions[0, :3], target[:3], atol=3e-3), (weights, res.actions)


def test_two_branch_gripper_picks_keep_or_toggle_by_energy_and_plans_the_motion():
    """`gripper: branches`: with a goal reached by moving *and* closing, the toggling branch (close:
    the gripper is open) wins and its motion is planned; with a goal reached by moving only, keep
    wins (dgripper 0). Closed gripper: the toggle opens."""
    wm = LinearWorldModel(2)
    z_t = torch.zeros(N_TOK, DIM)
    cfg = PlanConfig(horizon=2, samples=200, elites=20, iterations=6, distance="l2", gripper="branches",
                     gripper_toggle=0.5)
    move = torch.tensor([0.02, -0.01, 0.01, 0.0, 0.0, 0.0, 0.0])
    for state_g, want in ((0.0, 0.5), (0.0, 0.0), (1.0, -0.5)):
        a_star = move + torch.tensor([0.0] * 6 + [want])
        goal = z_t + wm.effect(a_star)
        s_t = torch.tensor([0.0] * 6 + [state_g])
        res = CEMPlanner(cfg, wm).plan(z_t, s_t, goal, torch.Generator().manual_seed(0))
        assert float(res.actions[0, 6]) == pytest.approx(want) and float(res.actions[1, 6]) == 0.0
        assert torch.allclose(res.actions.sum(0)[:3], move[:3], atol=3e-3), res.actions
    with pytest.raises(ValueError, match="gripper_toggle"):
        PlanConfig(gripper="branches", gripper_toggle=2.0)


def test_absolute_gripper_searches_a_closing_target_and_returns_deltas():
    """`gripper: absolute`: the gripper is searched as a target in [0, 1] from the measured fraction;
    the plan (deltas, as in the other modes) closes, opens or keeps to reach the goal, and its
    deltas never take the fraction outside [0, 1]."""
    wm = LinearWorldModel(2)
    z_t = torch.zeros(N_TOK, DIM)
    cfg = PlanConfig(horizon=2, samples=200, elites=20, iterations=8, distance="l2", gripper="absolute")
    move = torch.tensor([0.02, -0.01, 0.01, 0.0, 0.0, 0.0, 0.0])
    for state_g, target in ((0.0, 1.0), (1.0, 0.0), (0.4, 0.4), (0.0, 0.6)):
        goal = z_t + wm.effect(move + torch.tensor([0.0] * 6 + [target - state_g]))
        s_t = torch.tensor([0.0] * 6 + [state_g])
        res = CEMPlanner(cfg, wm).plan(z_t, s_t, goal, torch.Generator().manual_seed(0))
        fractions = state_g + res.actions[:, 6].cumsum(0)
        assert float(fractions[-1]) == pytest.approx(target, abs=0.03), res.actions
        assert ((fractions >= -1e-6) & (fractions <= 1 + 1e-6)).all()
        assert torch.allclose(res.actions.sum(0)[:3], move[:3], atol=3e-3), res.actions
    with pytest.raises(ValueError, match="gripper_std"):
        PlanConfig(gripper="absolute", gripper_std=0.0)


def test_cem_respects_its_bounds_and_is_deterministic():
    wm = LinearWorldModel(1)
    z_t = torch.zeros(N_TOK, DIM)
    far = torch.tensor([0.3, 0.0, 0.0, 0.5, -0.5, 0.2, 3.0])  # outside every bound
    cfg = PlanConfig(horizon=2, samples=64, elites=8, iterations=4, freeze_rotation=True)
    goal = wm.effect(far)
    a = CEMPlanner(cfg, wm).plan(z_t, torch.zeros(7), goal, torch.Generator().manual_seed(3)).actions
    b = CEMPlanner(cfg, wm).plan(z_t, torch.zeros(7), goal, torch.Generator().manual_seed(3)).actions
    assert torch.equal(a, b)
    assert (a[:, :3].norm(dim=-1) <= cfg.max_translation + 1e-6).all()
    assert (a[:, 3:6] == 0).all() and (a[:, 6].abs() <= 1.0).all()
    p = project(torch.tensor([[0.0, 0.0, 0.0, 0.9, -0.9, 0.1, -5.0]]), cfg.model_copy(update={"freeze_rotation": False}))
    assert torch.allclose(p, torch.tensor([[0.0, 0.0, 0.0, 0.2, -0.2, 0.1, -1.0]]))
    with pytest.raises(ValueError, match="elites"):
        PlanConfig(samples=4, elites=8)


class PointArm:
    """A fake arm on a line: the latents of position x are x in every entry; an action moves x by
    a fraction `gain` of its first component (so goals are reached late, or never)."""

    def __init__(self, gain=1.0):
        self.x, self.gain = 0.0, gain

    def observe(self):
        return np.array(self.x), np.array([self.x, 0, 0, 0, 0, 0, 0], dtype=np.float32)

    def execute(self, action):
        self.x += self.gain * float(action[0])

    def success(self):
        return False


class PointWorldModel:
    def rollout(self, z_t, s_t, actions):
        return z_t + actions[:, :, :1].cumsum(dim=1)[..., None] * torch.ones(1, 1, N_TOK, DIM)


def _loop(gain, cfg: ImitateConfig, length=8):
    z_s = torch.arange(length, dtype=torch.float32)[:, None, None].expand(length, N_TOK, DIM) * 0.02
    plan = PlanConfig(horizon=1, samples=64, elites=8, iterations=4, init_std=(0.02, 0, 0, 0, 0, 0, 0),
                      freeze_rotation=True)
    encode = lambda x: torch.full((N_TOK, DIM), float(x))  # noqa: E731
    return imitate(PointArm(gain), encode, NaiveGoals(z_s, 1), CEMPlanner(plan, PointWorldModel()), length, 1, cfg)


class ShiftWorldModel(torch.nn.Module):
    """Every latent moves by `gx` dx + `gy` dy of the summed actions (an ensemble member, `MeanWorldModel`)."""

    def __init__(self, gx, gy):
        super().__init__()
        self.gx, self.gy, self.state_probe = gx, gy, None

    def rollout(self, z_t, s_t, actions):
        a = actions.cumsum(dim=1)
        return z_t + (self.gx * a[..., :1] + self.gy * a[..., 1:2])[..., None] * torch.ones(N_TOK, DIM)


def test_the_disagreement_penalty_plans_where_the_ensemble_agrees():
    """Two members agree on dx and disagree on dy (one ignores it, one moves 4x with it): their mean promises
    the goal 0.08 away only with dy, past the 0.05 m bound for dx alone. Planned on the mean, CEM takes dy;
    with `plan.disagreement` it keeps to dx, where both members agree, and comes as near as the bound lets."""
    from demojepa.world_model import MeanWorldModel, disagreement

    ens = MeanWorldModel([ShiftWorldModel(1.0, 0.0), ShiftWorldModel(1.0, 4.0)])
    z_t, goal = torch.zeros(N_TOK, DIM), torch.full((N_TOK, DIM), 0.08)
    cfg = PlanConfig(horizon=1, samples=200, elites=20, iterations=8, init_std=(0.02, 0.02, 0, 0, 0, 0, 0))
    plans = {lam: CEMPlanner(cfg.model_copy(update={"disagreement": lam}), ens).plan(
        z_t, torch.zeros(7), goal, torch.Generator().manual_seed(0)).actions[0] for lam in (0.0, 2.0)}
    assert plans[0.0][1] > 0.015                      # on the mean: dy, which only one member believes in
    assert abs(float(plans[2.0][1])) < 0.005 and plans[2.0][0] > 0.045   # penalised: dx to the bound
    members = ens.member_rollouts(z_t, None, torch.tensor([[[0.0, 0.01, 0, 0, 0, 0, 0]]]))[:, :, -1]
    assert torch.allclose(disagreement(members), torch.tensor([0.02]))   # each 2 x 0.01 from the mean
    assert float(disagreement(members[:1])) == 0.0
    with pytest.raises(ValueError, match="ensemble"):
        CEMPlanner(cfg.model_copy(update={"disagreement": 1.0}), ShiftWorldModel(1.0, 0.0))


def test_goal_advances_exactly_when_the_distance_is_below_epsilon():
    r = _loop(1.0, ImitateConfig(epsilon=0.005))
    assert r.reason == "demo_end" and r.final_index == 7 and r.steps == 7   # one goal per step
    assert all(s.advanced == (s.distance < 0.005) for s in r.log)
    # an arm that moves a third of what is planned reaches each goal only after a few steps
    slow = _loop(1 / 3, ImitateConfig(epsilon=0.005, max_steps=40))
    assert all(s.advanced == (s.distance < 0.005) for s in slow.log)
    assert 0 < slow.final_index and slow.steps > 1.5 * slow.final_index and not all(s.advanced for s in slow.log)
    # a goal that is never reached is never advanced past (the paper's rule) ...
    stuck = _loop(0.0, ImitateConfig(epsilon=0.005, max_steps=10))
    assert stuck.final_index == 0 and stuck.reason == "step_limit" and stuck.steps == 10
    # ... unless `patience` is set: then every `patience` steps
    patient = _loop(0.0, ImitateConfig(epsilon=0.005, max_steps=10, patience=3))
    assert [s.advanced for s in patient.log][:6] == [False, False, True, False, False, True]


def test_lookahead_plans_past_the_next_goal_and_passes_every_goal_reached():
    """With `imitate.lookahead` 2 the plan aims at the goal 2 source frames past i (0.06 away at the start,
    against 0.02): the first action is twice as large (0.05 m is the bound), a step may pass several goals at
    once, and the demo is walked in about half the steps -- with a slow arm too."""
    for gain, steps in ((1.0, (7, 4)), (1 / 3, (28, 13))):
        near, far = (_loop(gain, ImitateConfig(epsilon=0.005, max_steps=40, lookahead=L)) for L in (0, 2))
        assert (near.steps, far.steps) == steps and near.reason == far.reason == "demo_end"
        assert far.log[0].action[0] > 1.8 * near.log[0].action[0]
        assert max(b.i - a.i for a, b in zip(far.log, far.log[1:])) >= 2
        assert far.final_index == 7
    r = _loop(1.0, ImitateConfig(epsilon=0.005, max_steps=40, lookahead=2))
    assert [s.i for s in r.log] == [2, 2, 5, 7] and r.shown == [3, 5, 5, 7, 7]   # the goal's source frame, capped
    stuck = _loop(0.0, ImitateConfig(epsilon=0.005, max_steps=10, lookahead=2))   # a goal never reached stays
    assert stuck.final_index == 0 and stuck.steps == 10
    with pytest.raises(ValueError, match="lookahead"):
        ImitateConfig(lookahead=-1)


def test_the_loop_measures_its_world_model_on_the_states_it_visits():
    """An exact world model predicts the frames the arm then shows (on-policy ratio 0); against an arm
    that moves a third of each action it promised the whole action (model error 2/3 of it, copying
    the current frame 1/3: ratio 2) and goal distances the arm did not realise."""
    exact = _loop(1.0, ImitateConfig(epsilon=0.005))
    assert all(s.model_error < 1e-6 < s.copy_error for s in exact.log)
    assert exact.summary()["onpolicy_copy_last_ratio"] < 1e-4
    slow = _loop(1 / 3, ImitateConfig(epsilon=0.005, max_steps=40)).summary()
    assert slow["onpolicy_copy_last_ratio"] == pytest.approx(2.0, rel=1e-3)
    assert slow["predicted_mean"] < slow["distance_mean"]
    # toward a goal it has not reached, the arm gains a third of the distance the model promised
    assert slow["progress_steps"] > 5
    assert slow["progress_realised"] == pytest.approx(slow["progress_promised"] / 3, rel=0.1)


def test_a_crashing_arm_is_a_failed_rollout_with_its_reason():
    class Diverging(PointArm):
        def execute(self, action):
            raise RuntimeError("the simulation diverged")

    z_s = torch.zeros(6, N_TOK, DIM)
    plan = PlanConfig(horizon=1, samples=8, elites=2, iterations=1)
    r = imitate(Diverging(), lambda x: torch.zeros(N_TOK, DIM), NaiveGoals(z_s, 1), CEMPlanner(plan, PointWorldModel()),
                6, 1, ImitateConfig())
    assert not r.success and r.reason == "error:RuntimeError:the simulation diverged" and r.steps == 0


def test_step_limit_and_oracle_frame_matching():
    with pytest.raises(ImitationError, match="unreachable"):
        step_limit(30, 2, ImitateConfig(max_steps=10))
    assert step_limit(30, 2, ImitateConfig(max_steps_factor=2.0)) == 60
    with pytest.raises(ImitationError, match="nothing to imitate"):
        step_limit(3, 2, ImitateConfig())
    frame_map = np.array([0, 0, 1, 2, 2, 3, 5, 6])   # target frame -> source frame (monotone)
    o = OracleGoals(torch.zeros(8, 1, 1), frame_map, 1)
    assert [o.target_index(m) for m in range(8)] == [0, 2, 3, 5, 6, 6, 7, 7]


def test_target_arm_executes_actions_in_the_real_scene():
    from pipelines.camera import CameraSpec

    arm = TargetArm("panda", "push_button", 0, 0, fps=5, camera=CameraSpec(width=64, height=64),
                    camera_jitter=0.0, cfg=ImitateConfig())
    rgb, s0 = arm.observe()
    assert rgb.shape == (64, 64, 3) and s0.shape == (7,) and s0[6] < 0.05
    for _ in range(4):
        arm.execute(np.array([0.02, 0.0, -0.01, 0, 0, 0, 0]))
    _, s1 = arm.observe()
    moved = s1[:3] - s0[:3]
    assert np.allclose(moved, [0.08, 0.0, -0.04], atol=0.015), moved          # servo lag: within 1.5 cm
    assert np.abs(s1[3:6] - s0[3:6]).max() < 0.05                             # orientation held
    for _ in range(3):
        arm.execute(np.array([0, 0, 0, 0, 0, 0, 0.5]))                        # latched close
    assert arm.observe()[1][6] > 0.5
    arm.execute(np.array([0, 0, 0, 0, 0, 0, 0.05]))                           # below threshold: still closed
    assert arm.gripper == 1.0


def test_the_commanded_executor_presses_into_a_contact_without_winding_up():
    """Pushed down into the table, the command leads the stopped hand by at most max_lead (the measured
    executor: by nothing), its orientation the measured one with `measured_lead`, and one step up lifts
    the hand at once."""
    from pipelines.camera import CameraSpec
    from pipelines.scene import TABLE_TOP_Z

    leads = {}
    for command in ("commanded", "measured", "measured_lead"):
        cfg = ImitateConfig(command=command, max_lead=0.03)
        arm = TargetArm("panda", "push_button", 0, 0, fps=5, camera=CameraSpec(width=64, height=64),
                        camera_jitter=0.0, cfg=cfg)
        z0 = arm.state()[2]
        for _ in range(30):
            arm.execute(np.array([0, 0, -0.03, 0, 0, 0, 0]))
        s = arm.state()
        assert TABLE_TOP_Z < s[2] < z0 - 0.1, s      # went down and was stopped by the table, not through it
        start, _ = arm._command_start(s)
        leads[command] = s[2] - start[2]
        assert np.linalg.norm(start[:3] - s[:3]) <= cfg.max_lead + 1e-9
        if command == "measured_lead":
            assert np.array_equal(start[3:], s[3:])
        arm.execute(np.array([0, 0, 0.03, 0, 0, 0, 0]))
        arm.execute(np.array([0, 0, 0.03, 0, 0, 0, 0]))
        assert arm.state()[2] > s[2] + 0.01, command      # no windup to unwind first
    assert min(leads["commanded"], leads["measured_lead"]) > 0.02 and leads["measured"] == 0.0, leads


def test_replay_is_the_executors_ceiling_and_the_commanded_one_keeps_the_servo_lag(paired_runs, tmp_path):
    """`-m replay` runs the paired recording's own actions through the closed loop's executor: with the
    commanded executor they press the held-out button and end where the recording ends; the measured
    executor loses the servos' lag every frame and ends farther off."""
    from demojepa.evaluate.imitation import eval_imitation

    d, cfg = paired_runs
    final = {}
    for command in ("commanded", "measured"):
        c = cfg.to_dict()
        c = type(cfg).from_dict({**c, "imitate": {**c["imitate"], "command": command, "max_steps_factor": 1.5}})
        summary = eval_imitation(str(d / "s0"), str(d / "pairs.zarr"), tmp_path / command, c, methods=["replay"],
                                 tasks=["push_button"], episodes=1, videos=0)
        rec = [json.loads(x) for x in (tmp_path / command / "rollouts.jsonl").read_text().splitlines()]
        assert len(rec) == 1 and rec[0]["method"] == "replay" and rec[0]["steps"] >= 1
        final[command] = rec[0]["tcp_error_final_mm"]
        if command == "commanded":
            assert rec[0]["success"], rec[0]["reason"]
            assert summary["per_task"]["push_button"]["replay"]["rate"] == 1.0
    assert final["commanded"] < 5 and final["commanded"] < final["measured"], final


@pytest.fixture(scope="module")
def stage1_run(paired_runs, tmp_path_factory):
    from demojepa.train.stage1 import train_stage1

    d, cfg = paired_runs
    out = tmp_path_factory.mktemp("s1") / "s1"
    train_stage1(str(d / "pairs.zarr"), cfg, out, d / "s0")
    return out


def test_closed_loop_evaluation_end_to_end(paired_runs, stage1_run, tmp_path):
    """Tiny models, one task, one held-out scene, the real simulator; resume adds no duplicates."""
    from cli.app import app

    d, _ = paired_runs
    args = ["eval", "imitate", "--world-model", str(d / "s0"), "--predictor", str(stage1_run),
            "--pairs", str(d / "pairs.zarr"), "-o", str(tmp_path / "ev"), "-t", "push_button", "-n", "1",
            "-m", "demojepa", "-m", "oracle", "-m", "random", "--set", "plan.samples=16", "--set", "plan.iterations=2",
            "--set", "imitate.epsilon=0.06", "--set", "imitate.max_steps=40", "--json"]
    runner = CliRunner()
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout[res.stdout.index("{"):])
    lines = (tmp_path / "ev" / "rollouts.jsonl").read_text().splitlines()
    assert len(lines) == 3 and summary["rollouts"] == 3
    recs = [json.loads(x) for x in lines]
    for r in recs:
        assert r["task"] == "push_button" and r["reason"] in ("success", "demo_end", "step_limit"), r["reason"]
        assert 1 <= r["steps"] <= 40 and len(r["log"]) == r["steps"]
        assert all(len(s["state"]) == 7 for s in r["log"])          # the arm's state after each step
        # tracking in mm (a tiny model's arm may wander far: up to 40 steps of 5 cm)
        assert 0 <= r["tcp_error_median_mm"] < 2100 and 0 <= r["tcp_error_final_mm"] < 2100
        near = r["closest_approach"]                                 # to each task object, from the log
        assert set(near) == {"button_base", "button"} and 0 <= near["button"]["mm"] < 2100
        assert 0 <= near["button"]["step"] < r["steps"]
        assert near["button"]["gripper"] == r["log"][near["button"]["step"]]["state"][6]
    planned = [r for r in recs if r["method"] != "random"]
    assert all(len(s["energies"]) == 2 for r in planned for s in r["log"])
    # the world model on the states the loop visited (`StepLog`); the random floor has none
    assert all(s["model_error"] >= 0 and s["copy_error"] >= 0 for r in planned for s in r["log"])
    assert all(r["onpolicy_copy_last_ratio"] > 0 for r in planned)
    assert [r["onpolicy_copy_last_ratio"] for r in recs if r["method"] == "random"] == [None]
    assert summary["per_method"]["oracle"]["onpolicy_copy_last_ratio"] > 0
    # pooled over the rollouts' steps toward an unchanged goal, as the logs give it
    held = [(a, b) for r in recs if r["method"] == "oracle" for a, b in zip(r["log"], r["log"][1:])
            if not a["advanced"]]
    promised = sum(a["distance"] - b["predicted"] for a, b in held)
    pooled = summary["per_method"]["oracle"]["progress_realised_over_promised"]
    if promised > 0:
        assert pooled == pytest.approx(sum(a["distance"] - b["distance"] for a, b in held) / promised)
    else:
        assert pooled is None
    assert "world model on the visited states" in (tmp_path / "ev" / "results.md").read_text()
    row = summary["per_task"]["push_button"]
    assert set(row) >= {"suite", "demojepa", "oracle", "random"} and row["suite"] == "grounding"
    assert row["oracle"]["tcp_error_final_mm"] == recs[[r["method"] for r in recs].index("oracle")]["tcp_error_final_mm"]
    nearest = min(recs[[r["method"] for r in recs].index("oracle")]["closest_approach"].values(), key=lambda c: c["mm"])
    assert row["oracle"]["closest_mm"] == nearest["mm"] and row["oracle"]["closest_n"] == 1
    assert row["oracle"]["shut_at_closest"] == int(nearest["gripper"] >= 0.25)
    assert row["oracle"]["shut_early"] == sum(r.get("first_shut", {}).get("early", False) for r in recs if r["method"] == "oracle")
    md = (tmp_path / "ev" / "results.md").read_text()
    assert "Tracking of the paired target recording" in md and "Closest approach of the tool" in md
    for f in ("results.md", "results.csv", "results.json", "success.png"):
        assert (tmp_path / "ev" / f).stat().st_size > 0
    assert len(summary["videos"]) == 3
    # resume: nothing to do, no duplicate lines; other settings are refused with the field named
    assert runner.invoke(app, args).exit_code == 0
    assert len((tmp_path / "ev" / "rollouts.jsonl").read_text().splitlines()) == 3
    # an invocation of one method reports the whole directory, not only its own rollouts
    m = args.index("-m")
    assert args[m:m + 6] == ["-m", "demojepa", "-m", "oracle", "-m", "random"]
    res = runner.invoke(app, args[:m] + ["-m", "oracle"] + args[m + 6:])
    again = json.loads(res.stdout[res.stdout.index("{"):])
    assert again["rollouts"] == 3 and set(again["per_task"]["push_button"]) >= {"demojepa", "oracle", "random"}
    assert summary["episodes_per_task"] == again["episodes_per_task"] == {"push_button": 1}   # scenes reported
    # a second evaluation into a directory another one is writing is refused, the log untouched
    from pipelines.locking import locked_directory

    with locked_directory(tmp_path / "ev", "evaluation directory"):
        res = runner.invoke(app, args)
    assert res.exit_code != 0 and "in use by another process" in res.output
    assert len((tmp_path / "ev" / "rollouts.jsonl").read_text().splitlines()) == 3
    res = runner.invoke(app, args + ["--set", "plan.samples=32"])
    assert res.exit_code != 0 and "plan" in res.output
    # bad input, named
    res = runner.invoke(app, [*args[:14], "-m", "demojepa-meanpool", "-o", str(tmp_path / "x")])
    assert res.exit_code != 0 and "--meanpool" in res.output
    res = runner.invoke(app, [*args[:10], "-t", "close_drawer", "-o", str(tmp_path / "y")])
    assert res.exit_code != 0 and "no pairs" in res.output
    res = runner.invoke(app, [*args[:-5], "--set", "imitate.max_steps=2", "-o", str(tmp_path / "z")])
    assert res.exit_code != 0 and "unreachable" in res.output
    res = runner.invoke(app, [*args, "--set", "plan.view_weights=[1,0.25]", "-o", str(tmp_path / "v")])
    assert res.exit_code != 0 and "encodes 1 view" in res.output and not (tmp_path / "v").exists()


def test_an_ensembles_evaluation_records_its_members_and_refuses_to_mix_with_another(paired_runs, tmp_path):
    """`--ensemble`: the rollouts plan on the members' mean prediction (an ensemble of a run with itself
    plans as the run alone, rollout for rollout), run.json names the members, and the same directory
    refuses an evaluation without them."""
    from demojepa.evaluate.imitation import eval_imitation

    d, cfg = paired_runs
    c = cfg.to_dict()
    c = type(cfg).from_dict({**c, "plan": {**c["plan"], "samples": 8, "elites": 2, "iterations": 1},
                             "imitate": {**c["imitate"], "max_steps": 31, "epsilon": 0.06}})
    logs = {}
    for name, ens in (("alone", None), ("pair", [str(d / "s0")])):
        summary = eval_imitation(str(d / "s0"), str(d / "pairs.zarr"), tmp_path / name, c, methods=["oracle"],
                                 tasks=["push_button"], episodes=1, videos=0, ensemble=ens)
        logs[name] = [json.loads(x)["log"] for x in (tmp_path / name / "rollouts.jsonl").read_text().splitlines()]
        assert summary["ensemble"] == (ens or [])
        spread = [s["disagreement"] for log in logs[name] for s in log]   # a run with itself: no spread
        assert spread and all((x is None) if ens is None else abs(x) < 1e-6 for x in spread)
    np.testing.assert_allclose(*[np.array([s["action"] for log in logs[k] for s in log]) for k in ("pair", "alone")],
                               atol=1e-5)
    assert json.loads((tmp_path / "pair" / "run.json").read_text())["ensemble"] == [str(d / "s0")]
    with pytest.raises(ImitationError, match="ensemble"):
        eval_imitation(str(d / "s0"), str(d / "pairs.zarr"), tmp_path / "pair", c, methods=["oracle"],
                       tasks=["push_button"], episodes=1, videos=0)
