"""Training throughput and per-action latency of the baselines beside Demo-JEPA's, in one run.

    .venv/bin/python benchmarks/bench_policies.py --config tiny [--threads 2]

On synthetic latents of the config's encoder (tokens per frame and width as a real store's; the
cost does not depend on the values), freshly initialised models:
- training samples/s, one optimiser step at a time at each stage's own batch size: Demo-JEPA's
  stage 0 (world model on cached latents), stage 1 (Dreamer Predictor), stage 2 (co-training),
  and the baselines DP and Demo-DP (on goals the frozen predictor computed once, as training does),
  DP through its own CNN on pixels (`policy.vision: pixels`), XSkill's two phases (skill discovery;
  the skill-conditioned policy with its aligner) and VPP's (the video model; the policy with its
  Video Former, on features computed once by the frozen video model, as training does);
- seconds per executed action in closed loop, not counting the simulator or the encoder (the same
  for every method): Demo-JEPA = one Dreamer goal + one CEM plan (`plan` section); DP = one
  chunk of `policy.inference_steps` DDIM steps per `policy.execute` actions; Demo-DP = the same plus
  one Dreamer goal per chunk; XSkill = the same plus the aligner; VPP = plus one video-model pass
  and the Video Former;
each also as a ratio to Demo-JEPA's figure measured in the same run. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json

import torch
from bench_cem import median_time   # the benchmarks' one timer (benchmarks/ is the script's directory)

from demojepa.cem import CEMPlanner
from demojepa.config import load_config
from demojepa.dreamer import DreamerPredictor
from demojepa.imitate import Prompt
from demojepa.policy import DiffusionPolicy, PolicyActor, tokens_per_frame
from demojepa.train.loop import make_optimizer
from demojepa.train.policy import PolicyObjective
from demojepa.train.stage0 import Stage0Objective
from demojepa.train.stage1 import Stage1Objective
from demojepa.train.stage2 import Stage2Objective
from demojepa.vpp import LatentVideoModel, VideoObjective, VPPAdapter
from demojepa.world_model import WorldModel
from demojepa.xskill import SkillModel, SkillObjective, XSkillAdapter


def train_rate(objective, batch: dict, optim, steps: int) -> float:
    """Samples per second of `steps` optimiser steps on one batch."""
    opt = make_optimizer(objective.trainable(), optim)

    def step():
        loss, _ = objective.loss(batch, torch.Generator().manual_seed(0))
        opt.zero_grad()
        loss.backward()
        opt.step()
        if hasattr(objective, "after_step"):
            objective.after_step(0.0)

    per_step = median_time(step, steps)
    return len(next(iter(batch.values()))) / per_step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=5, help="Timed optimiser steps per stage (median).")
    ap.add_argument("--actions", type=int, default=8, help="Timed closed-loop actions per method.")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = load_config(args.config)
    enc = cfg.encoder
    N, D = tokens_per_frame(enc), enc.latent_dim

    wm = WorldModel(cfg.world_model, enc)
    predictor = DreamerPredictor(cfg.dreamer, enc)
    pcfg = cfg.policy
    dp = DiffusionPolicy(pcfg, enc)
    demo = DiffusionPolicy(pcfg.model_copy(update={"goal": True}), enc)

    def lat(*shape):
        return torch.nn.functional.layer_norm(torch.randn(*shape, N, D), (D,))

    out: dict = {"config": args.config, "threads": args.threads, "tokens_per_frame": N, "latent_dim": D,
                 "parameters": {"world_model": sum(p.numel() for p in wm.parameters()),
                                "dreamer": sum(p.numel() for p in predictor.parameters()),
                                "dp": sum(p.numel() for p in dp.parameters()),
                                "demo_dp": sum(p.numel() for p in demo.parameters())}}
    count = lambda *ms: sum(p.numel() for m in ms for p in m.parameters())  # noqa: E731

    # ---- training throughput
    B0, B1, B2, Bp = (cfg.stage0.optim.batch_size, cfg.stage1.optim.batch_size, cfg.stage2.optim.batch_size,
                      pcfg.optim.batch_size)
    T, n = cfg.stage0.frames, cfg.stage1.n
    rates = {}
    rates["stage0"] = train_rate(Stage0Objective(wm, None, cfg), {"h": lat(B0, T), "state": torch.rand(B0, T, 7),
                                 "action": 0.01 * torch.randn(B0, T, 7)}, cfg.stage0.optim, args.steps)
    pair = lambda B: {"z_t": lat(B), "z_s": lat(B), "z_sn": lat(B), "goal": lat(B)}  # noqa: E731
    rates["stage1"] = train_rate(Stage1Objective(predictor), pair(B1), cfg.stage1.optim, args.steps)
    predictor.requires_grad_(False).eval()
    rates["stage2"] = train_rate(Stage2Objective(wm, predictor, cfg),
                                 {**pair(B2), "h": lat(B2, n + 1), "state": torch.rand(B2, n + 1, 7),
                                  "action": 0.01 * torch.randn(B2, n + 1, 7)}, cfg.stage2.optim, args.steps)
    pol = lambda B: {**pair(B), "obs_hist": lat(B, pcfg.obs_frames), "state": torch.rand(B, 7),  # noqa: E731
                     "actions": 0.01 * torch.randn(B, pcfg.horizon, 7)}
    rates["dp"] = train_rate(PolicyObjective(dp), pol(Bp), pcfg.optim, args.steps)
    px = DiffusionPolicy(pcfg.model_copy(update={"vision": "pixels"}), enc)
    frames = torch.randint(0, 256, (Bp, pcfg.obs_frames, enc.img_size, enc.img_size, 3), dtype=torch.uint8)
    rates["dp_pixels"] = train_rate(PolicyObjective(px), {**pol(Bp), "obs_hist": frames}, pcfg.optim, args.steps)
    # Demo-DP trains on goals precomputed once by the frozen predictor (`PolicyWindows.precompute_goals`)
    rates["demo_dp"] = train_rate(PolicyObjective(demo, predictor), {**pol(Bp), "goal": lat(Bp)}, pcfg.optim, args.steps)
    # XSkill: skill discovery on clips (two views, a positive, the negatives: each a clip's first and
    # last frame, pooled), then the policy conditioned on the skill with the aligner trained beside it
    xc, vc = cfg.xskill, cfg.vpp
    P, Bx, Bv = xc.pool ** 2, xc.optim.batch_size, vc.optim.batch_size
    skills = SkillModel(xc, enc)
    clip = lambda *lead: torch.nn.functional.layer_norm(torch.randn(*lead, 2, P, D), (D,))  # noqa: E731
    rates["xskill_skills"] = train_rate(SkillObjective(skills), {
        "view1": clip(Bx), "view2": clip(Bx), "positive": clip(Bx), "negatives": clip(Bx, xc.tcn_negatives),
        "embodiment": torch.arange(Bx) % 2}, xc.optim, args.steps)
    xa = XSkillAdapter(skills.requires_grad_(False).eval(), xc, enc, {})
    xskill = DiffusionPolicy(pcfg.model_copy(update={"extra_tokens": xa.tokens, "extra_dim": xa.dim}), enc)
    unit = lambda *shape: torch.nn.functional.normalize(torch.randn(*shape), dim=-1)  # noqa: E731
    rates["xskill"] = train_rate(PolicyObjective(xskill, adapter=xa), {
        **pol(Bp), "skill": unit(Bp, xc.skill_dim), "snapshot": unit(Bp, xc.snapshot, xc.skill_dim)},
        pcfg.optim, args.steps)
    # VPP: the video model on (frame, future frames, task), then the policy on its frozen features
    Pv = vc.pool ** 2
    video = LatentVideoModel(vc, enc, ["task"])
    vlat = lambda *lead: torch.nn.functional.layer_norm(torch.randn(*lead, Pv, D), (D,))  # noqa: E731
    rates["vpp_video"] = train_rate(VideoObjective(video), {"obs": vlat(Bv), "future": vlat(Bv, vc.future),
                                    "task": torch.zeros(Bv, dtype=torch.long)}, vc.optim, args.steps)
    va = VPPAdapter(video.requires_grad_(False).eval(), vc, pcfg.dim, pcfg.heads, {})
    vpp = DiffusionPolicy(pcfg.model_copy(update={"extra_tokens": va.tokens, "extra_dim": va.dim}), enc)
    feats = video.features(vlat(Bp), torch.zeros(Bp, dtype=torch.long))
    rates["vpp"] = train_rate(PolicyObjective(vpp, adapter=va), {**pol(Bp), "features": feats}, pcfg.optim, args.steps)
    out["parameters"].update(xskill=count(skills, xa.module, xskill), vpp=count(video, va.module, vpp))
    out["train_samples_per_s"] = rates
    out["train_batch"] = {"stage0": B0, "stage1": B1, "stage2": B2, "dp": Bp, "dp_pixels": Bp, "demo_dp": Bp,
                          "xskill_skills": Bx, "xskill": Bp, "vpp_video": Bv, "vpp": Bp}

    # ---- per-action latency (no simulator, no encoder: the same for every method)
    wm.eval()
    for m in (dp, demo, xskill, vpp, xa.module, va.module):
        m.eval()
    planner = CEMPlanner(cfg.plan, wm)
    z, s, z_s = lat(), torch.rand(7), lat(2)
    g = torch.Generator().manual_seed(0)

    @torch.inference_mode()
    def demojepa_action():
        goal = predictor(z[None], z_s[0][None], z_s[1][None])[0]
        planner.plan(z, s, goal, g)

    def policy_actions(actor, with_goal):
        @torch.inference_mode()
        def run():
            actor.reset()
            for _ in range(args.actions):
                goal = predictor(z[None], z_s[0][None], z_s[1][None])[0] if with_goal else None
                actor.act(z, s, goal, g)
        return run

    lat_s = {"demojepa": median_time(demojepa_action, 3),
             # a Dreamer goal per action is an upper bound for Demo-DP: the loop asks for one only when i advances
             "dp": median_time(policy_actions(PolicyActor(dp), False), 3) / args.actions,
             "demo_dp": median_time(policy_actions(PolicyActor(demo), True), 3) / args.actions}
    # the adapters' per-rollout preparation (XSkill: the source video's skill snapshot) is left out
    prompt = Prompt(lat(40), n, None, None, "task")
    for name, policy, adapter in (("xskill", xskill, xa), ("vpp", vpp, va)):
        actor = PolicyActor(policy, extra=adapter.rollout_extra(prompt))
        lat_s[name] = median_time(policy_actions(actor, False), 3) / args.actions
    out["seconds_per_action"] = lat_s
    out["plan"] = {k: getattr(cfg.plan, k) for k in ("samples", "elites", "iterations", "horizon")}
    out["policy"] = {k: getattr(pcfg, k) for k in ("horizon", "execute", "inference_steps", "dim", "depth", "cond_depth")}
    policies = ("dp", "demo_dp", "xskill", "vpp")
    out["train_speed_vs_stage2"] = {k: rates[k] / rates["stage2"] for k in policies}
    out["action_speedup_vs_demojepa"] = {k: lat_s["demojepa"] / lat_s[k] for k in policies}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
