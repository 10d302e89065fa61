"""The run directory: what each stage leaves behind, and loading it back.

A finished run is self-contained: the models it trained or fine-tuned, and the frozen encoder `E`
they were trained on, side by side, each as `<name>.safetensors` + `<name>.json`:

    encoder run   encoder.*
    stage 0       encoder.*  world_model.*           (F_wm)
    stage 1       encoder.*  dreamer.*               (P_theta)
    stage 2       encoder.*  world_model.*  dreamer.* (F_wm fine-tuned, P_theta frozen: all the planner needs)
    dp            encoder.*  policy.*                (the Diffusion Policy baseline)
    demo-dp       encoder.*  policy.*  dreamer.*     (Demo-DP and the predictor whose goals it was trained on)
    xskill        encoder.*  policy.*  skills.*  aligner.*   (skill model + prototypes, skill aligner)
    vpp           encoder.*  policy.*  video.*   former.*    (latent video model, Video Former)

Training checkpoints (`ckpt_*`, resumable) live in the same directory (`demojepa.train.loop`).
Evaluations and the planner read runs only through this module: `load_world_model` (`load_world_models`:
with an ensemble's members), `load_dreamer`, `load_models` (a typed container of everything a closed-loop
rollout needs).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path

import torch

from demojepa.checkpoint import CheckpointError, save_model
from demojepa.config import DemoJepaConfig, DreamerConfig, WorldModelConfig
from demojepa.encoder import VisionTransformer
from demojepa.encoder_io import load_with_encoder, same_weights

ENCODER, WORLD_MODEL, DREAMER, POLICY = "encoder", "world_model", "dreamer", "policy"


def run_root(path: str | Path) -> Path:
    """The run directory of `path` (a run directory, or one of its model files)."""
    p = Path(path)
    return p if p.is_dir() else p.parent


def encoder_meta(cfg: DemoJepaConfig, store: str, step: int) -> dict:
    """The JSON beside an encoder trained by `djepa train encoder` on `store`."""
    return {"kind": "encoder", "encoder": cfg.encoder.model_dump(mode="json"), "config": cfg.to_dict(),
            "store": str(store), "step": step, "source": "djepa train encoder"}


def save_encoder(run_dir: str | Path, encoder: VisionTransformer, cfg: DemoJepaConfig, enc_info: dict) -> None:
    """Save the frozen encoder a later stage used next to that stage's model (self-contained runs)."""
    save_model(Path(run_dir) / ENCODER, encoder.state_dict(),
               {**encoder_meta(cfg, enc_info.get("store", ""), int(enc_info.get("step", 0))),
                "encoder": encoder.cfg.model_dump(mode="json"), "source": enc_info.get("source", "djepa")})


def save_world_model(run_dir: str | Path, wm: torch.nn.Module, meta: dict) -> Path:
    return save_model(Path(run_dir) / WORLD_MODEL, wm.state_dict(), {"kind": WORLD_MODEL, **meta})


def save_dreamer(run_dir: str | Path, predictor: torch.nn.Module, meta: dict) -> Path:
    return save_model(Path(run_dir) / DREAMER, predictor.state_dict(), {"kind": DREAMER, **meta})


def save_policy(run_dir: str | Path, policy: torch.nn.Module, meta: dict) -> Path:
    return save_model(Path(run_dir) / POLICY, policy.state_dict(), {"kind": POLICY, **meta})


def save_part(run_dir: str | Path, name: str, module: torch.nn.Module, meta: dict) -> Path:
    """A baseline's model beside its policy (XSkill's `skills` / `aligner`, VPP's `video` / `former`)."""
    return save_model(Path(run_dir) / name, module.state_dict(), {"kind": name, **meta})


def copy_models(run_dir: str | Path, *sources: tuple[str | Path, str]) -> None:
    """Copy model `name` (both files) of each (run, name) in `sources` into `run_dir`, each file
    written beside and renamed (a killed copy leaves no half file)."""
    run_dir = Path(run_dir)
    for run, name in sources:
        for suffix in (".safetensors", ".json"):
            src = run_root(run) / f"{name}{suffix}"
            tmp = run_dir / f".{src.name}.tmp"
            shutil.copyfile(src, tmp)
            tmp.replace(run_dir / src.name)


def load_world_model(path: str | Path, device: torch.device | None = None):
    """(encoder, F_wm, meta) of a finished stage-0 or stage-2 run (directory, or `world_model.safetensors`)."""
    from demojepa.world_model import WorldModel

    return load_with_encoder(path, WORLD_MODEL,
                             lambda meta, enc: WorldModel(WorldModelConfig(**meta["world_model"]), enc), device)


