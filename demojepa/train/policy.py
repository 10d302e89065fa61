"""`djepa train dp` / `demo-dp` / `xskill` / `vpp`: the action-policy baselines (issue 19).

DP (Diffusion Policy) learns the target arm's actions from its own demos: the target episodes of
the pairs of `split.stage2_tasks` (stage II's action-supervised data, the paper's), the pairs whose
target episode is in the target store's validation split held out (the same scenes as stages 0-2,
so `djepa eval imitate` runs it on scenes it never saw). Demo-DP is the same head conditioned in
addition on the frozen Dreamer Predictor's latent goal of each frame (a stage-1 or stage-2 run,
`--stage1`), on the same data. Both condition on the frozen encoder's latents (DP: of `--encoder`, a
stage-0 run; Demo-DP: of the predictor's run, the space its goals live in): every frame is encoded
once. The run directory ends with `policy.{safetensors,json}`, `encoder.*` and, for Demo-DP,
`dreamer.*` (the goals it was trained on): everything `eval imitate -m dp / demo-dp` loads.
XSkill and VPP are the same head with an `Adapter` (`demojepa.policy`) trained beside it, after a
first phase of their own (`train/xskill.py`, `train/vpp.py`, on `train/phases.py`).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn

from demojepa.config import DemoJepaConfig
from demojepa.encoder_io import load_encoder
from demojepa.latents import check_policy_pairs, pair_latents, policy_windows
from demojepa.policy import Adapter, DiffusionPolicy
from demojepa.runs import DREAMER, copy_models, load_dreamer, save_encoder, save_part, save_policy
from demojepa.train.loop import FitResult, default_device, fit, is_main_process, seed_everything


class PolicyWithEMA(nn.Module):
    """The policy being trained (with its adapter's module, if any) and their exponential moving
    average (what is validated and saved, as diffusion_policy evaluates its EMA model); all are
    checkpointed, so a resumed run continues it. Decay min(`decay`, (1 + n) / (10 + n)) after n
    updates (warm-up of the average)."""

    def __init__(self, policy: DiffusionPolicy, decay: float, adapter: nn.Module | None = None):
        super().__init__()
        self.policy, self.decay = policy, decay
        self.ema = copy.deepcopy(policy).requires_grad_(False)
        if adapter is not None:
            self.adapter = adapter
            self.ema_adapter = copy.deepcopy(adapter).requires_grad_(False)
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))

    def _pairs(self):
        yield self.ema, self.policy
        if hasattr(self, "adapter"):
            yield self.ema_adapter, self.adapter

    @torch.no_grad()
    def update(self) -> None:
        self.updates += 1
        n = int(self.updates)
        d = min(self.decay, (1 + n) / (10 + n))
        for ema, live in self._pairs():
            for e, p in zip(ema.parameters(), live.parameters()):
                e.lerp_(p, 1 - d)
            for e, b in zip(ema.buffers(), live.buffers()):
                e.copy_(b)

    @property
    def final(self) -> DiffusionPolicy:
        return self.ema if self.decay > 0 else self.policy

    @property
    def final_adapter(self) -> nn.Module | None:
        if not hasattr(self, "adapter"):
            return None
        return self.ema_adapter if self.decay > 0 else self.adapter


class PolicyObjective:
    """The DDPM loss of the policy's chunks; validation (on the EMA policy) adds the sampled first
    action's error to the recorded one (`action_mm`: translation, mm; `gripper`: |dgripper|), the
    figure a policy that learns must bring down."""

    def __init__(self, policy: DiffusionPolicy, predictor=None, adapter: Adapter | None = None):
        self.module = PolicyWithEMA(policy, policy.cfg.ema_decay, adapter.module if adapter else None)
        self.predictor, self.adapter = predictor, adapter

    def trainable(self):
        extra = list(self.module.adapter.parameters()) if self.adapter else []
        return list(self.module.policy.parameters()) + extra

    def after_step(self, frac: float) -> None:
        if self.module.decay > 0:
            self.module.update()

    def _memory(self, policy: DiffusionPolicy, batch, adapter_module=None, training: bool = True):
        goal = batch.get("goal")            # precomputed (`PolicyWindows.precompute_goals`), else computed here
        if policy.cfg.goal and goal is None:
            with torch.no_grad():
                goal = self.predictor(batch["z_t"], batch["z_s"], batch["z_sn"])
        extra = self.adapter.extra(adapter_module, batch, training) if self.adapter else None
        return policy.condition(batch["obs_hist"], batch["state"], goal, extra)

    def loss(self, batch, g):
        policy, adapter = self.module.policy, getattr(self.module, "adapter", None)
        loss = policy.loss(batch["actions"], self._memory(policy, batch, adapter), g)
        logs = {}
        if self.adapter:
            aux, logs = self.adapter.aux_loss(adapter, batch)
            if aux is not None:
                logs = {"policy": float(loss.detach()), **logs}
                loss = loss + aux
        return loss, logs

    def validate(self, batch, g):
        policy, adapter = self.module.final, self.module.final_adapter
        memory = self._memory(policy, batch, adapter, training=False)
        loss = policy.loss(batch["actions"], memory, g)
        a = policy.sample(memory, g)[:, 0]
        rec = batch["actions"][:, 0]
        out = {"loss": float(loss), "action_mm": float(1e3 * (a[:, :3] - rec[:, :3]).norm(dim=-1).mean()),
               "gripper": float((a[:, 6] - rec[:, 6]).abs().mean())}
        if self.adapter:
            out.update(self.adapter.aux_loss(adapter, batch)[1])
        return out


BASELINES = ("xskill", "vpp")      # policies with an adapter of their own, trained in two phases


def _prepare_adapter(baseline: str, latents, encoder, cfg: DemoJepaConfig, run_dir: Path, device, max_steps,
                     progress):
    """(adapter or None, the first phase's FitResult): XSkill's skill discovery or VPP's video model,
    trained (or resumed) in `run_dir/<phase>`; None while that phase is unfinished."""
    if baseline == "xskill":
        from demojepa.train.xskill import prepare_xskill as prepare
    else:
        from demojepa.train.vpp import prepare_vpp as prepare
    return prepare(latents, encoder, cfg, run_dir, device=device, max_steps=max_steps, progress=progress)


def train_policy(pairs_path: str, cfg: DemoJepaConfig, run_dir: str | Path, *, encoder_spec: str | Path | None = None,
                 stage1: str | Path | None = None, baseline: str | None = None, max_steps: int | None = None,
                 device: torch.device | None = None, progress: Callable[[dict], None] | None = None,
                 encode_progress: Callable[[int, int], None] | None = None) -> FitResult:
    """DP when `encoder_spec` is given (and `cfg.policy.goal` is off); Demo-DP when `stage1` is (the
    predictor's run gives the encoder too; `cfg.policy.goal` is set here); XSkill or VPP when
    `baseline` names one (with `encoder_spec`): its first phase (skill discovery / the video model)
    trains in `run_dir/skill_discovery` / `run_dir/video_model`, then the policy with its adapter (`max_steps`
    bounds each phase; rerun to go on)."""
    if (encoder_spec is None) == (stage1 is None):
        raise ValueError("give exactly one of the encoder run (DP) and the Dreamer Predictor's run (Demo-DP)")
    if baseline is not None and (baseline not in BASELINES or stage1 is not None):
        raise ValueError(f"baseline must be one of {BASELINES}, trained on an encoder run")
    device = device or default_device()
    seed_everything(cfg.run.seed)
    predictor, p_meta, n = None, None, cfg.stage1.n
    if stage1 is not None:
        cfg = cfg.model_copy(update={"policy": cfg.policy.model_copy(update={"goal": True})})
        encoder, predictor, p_meta = load_dreamer(stage1, device)
        n = int(p_meta["stage1"]["n"])
        theirs = p_meta.get("config", {}).get("split")
        if theirs is not None and theirs != cfg.split.model_dump(mode="json"):
            raise ValueError(f"the split differs from the stage-1 run's ({theirs}): Demo-DP must train on the "
                             f"split its predictor was trained on, or the suites mean other things; set split.*")
        enc_info = {"store": "", "step": 0, "source": f"the encoder of {stage1}"}
    else:
        if cfg.policy.goal:
            raise ValueError("policy.goal is Demo-DP's: train it with `djepa train demo-dp --stage1 RUN`")
        encoder, enc_info = load_encoder(encoder_spec, hint=cfg.encoder)
    encoder.to(device)
    check_policy_pairs(pairs_path, cfg)
    latents = pair_latents(pairs_path, encoder, cfg, device, encode_progress,
                           keep_frames=cfg.policy.vision == "pixels")
    adapter, first = None, None
    if baseline is not None:
        adapter, first = _prepare_adapter(baseline, latents, encoder, cfg, Path(run_dir), device, max_steps, progress)
        if adapter is None:
            return first
        cfg = cfg.model_copy(update={"policy": cfg.policy.model_copy(
            update={"extra_tokens": adapter.tokens, "extra_dim": adapter.dim})})
    ds, vds = policy_windows(latents, cfg, n)
    for windows in (ds, vds):
        if windows is not None and predictor is not None:
            windows.precompute_goals(predictor)
        if windows is not None and adapter is not None:
            adapter.attach(windows)
    policy = DiffusionPolicy(cfg.policy, encoder.cfg)
    rows = torch.cat([latents.actions[t0:t0 + len(fm)] for t0, _, fm in ds.pairs])
    states = torch.cat([latents.states[t0:t0 + len(fm)] for t0, _, fm in ds.pairs])
    policy.fit_normalisation(rows, states)
    method = "demo-dp" if predictor is not None else baseline or "dp"
    # the input runs under keys of their own (a config section named `encoder` must not hide them): a
    # resume with another encoder or predictor is refused
    config = {**cfg.to_dict(), "stage": method, "pairs": str(pairs_path), "encoder_run": str(encoder_spec or ""),
              "stage1_run": str(stage1 or "")}
    objective = PolicyObjective(policy, predictor, adapter)
    result = fit(objective, ds, cfg.policy.optim, cfg.run, run_dir, config,
                 val_dataset=vds, device=device, max_steps=max_steps, progress=progress)
    if first is not None:
        result.phases = {baseline: first.summary()}
    if result.steps >= result.total_steps and is_main_process():
        run_dir = Path(run_dir)
        if adapter is not None:
            for name, module in adapter.parts(objective.module.final_adapter).items():
                save_part(run_dir, name, module, adapter.meta)
        if predictor is not None:
            copy_models(run_dir, (stage1, DREAMER), (stage1, "encoder"))
        else:
            save_encoder(run_dir, encoder, cfg, enc_info)
        from pipelines.pairs import open_pairs

        pairs = open_pairs(pairs_path)
        meta = pairs.store.meta_table()
        trained = [i for i in latents.train if not cfg.split.stage2_tasks or latents.tasks[i] in cfg.split.stage2_tasks]
        # the scenes it trained on, by identity (task, variation, seed): any evaluation store can be checked
        scenes = sorted({(str(meta["task"][i]), int(meta["variation"][i]), int(meta["seed"][i])) for i in trained})
        save_policy(run_dir, objective.module.final,
                    {"method": method, "policy": cfg.policy.model_dump(mode="json"),
                     "encoder": encoder.cfg.model_dump(mode="json"), "config": cfg.to_dict(),
                     "pairs": str(pairs_path), "target_store": str(pairs.target.path),
                     "robot": pairs.target.attrs.get("robot"), "train_scenes": [list(s) for s in scenes],
                     "stage1": {"n": n}, "stage1_run": str(stage1) if stage1 else None, "step": result.steps,
                     "image_size": encoder.cfg.img_size, **(adapter.meta if adapter else {})})
    return result
