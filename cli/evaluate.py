"""`djepa eval ...`: the world model and the Dreamer Predictor on held-out data, and closed-loop
one-shot imitation in the simulator."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from cli.common import data_camera, done_progress, emit_json, fail, model_config, out, progress_bars

eval_app = typer.Typer(help="Evaluate trained models: the world model and the Dreamer Predictor held out, "
                            "and closed-loop one-shot imitation in the simulator (`eval imitate`).",
                       no_args_is_help=True)


@eval_app.command("predictor")
def eval_predictor_cmd(
    checkpoint: Path = typer.Option(..., "--checkpoint", help="A `djepa train stage1` run directory."),
    pairs: Path = typer.Option(..., "--pairs", help="Pairs store: the training one (its held-out pairs are used) "
                               "or another (all pairs)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Goal error of the Dreamer Predictor on held-out pairs per suite (grounding / bridging /
    zero-shot), against the naive goal (the source future latent) and copy-current; retrieval@1."""
    from demojepa.checkpoint import CheckpointError
    from demojepa.data import DataError
    from demojepa.evaluate.predictor import eval_predictor
    from pipelines.store import StoreError

    try:
        result = eval_predictor(str(checkpoint), str(pairs))
    except (StoreError, DataError, CheckpointError, ValueError, OSError) as e:
        fail(str(e))
    if as_json:
        return emit_json(result)
    table = Table("suite", "pairs", "goal MSE", "naive MSE", "copy-current MSE", "retrieval@1", "within 1")
    for suite, r in result["suites"].items():
        table.add_row(suite, str(r["pairs"]), f"{r['goal_mse']:.4f}", f"{r['naive_mse']:.4f}",
                      f"{r['copy_current_mse']:.4f}", f"{r['retrieval_at_1']:.2f}", f"{r['retrieval_within_1']:.2f}")
    out.print(table)