def load_dreamer(path: str | Path, device: torch.device | None = None):
    """(encoder, P_theta, meta) of a finished stage-1 or stage-2 run."""
    from demojepa.dreamer import DreamerPredictor

    return load_with_encoder(path, DREAMER,
                             lambda meta, enc: DreamerPredictor(DreamerConfig(**meta["dreamer"]), enc), device)


def load_policy(path: str | Path, device: torch.device | None = None):
    """(encoder, policy, meta) of a finished `djepa train dp` / `demo-dp` run."""
    from demojepa.config import PolicyConfig
    from demojepa.policy import DiffusionPolicy

    return load_with_encoder(path, POLICY,
                             lambda meta, enc: DiffusionPolicy(PolicyConfig.from_dict(meta["policy"], "policy.json"), enc),
                             device)


def _load_part(path: str | Path, name: str, build, device) -> torch.nn.Module:
    from demojepa.checkpoint import load_model, load_state_strict

    tensors, meta = load_model(run_root(path) / name, name)
    module = build(meta)
    load_state_strict(module, tensors, f"{name} {path}")
    return module.eval().requires_grad_(False).to(device)


def load_policy_run(path: str | Path, device: torch.device | None = None):
    """(encoder, `LoadedPolicy`) of a `djepa train dp / demo-dp / xskill / vpp` run: the policy, its
    JSON and the models saved beside it -- Demo-DP's Dreamer Predictor (the goals it was trained
    on), XSkill's skill model and aligner, VPP's video model and Video Former (as its `adapter`)."""
    from demojepa.config import VPPConfig, XSkillConfig

    encoder, policy, meta = load_policy(path, device)
    loaded = LoadedPolicy(policy, meta)
    method = meta.get("method")
    if method == "demo-dp":
        _, loaded.predictor, loaded.predictor_meta = load_dreamer(path, device)
    elif method == "xskill":
        from demojepa.xskill import SkillAligner, SkillModel, XSkillAdapter

        xc = XSkillConfig.from_dict(meta["xskill"], "policy.json: xskill")
        loaded.adapter = XSkillAdapter(_load_part(path, "skills", lambda m: SkillModel(xc, encoder.cfg), device), xc,
                                       encoder.cfg, meta["skills"],
                                       _load_part(path, "aligner", lambda m: SkillAligner(xc, encoder.cfg), device))
    elif method == "vpp":
        from demojepa.vpp import LatentVideoModel, VideoFormer, VPPAdapter

        vc, pc = VPPConfig.from_dict(meta["vpp"], "policy.json: vpp"), policy.cfg
        video = _load_part(path, "video", lambda m: LatentVideoModel(vc, encoder.cfg, m["video"]["tasks"]), device)
        loaded.adapter = VPPAdapter(video, vc, pc.dim, pc.heads, meta["video"],
                                    _load_part(path, "former", lambda m: VideoFormer(vc, pc.dim, pc.heads), device))
    return encoder, loaded


@dataclass
class LoadedPolicy:
    """An action policy's run: the policy, its JSON and the models it needs beside it: for Demo-DP
    the Dreamer Predictor it was trained with (its goals are the policy's condition); for XSkill /
    VPP its `adapter` (`demojepa.policy.Adapter`: skills + aligner / video model + Video Former)."""

    policy: torch.nn.Module
    meta: dict
    predictor: torch.nn.Module | None = None
    predictor_meta: dict | None = None
    adapter: object | None = None


# Models.policies key (the evaluation's flag) -> the method its run must hold
POLICY_METHODS = {"dp": "dp", "demo_dp": "demo-dp", "xskill": "xskill", "vpp": "vpp"}


