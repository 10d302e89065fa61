"""`djepa train ...`: the JEPA encoder, the stage-0 world model, the stage-1 Dreamer Predictor,
stage-2 action co-training and the action-policy baselines (dp, demo-dp, xskill, vpp). Every command resumes when rerun and prints a `--json` summary."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from cli.common import (CONFIG_HELP, SET_HELP, emit_json, err, fail, fit_progress, model_config, progress_bars, rank,
                        yaml_sets)

train_app = typer.Typer(help="Train the Demo-JEPA models: the JEPA encoder, the stage-0 world model, the "
                             "stage-1 Dreamer Predictor and stage-2 action co-training; and the baselines "
                             "Diffusion Policy (dp), Demo-DP, XSkill and VPP.", no_args_is_help=True)


def _check_encoder_sets(encoder: Path, overrides: list[str]) -> None:
    """`--set encoder.<field>=v` must agree with the trained --encoder run's own architecture."""
    from demojepa.config import ConfigError
    from demojepa.encoder_io import check_encoder_overrides

    sets = {k.split(".", 1)[1]: v for k, v in yaml_sets(overrides).items() if k.startswith("encoder.")}
    try:
        check_encoder_overrides(encoder, sets)
    except ConfigError as e:
        fail(str(e))


def _train(label: str, run, extra: dict, as_json: bool, verdict=None) -> None:
    """Run a training job `run(progress_bar) -> FitResult` with clear errors; rank 0 reports.
    `verdict(result) -> (fields, warning or None)`: figures added to the summary, and a line the
    user should read (printed to stderr with or without --json)."""
    from demojepa.checkpoint import CheckpointError
    from demojepa.data import DataError
    from pipelines.store import StoreError

    try:
        with progress_bars(label) as bar:
            result = run(bar)
    except (StoreError, DataError, CheckpointError, ValueError, OSError) as e:
        fail(str(e))
    if rank() != 0:
        return
    summary = result.summary(**extra)
    if verdict is not None:
        fields, warning = verdict(result)
        summary.update(fields)
        if warning:
            err.print(f"[yellow]warning:[/yellow] {warning}")
    if as_json:
        return emit_json(summary)
    err.print(f"{result.steps}/{result.total_steps} steps, loss {result.loss:.4f}, "
              f"{result.samples_per_s:.1f} samples/s; run in {result.run_dir}")