@eval_app.command("policy")
def eval_policy_cmd(
    checkpoint: Path = typer.Option(..., "--checkpoint", help="A `djepa train dp` or `demo-dp` run directory."),
    pairs: Path = typer.Option(..., "--pairs", help="The pairs store it trained on (its held-out scenes are used)."),
    samples: int = typer.Option(256, min=1, help="Frames sampled from each of the held-out and training sets."),
    seed: int = typer.Option(0),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Open loop: the policy's sampled actions against the recorded ones on held-out and training
    frames (first action and the whole chunk, mm, against standing still; cosine; gripper)."""
    from demojepa.checkpoint import CheckpointError
    from demojepa.data import DataError
    from demojepa.evaluate.policy import eval_policy
    from pipelines.store import StoreError

    try:
        result = eval_policy(str(checkpoint), str(pairs), samples=samples, seed=seed)
    except (StoreError, DataError, CheckpointError, ValueError, OSError) as e:
        fail(str(e))
    if as_json:
        return emit_json(result)
    table = Table("frames", "windows", "first mm", "standing still", "chunk mm", "standing still", "cosine", "gripper")
    for name in ("held_out", "train"):
        r = result[name]
        if r:
            table.add_row(name, str(r["windows"]), f"{r['first_mm']:.1f}", f"{r['zero_first_mm']:.1f}",
                          f"{r['chunk_mm']:.1f}", f"{r['zero_chunk_mm']:.1f}", f"{r['cosine']:.2f}", f"{r['gripper']:.3f}")
    out.print(table)


@eval_app.command("world-model")
def eval_world_model_cmd(
    checkpoint: Path = typer.Option(..., "--checkpoint", help="A `djepa train stage0` run directory."),
    store: Path = typer.Option(..., "--store", help="Store to evaluate on: the training store (its held-out "
                               "validation episodes are used) or another store of the same arm (all episodes)."),
    steps: int = typer.Option(3, min=1, help="Rollout horizon k (1..k-step errors)."),
    windows: int = typer.Option(256, min=1, help="Held-out windows to evaluate (a seeded sample)."),
    random_actions: int = typer.Option(16, min=1, help="Wrong actions per transition in the action-sensitivity check."),
    plan_windows: int = typer.Option(32, min=0, help="Windows on which CEM plans toward the recorded frame H ahead (0: skip)."),
    ensemble: list[Path] = typer.Option([], "--ensemble", help="More world-model runs over the same encoder (repeat): "
                                        "evaluate their and --checkpoint's mean prediction (CEM as eval imitate's)."),
    config: str = typer.Option("tiny", help="Preset or YAML whose `plan` section CEM uses."),
    overrides: list[str] = typer.Option([], "--set", help="Override a field: --set plan.samples=200."),
    seed: int = typer.Option(0),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Held-out latent prediction error of 1..k-step rollouts vs the copy-last baseline; whether the
    recorded action gives lower energy than other actions (and its rank among them, and among itself
    moved 1 cm); the state probe's error; CEM toward the recording's own frames."""
    from demojepa.checkpoint import CheckpointError
    from demojepa.data import DataError
    from demojepa.evaluate.world_model import eval_world_model
    from pipelines.store import StoreError

    if steps < 1 or windows < 1 or random_actions < 1:
        fail("--steps, --windows and --random-actions must be >= 1")
    try:
        with progress_bars("eval world model") as bar:
            job = bar.add_task("rollouts", total=None)
            result = eval_world_model(str(checkpoint), str(store), steps=steps, max_windows=windows,
                                      random_actions=random_actions, seed=seed, plan_windows=plan_windows,
                                      plan_cfg=model_config(config, overrides).plan, ensemble=tuple(map(str, ensemble)),
                                      progress=lambda d, n: bar.update(job, completed=d, total=n))
    except (StoreError, DataError, CheckpointError, ValueError, OSError) as e:
        fail(str(e))
    if as_json:
        return emit_json(result)
    table = Table("steps", "world model L1", "copy-last L1", "ratio")
    for r in result["rollout"]:
        table.add_row(str(r["step"]), f"{r['error']:.4f}", f"{r['copy_last']:.4f}", f"{r['ratio']:.3f}")
    out.print(table)
    a, near = result["action_sensitivity"], result["near_action_rank"]
    out.print(f"recorded action has lower energy than a random one in {100 * a['fraction_recorded_lower']:.1f} % "
              f"of {a['comparisons']} comparisons ({result['windows']} held-out windows, {result['held_out']}); "
              f"rank 1 of {a['candidates']} in {100 * a['fraction_rank_1']:.0f} %, median rank {a['median_rank']:g}")
    out.print(f"against itself moved {near['offset_mm']:g} mm: rank 1 of {near['candidates']} in "
              f"{100 * near['fraction_rank_1']:.0f} %, median rank {near['median_rank']:g}")
    if result.get("state_probe"):
        pr = result["state_probe"]
        out.print(f"state probe: tool position {pr['position_error_mm_median']:.1f} mm (median), gripper "
                  f"{pr['gripper_error_mean']:.3f} on {pr['frames']} held-out frames")
    for task, g in result["gripper_sensitivity"]["tasks"].items():
        out.print(f"{task}: where the gripper opens or closes, the recorded action beats itself with the gripper "
                  f"held in {100 * g['fraction_recorded_lower']:.0f} % of {g['transitions']} transitions")
    p = result["planning_to_recorded_goals"]
    if p:
        out.print(f"CEM toward the recorded frame {p['horizon']} ahead: planned translation "
                  f"{p['translation_error_mm_median']:.1f} mm from the recorded one (which moved "
                  f"{p['recorded_translation_mm_median']:.1f} mm, medians); plan scores below the recorded "
                  f"actions in {100 * p['fraction_plan_energy_below_recorded']:.0f} % of {p['windows']} windows")
        if p.get("by_direction"):
            table = Table("direction (camera view)", "planned - recorded, mm", "recorded motion, mm")
            for name, d in p["by_direction"].items():
                table.add_row(name, f"{d['error_mm_median']:.1f}", f"{d['recorded_mm_median']:.1f}")
            out.print(table)


@eval_app.command("imitate")
def eval_imitate_cmd(
    world_model: Path = typer.Option(..., "--world-model", "--checkpoint", help="World model: a stage-2 run "
                                     "(it also holds the predictor) or a stage-0 run."),
    pairs: Path = typer.Option(..., "--pairs", help="Pairs store of source prompts and target scenes (held-out "
                               "scenes of the world model's split are used)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Results, videos and the resumable rollout log."),
    method: list[str] = typer.Option(["demojepa", "naive", "oracle"], "--method", "-m",
                                     help="Method(s): demojepa, demojepa-meanpool, naive, oracle, random (goal "
                                     "sources for the CEM planner); dp, demo-dp, xskill, vpp (action policies); "
                                     "replay (the paired recording's own actions: the executor's ceiling)."),
    suite: str = typer.Option("all", help="grounding | bridging | zeroshot | all (by the predictor's task split)."),
    episodes: int = typer.Option(10, "--episodes", "-n", min=1, help="Held-out scenes per task (at most; 10 tell a "
                                 "rate of 0.3 from 0.6 at 95 %: the Wilson intervals are in the results)."),
    workers: int = typer.Option(1, "--workers", "-w", min=1, max=256, help="Rollouts in parallel (processes, one thread each)."),
    predictor: Optional[Path] = typer.Option(None, help="Dreamer Predictor run (stage 1 or 2) for `demojepa`; "
                                          "default: the --world-model run when it is a stage-2 run."),
    meanpool: Optional[Path] = typer.Option(None, help="Mean-pool-fusion predictor run for `demojepa-meanpool`."),
    dp: Optional[Path] = typer.Option(None, "--dp", help="Diffusion Policy run (`djepa train dp`) for `-m dp`."),
    demo_dp: Optional[Path] = typer.Option(None, "--demo-dp", help="Demo-DP run (`djepa train demo-dp`) for `-m demo-dp`."),
    xskill: Optional[Path] = typer.Option(None, "--xskill", help="XSkill run (`djepa train xskill`) for `-m xskill`."),
    vpp: Optional[Path] = typer.Option(None, "--vpp", help="VPP run (`djepa train vpp`) for `-m vpp`."),
    task: list[str] = typer.Option([], "--task", "-t", help="Only these tasks (default: every task of the suite)."),
    ensemble: list[Path] = typer.Option([], "--ensemble", help="More world-model runs over the same encoder (repeat): "
                                        "CEM plans on the mean of their and --world-model's predictions "
                                        "(--set plan.disagreement=1: penalised by their spread)."),
    videos: int = typer.Option(1, min=0, help="Scenes per task and method that get a video (source | target)."),
    config: str = typer.Option("tiny", help="Preset or YAML whose `plan` (CEM) and `imitate` sections apply."),
    overrides: list[str] = typer.Option([], "--set", help="Override a field: --set plan.samples=200."),
    seed: int = typer.Option(0),
    as_json: bool = typer.Option(False, "--json", help="Print the JSON summary."),
):
    """Closed-loop one-shot imitation (Algorithms 1 and 3): for each held-out scene the source arm's
    video is the prompt, the target arm starts at home in the same scene and plans with CEM in the
    world model toward each goal, advancing through the demo when the goal is reached (the action
    policies `dp` / `demo-dp` / `xskill` / `vpp` act instead of the planner, on the same scenes and checks). Writes
    per-task success rates and suite averages (markdown, CSV, JSON), a bar plot and videos; an
    interrupted run resumes."""
    from demojepa.checkpoint import CheckpointError
    from demojepa.data import DataError
    from demojepa.evaluate.imitation import eval_imitation
    from pipelines.store import StoreError

    cfg = model_config(config, overrides)
    for flag, path in (("--world-model", world_model), ("--pairs", pairs), ("--predictor", predictor),
                       ("--meanpool", meanpool), ("--dp", dp), ("--demo-dp", demo_dp), ("--xskill", xskill),
                       ("--vpp", vpp), *(("--ensemble", e) for e in ensemble)):
        if path is not None and not path.exists():
            fail(f"{flag} {path} does not exist")
    try:
        with progress_bars("eval imitate") as bar:
            progress = done_progress(bar, "rollouts", lambda ev: f"{ev['success']}/{ev['done']} succeeded")
            result = eval_imitation(str(world_model), str(pairs), out_dir, cfg, methods=list(method), suite=suite,
                                    episodes=episodes, workers=workers, predictor=predictor and str(predictor),
                                    meanpool=meanpool and str(meanpool),
                                    policies={"dp": dp, "demo_dp": demo_dp, "xskill": xskill, "vpp": vpp},
                                    tasks=list(task) or None, videos=videos,
                                    seed=seed, progress=progress, ensemble=[str(e) for e in ensemble])
    except (StoreError, DataError, CheckpointError, ValueError, OSError) as e:
        fail(str(e))
    if as_json:
        return emit_json(result)
    out.print((out_dir / "results.md").read_text())
    out.print(f"results, plot and videos in {out_dir}")


@eval_app.command("merge")
def eval_merge_cmd(
    sources: list[str] = typer.Argument(..., help="Evaluation directories of `eval imitate`, each DIR or DIR:m1,m2 "
                                        "(only those methods of it)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Where the merged results.{md,csv,json} and success.png go."),
    as_json: bool = typer.Option(False, "--json", help="Print the JSON summary."),
):
    """One table of several evaluations of the same held-out scenes (e.g. Demo-JEPA's and the
    baselines', each run in its own directory): per task and suite, each rate with its Wilson 95 %
    interval. Refused when the methods ran on different scenes or suites."""
    from demojepa.evaluate.imitation import merge_evaluations

    try:
        result = merge_evaluations(list(sources), out_dir)
    except (ValueError, OSError) as e:
        fail(str(e))
    if as_json:
        return emit_json(result)
    out.print((out_dir / "results.md").read_text())


@eval_app.command("views")
def eval_views_cmd(
    store: Path = typer.Option(..., "--store", help="An episode store of the arm (its demos' scenes and tool states)."),
    checkpoint: Optional[Path] = typer.Option(None, "--checkpoint", help="A run holding an encoder (encoder, stage 0/1/2): "
                                              "its latents; without it, --pixels."),
    pixels: bool = typer.Option(False, "--pixels", help="Compare raw pixels instead of an encoder's latents."),
    task: list[str] = typer.Option([], "--task", "-t", help="Tasks whose demos to use (repeatable; default all)."),
    episodes: int = typer.Option(5, "--episodes", "-n", min=1, help="Demos per task."),
    camera: Optional[Path] = typer.Option(None, "--camera", help="A data config (its camera) to see the store's "
                                          "scenes through instead of the store's own camera: compares cameras on "
                                          "the same scenes (with --pixels; an encoder has seen its own camera only)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """What the frame sees of the tool's motion: near each demo's end the arm is moved 10 / 20 / 40 mm
    along each camera view's ray, across it, up in its picture and along the demo's remaining
    approach, and the frame's latents (or pixels) are compared with the unmoved frame's (mean |.|).
    One view sees a move along its own ray at about a third of a move across it. The gripper too: toggled
    in place at the frame before each demo first shuts it (at the cube, for a grasp)."""
    from demojepa.checkpoint import CheckpointError
    from demojepa.evaluate.views import encoder_embed, pixel_embed, view_sensitivity
    from pipelines.store import StoreError

    if (checkpoint is None) == (not pixels):
        fail("give exactly one of --checkpoint (an encoder's latents) and --pixels")
    try:
        if pixels:
            embed = pixel_embed
        else:
            from demojepa.encoder_io import load_encoder

            embed = encoder_embed(load_encoder(checkpoint)[0])
        spec = data_camera(camera)
        with progress_bars("view sensitivity") as bar:
            job = bar.add_task("demos", total=None)
            result = view_sensitivity(str(store), embed, tasks=list(task) or None, episodes=episodes, camera=spec,
                                      progress=lambda d, n: bar.update(job, completed=d, total=n))
    except (StoreError, CheckpointError, ValueError, OSError) as e:
        fail(str(e))
    if as_json:
        return emit_json(result)
    for name, r in result["tasks"].items():
        table = Table(f"{name}: direction", *(f"{o} mm" for o in r["change"][next(iter(r["change"]))]))
        for d, row in r["change"].items():
            table.add_row(d, *(f"{v:.4f}" for v in row.values()))
        out.print(table)
        share = ", ".join(f"{v} {100 * x:.0f} %" for v, x in r["last_third_along_ray"].items())
        out.print(f"{name}: the demos' last third of motion lies along the ray by {share} (squared motion)")
        g = r["gripper"]
        out.print(f"{name}: toggling the gripper in place before the demo first shuts it changes the frame by "
                  f"{g['toggle']:.4f} (held as long: {g['hold']:.4f})")
    for v, ratio in result["ray_over_across"].items():
        out.print(f"{v}: moving along its ray changes the frame {ratio:.2f}x as much as moving across it")
    out.print(f"moving along the demo's remaining approach changes it by {result['approach_change']:.4f} "
              f"(median over tasks, {result['offsets_mm'][-1]:g} mm)")
    out.print(f"toggling the gripper changes it {result['gripper_over_across']:.3f}x as much as moving "
              f"{result['offsets_mm'][-1]:g} mm across the first view's ray (median over tasks)")