@dataclass
class Models:
    """Everything a closed-loop rollout may need, loaded once per process: `E`, `F_wm` and the
    Dreamer Predictors (conv3d `predictor`, mean-pool `meanpool`), with each run's JSON, and the
    action policies' runs by flag (`policies`: dp, demo_dp, xskill, vpp)."""

    encoder: VisionTransformer
    world_model: torch.nn.Module
    wm_meta: dict
    predictor: torch.nn.Module | None = None
    predictor_meta: dict | None = None
    meanpool: torch.nn.Module | None = None
    meanpool_meta: dict | None = None
    policies: dict[str, LoadedPolicy] = field(default_factory=dict)

    def latents(self, rgb) -> torch.Tensor:
        """`E` on a video: rgb (T, H, W, 3) uint8 -> the frames' latents (T, tokens, D), without grad."""
        with torch.inference_mode():
            return self.encoder.latents(torch.from_numpy(rgb)[None])[0]

    def encode(self, rgb) -> torch.Tensor:
        """`E` on one observed frame: rgb (H, W, 3) uint8 -> (tokens, D); the closed loop's encoder."""
        with torch.inference_mode():
            return self.encoder.latents(torch.from_numpy(rgb)[None, None])[0, 0]

    def predictor_metas(self) -> list[dict]:
        demo = self.policies["demo_dp"].predictor_meta if "demo_dp" in self.policies else None
        return [m for m in (self.predictor_meta, self.meanpool_meta, demo) if m is not None]


def start_worker(threads: int, config: dict) -> DemoJepaConfig:
    """A rollout worker's first step: its torch threads (`threads`, 0 = as they are) and its config
    (`config`, a `DemoJepaConfig.to_dict()`)."""
    if threads:
        torch.set_num_threads(threads)
    return DemoJepaConfig.from_dict(config)


def load_world_models(world_model: str | Path, ensemble: tuple[str | Path, ...] = (),
                      device: torch.device | None = None) -> tuple[VisionTransformer, torch.nn.Module, dict]:
    """(encoder, world model, meta) of a world-model run (`load_world_model`); with `ensemble` (more runs over
    the same encoder, for the same arm) the world model is all of theirs as one `MeanWorldModel`, the meta
    stays the first run's (its split, its robot)."""
    from demojepa.world_model import MeanWorldModel

    device = device or torch.device("cpu")
    encoder, wm, meta = load_world_model(world_model, device)
    members = [wm]
    for path in ensemble:
        enc_m, wm_m, meta_m = load_world_model(path, device)
        if not same_weights(encoder, enc_m) or meta_m.get("robot") != meta.get("robot"):
            raise CheckpointError(f"the ensemble's world model {path} was trained on another encoder or arm than "
                                  f"{world_model}: an ensemble predicts in one latent space, for one arm")
        members.append(wm_m)
    return encoder, (MeanWorldModel(members) if ensemble else wm), meta


def load_models(world_model: str | Path, predictor: str | Path | None = None, meanpool: str | Path | None = None,
                device: torch.device | None = None, *, policies: dict[str, str | Path] | None = None,
                ensemble: tuple[str | Path, ...] = ()) -> Models:
    """The world model's run, the predictors' and the action policies' runs (`policies`: flag of
    `POLICY_METHODS` -> run); all must share one encoder (the goals, the policies' inputs and the
    world model's latents live in one space). With `ensemble` (more world-model runs) `world_model` is
    their `MeanWorldModel` with the first run's (`wm_meta` stays the first run's: its split, its robot)."""
    device = device or torch.device("cpu")
    encoder, wm, wm_meta = load_world_models(world_model, ensemble, device)
    models = Models(encoder, wm, wm_meta)
    for name, path in (("predictor", predictor), ("meanpool", meanpool)):
        if path:
            enc_p, pred, meta = load_dreamer(path, device)
            if not same_weights(encoder, enc_p):
                raise CheckpointError(f"the {name} run {path} was trained on another encoder than the world "
                                      f"model {world_model}; use the stage-0 run it was trained on (or a "
                                      f"stage-2 run, which holds both)")
            setattr(models, name, pred)
            setattr(models, f"{name}_meta", meta)
    for name, path in (policies or {}).items():
        if name not in POLICY_METHODS:
            raise ValueError(f"unknown policy flag {name!r}; flags: {', '.join(POLICY_METHODS)}")
        if path:
            enc_p, loaded = load_policy_run(path, device)
            meta = loaded.meta
            if meta.get("method") != POLICY_METHODS[name]:
                raise CheckpointError(f"--{name.replace('_', '-')} {path} is a {meta.get('method')} run; "
                                      f"train one with `djepa train {POLICY_METHODS[name]}`")
            if not same_weights(encoder, enc_p):
                raise CheckpointError(f"the {POLICY_METHODS[name]} run {path} was trained on another encoder than "
                                      f"the world model {world_model} (its latents are the policy's input)")
            if meta.get("robot") != wm_meta.get("robot"):
                raise CheckpointError(f"the {POLICY_METHODS[name]} run {path} drives a {meta.get('robot')}; the world "
                                      f"model {world_model} a {wm_meta.get('robot')}")
            models.policies[name] = loaded
    return models