@train_app.command("encoder")
def train_encoder_cmd(
    store: Path = typer.Option(..., "--store", help="Episode store whose frames to learn from."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Run directory (rerun the same command to resume)."),
    config: str = typer.Option("tiny", "--config", "-c", help=CONFIG_HELP),
    overrides: list[str] = typer.Option([], "--set", help=SET_HELP),
    max_steps: Optional[int] = typer.Option(None, min=1, help="Stop after this many steps (resume later)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Self-supervised V-JEPA pretraining of the encoder E: masked spatio-temporal blocks, a predictor
    regressing an EMA target encoder's features, L1. Writes OUT/encoder.safetensors (+ .json)."""
    from demojepa.train.encoder import train_encoder

    cfg = model_config(config, overrides)
    _train("encoder", lambda bar: train_encoder(str(store), cfg, out_dir, max_steps=max_steps,
                                                progress=fit_progress(bar, "train")),
           {"stage": "encoder", "store": str(store), "config": cfg.name,
            "encoder": str(out_dir / "encoder.safetensors")}, as_json)


@train_app.command("stage0")
def train_stage0_cmd(
    store: Path = typer.Option(..., "--store", help="Target store (frames, states, actions)."),
    encoder: Optional[Path] = typer.Option(None, "--encoder", help="A `djepa train encoder` run directory, its "
                                           "encoder.safetensors, or a V-JEPA 2 checkpoint file (.pt/.pth). "
                                           "Default: pretrain one first, in OUT/encoder_pretrain."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Run directory (rerun the same command to resume)."),
    config: str = typer.Option("tiny", "--config", "-c", help=CONFIG_HELP),
    overrides: list[str] = typer.Option([], "--set", help=SET_HELP),
    max_steps: Optional[int] = typer.Option(None, min=1, help="Stop after this many steps (resume later)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Stage 0: the action-conditioned world model F_wm (V-JEPA 2-AC) on the frozen encoder's latents;
    teacher-forcing + rollout L1. Writes OUT/world_model.safetensors and OUT/encoder.safetensors."""
    from demojepa.train.stage0 import PRETRAINED_ENCODER, train_stage0

    cfg = model_config(config, overrides)
    if encoder is not None:
        _check_encoder_sets(encoder, overrides)

    def run(bar):
        enc_job = bar.add_task("encode frames", total=None)
        return train_stage0(str(store), cfg, out_dir, encoder and str(encoder), max_steps=max_steps,
                            progress=fit_progress(bar, "train"), pretrain_progress=fit_progress(bar, "encoder"),
                            encode_progress=lambda d, n: bar.update(enc_job, completed=d, total=n))

    _train("stage 0", run, {"stage": "stage0", "store": str(store), "config": cfg.name,
                            "encoder": str(encoder or out_dir / PRETRAINED_ENCODER),
                            "world_model": str(out_dir / "world_model.safetensors")}, as_json, _stage0_verdict)


def _stage0_verdict(result) -> tuple[dict, str | None]:
    """The held-out one-step error over copy-last's, and a warning when the finished world model is
    not clearly better than copying the current frame (`not_learnt`); an unfinished run resumes and
    is judged at its end."""
    from demojepa.train.stage0 import copy_last_ratio, not_learnt

    done = result.steps >= result.total_steps
    return {"copy_last_ratio": copy_last_ratio(result.val)}, (not_learnt(result.val) if done else None)


@train_app.command("stage1")
def train_stage1_cmd(
    pairs: Path = typer.Option(..., "--pairs", help="Pairs store (from `djepa data retarget` or `djepa data align`)."),
    encoder: Path = typer.Option(..., "--encoder", help="The stage-0 run (its frozen encoder defines the goal space)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Run directory (rerun the same command to resume)."),
    config: str = typer.Option("tiny", "--config", "-c", help=CONFIG_HELP),
    fusion: Optional[str] = typer.Option(None, help="conv3d (the paper) or meanpool (the w/o-Conv3D ablation). "
                                         "Default: the config's dreamer.fusion."),
    overrides: list[str] = typer.Option([], "--set", help=SET_HELP),
    max_steps: Optional[int] = typer.Option(None, min=1, help="Stop after this many steps (resume later)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Stage 1: the Dreamer Predictor on paired videos (frozen encoder): cross-attention for
    embodiment and motion, Conv3D fusion, 4 blocks -> latent goal; L2 to E(o^t_{k+n}); temporal
    perturbation delta ~ U(-r, r). Writes OUT/dreamer.safetensors (+ .json) and OUT/encoder.*."""
    from demojepa.train.stage1 import train_stage1

    if fusion is not None:
        overrides = [*overrides, f"dreamer.fusion={fusion}"]
    cfg = model_config(config, overrides)
    _check_encoder_sets(encoder, overrides)

    def run(bar):
        job = bar.add_task("encode frames", total=None)
        return train_stage1(str(pairs), cfg, out_dir, str(encoder), max_steps=max_steps,
                            progress=fit_progress(bar, "train"),
                            encode_progress=lambda d, n: bar.update(job, completed=d, total=n))

    _train("stage 1", run, {"stage": "stage1", "pairs": str(pairs), "config": cfg.name, "fusion": cfg.dreamer.fusion,
                            "dreamer": str(out_dir / "dreamer.safetensors")}, as_json)


@train_app.command("stage2")
def train_stage2_cmd(
    pairs: Path = typer.Option(..., "--pairs", help="Pairs store whose target store has actions."),
    stage0: Path = typer.Option(..., "--stage0", help="The stage-0 run (world model to fine-tune, encoder)."),
    stage1: Path = typer.Option(..., "--stage1", help="The stage-1 run (frozen Dreamer Predictor, same encoder)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Run directory (rerun the same command to resume)."),
    config: str = typer.Option("tiny", "--config", "-c", help=CONFIG_HELP),
    overrides: list[str] = typer.Option([], "--set", help=SET_HELP),
    max_steps: Optional[int] = typer.Option(None, min=1, help="Stop after this many steps (resume later)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Stage 2: action co-training. P frozen; F_wm fine-tuned so its rollout with the recorded target
    actions reaches P's goal (L_plan), plus stage2.stage0_weight x the stage-0 loss. Writes
    OUT/world_model.*, OUT/encoder.*, OUT/dreamer.* (what the planner loads)."""
    from demojepa.train.stage2 import train_stage2

    cfg = model_config(config, overrides)

    def run(bar):
        job = bar.add_task("encode frames", total=None)
        return train_stage2(str(pairs), cfg, out_dir, str(stage0), str(stage1), max_steps=max_steps,
                            progress=fit_progress(bar, "train"),
                            encode_progress=lambda d, n: bar.update(job, completed=d, total=n))

    _train("stage 2", run, {"stage": "stage2", "pairs": str(pairs), "config": cfg.name,
                            "world_model": str(out_dir / "world_model.safetensors")}, as_json)


def _train_policy(label: str, pairs: Path, out_dir: Path, config: str, overrides: list[str], max_steps, as_json,
                  **source) -> None:
    from demojepa.train.policy import train_policy

    cfg = model_config(config, overrides)

    def run(bar):
        job = bar.add_task("encode frames", total=None)
        return train_policy(str(pairs), cfg, out_dir, **{k: v if k == "baseline" else str(v) for k, v in source.items()},
                            max_steps=max_steps,
                            progress=fit_progress(bar, "train"),
                            encode_progress=lambda d, n: bar.update(job, completed=d, total=n))

    _train(label, run, {"stage": label, "pairs": str(pairs), "config": cfg.name,
                        "policy": str(out_dir / "policy.safetensors")}, as_json)


@train_app.command("dp")
def train_dp_cmd(
    pairs: Path = typer.Option(..., "--pairs", help="Pairs store whose target store has actions (the target arm's demos)."),
    encoder: Path = typer.Option(..., "--encoder", help="The stage-0 run whose frozen encoder the policy sees through "
                                 "(the world model `eval imitate` runs with)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Run directory (rerun the same command to resume)."),
    config: str = typer.Option("tiny", "--config", "-c", help=CONFIG_HELP),
    overrides: list[str] = typer.Option([], "--set", help=SET_HELP),
    max_steps: Optional[int] = typer.Option(None, min=1, help="Stop after this many steps (resume later)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Baseline: Diffusion Policy on the target arm's demos of split.stage2_tasks (held-out scenes as
    stages 0-2), conditioned on the frozen encoder's latents of the last policy.obs_frames frames and
    the state; DDPM training (100 steps, squaredcos_cap_v2, epsilon), DDIM sampling, action chunks
    run receding-horizon. Writes OUT/policy.* and OUT/encoder.*; evaluate with
    `djepa eval imitate -m dp --dp OUT`."""
    _train_policy("dp", pairs, out_dir, config, overrides, max_steps, as_json, encoder_spec=encoder)


@train_app.command("demo-dp")
def train_demo_dp_cmd(
    pairs: Path = typer.Option(..., "--pairs", help="Pairs store whose target store has actions."),
    stage1: Path = typer.Option(..., "--stage1", help="A stage-1 or stage-2 run: the frozen Dreamer Predictor whose "
                                "goals condition the policy (and its encoder)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Run directory (rerun the same command to resume)."),
    config: str = typer.Option("tiny", "--config", "-c", help=CONFIG_HELP),
    overrides: list[str] = typer.Option([], "--set", help=SET_HELP),
    max_steps: Optional[int] = typer.Option(None, min=1, help="Stop after this many steps (resume later)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Baseline: Demo-DP, the Diffusion Policy of `train dp` conditioned in addition on the Dreamer
    Predictor's latent goal from the source demo (paper, "Demo-DP"), on the same data. Writes
    OUT/policy.*, OUT/encoder.*, OUT/dreamer.*; evaluate with `djepa eval imitate -m demo-dp --demo-dp OUT`."""
    _train_policy("demo-dp", pairs, out_dir, config, overrides, max_steps, as_json, stage1=stage1)


@train_app.command("xskill")
def train_xskill_cmd(
    pairs: Path = typer.Option(..., "--pairs", help="Pairs store whose target store has actions (the target arm's demos)."),
    encoder: Path = typer.Option(..., "--encoder", help="The stage-0 run whose frozen encoder both phases see through."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Run directory (rerun the same command to resume)."),
    config: str = typer.Option("tiny", "--config", "-c", help=CONFIG_HELP),
    overrides: list[str] = typer.Option([], "--set", help=SET_HELP),
    max_steps: Optional[int] = typer.Option(None, min=1, help="Stop each phase after this many steps (resume later)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Baseline: XSkill. Phase 1 (OUT/skill_discovery): skill prototypes discovered from both arms' videos of
    split.stage1_tasks (Sinkhorn-balanced swapped prediction + time-contrastive, section xskill).
    Phase 2: the Diffusion Policy of `train dp` conditioned on the skill, and the alignment
    transformer that infers the skill from a demo's skill snapshot, on the target demos of
    split.stage2_tasks. Writes OUT/policy.*, skills.*, aligner.*, encoder.*; evaluate with
    `djepa eval imitate -m xskill --xskill OUT` (the snapshot then comes from the source video)."""
    _train_policy("xskill", pairs, out_dir, config, overrides, max_steps, as_json, encoder_spec=encoder,
                  baseline="xskill")


@train_app.command("vpp")
def train_vpp_cmd(
    pairs: Path = typer.Option(..., "--pairs", help="Pairs store whose target store has actions (the target arm's demos)."),
    encoder: Path = typer.Option(..., "--encoder", help="The stage-0 run whose frozen latents the video model predicts."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Run directory (rerun the same command to resume)."),
    config: str = typer.Option("tiny", "--config", "-c", help=CONFIG_HELP),
    overrides: list[str] = typer.Option([], "--set", help=SET_HELP),
    max_steps: Optional[int] = typer.Option(None, min=1, help="Stop each phase after this many steps (resume later)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Baseline: VPP, scaled down (a latent video diffusion model trained here, not a downloaded one).
    Phase 1 (OUT/video_model): future latents from the current frame and a task token, on both arms'
    videos of split.stage1_tasks (section vpp). Phase 2: its one-pass predictive features through a
    Video Former condition the Diffusion Policy of `train dp`, on the target demos of
    split.stage2_tasks. Writes OUT/policy.*, video.*, former.*, encoder.*; evaluate with
    `djepa eval imitate -m vpp --vpp OUT`."""
    _train_policy("vpp", pairs, out_dir, config, overrides, max_steps, as_json, encoder_spec=encoder, baseline="vpp")

