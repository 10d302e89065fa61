"""`djepa data ...`: make, inspect, render and view datasets (Zarr episode stores), import and export
them, and pair independently recorded episodes (GTCC alignment)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from cli.common import (check_ray, check_writable, data_camera, done_progress, emit_json, err, fail, model_config, out,
                        parse_sets, progress_bars, square_camera, training_progress)

data_app = typer.Typer(help="Make, inspect, render and view datasets (Zarr episode stores).", no_args_is_help=True)


@data_app.command("generate")
def data_generate(
    out_path: Path = typer.Option(..., "--out", "-o", help="Output store (a .zarr directory)."),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML of generation settings (see configs/data/); options given here override it."),
    robot: Optional[str] = typer.Option(None, help="Arm that performs the demonstrations (see `djepa robots`). Default: panda."),
    task: Optional[list[str]] = typer.Option(None, "--task", "-t", help="Task name; repeat for several (see `djepa tasks`). Default: pick_and_lift."),
    episodes: Optional[int] = typer.Option(None, "--episodes", "-n", min=0, help="Successful demos per task (0: play only). Default: 4."),
    play: Optional[int] = typer.Option(None, "--play", min=0, help="Task-agnostic play episodes per task (noisy replays, reaches, pushes, grasp attempts), in addition to the demos; play scenes use their own seed range. Default: 0."),
    variation: Optional[list[int]] = typer.Option(None, "--variation", help="Restrict to these variation ids (default: cycle through all)."),
    seed: Optional[int] = typer.Option(None, min=0, help="First scene seed; scenes use seed, seed+1, ... Default: 0."),
    fps: Optional[int] = typer.Option(None, min=1, help="Recorded frames per second; must divide the 20 Hz control rate. Default: 5."),
    size: Optional[int] = typer.Option(None, min=16, max=2048, help="Image width and height in pixels. Default: 128."),
    camera_jitter: Optional[float] = typer.Option(None, help="Per-episode camera pose jitter (1.0 = about 3 cm / 3 deg). Default: 0."),
    timing_random: Optional[bool] = typer.Option(None, "--timing-random/--no-timing-random", help="Randomise speed and insert pauses (independent demos). Default: off."),
    workers: int = typer.Option(1, "--workers", "-w", min=1, max=256, help="Local worker processes."),
    ray: Optional[str] = typer.Option(None, "--ray", help="Run on a Ray cluster at ADDRESS ('local' starts one here)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a store written with a different config."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary on stdout."),
):
    """Generate successful planner demonstrations (and, with --play, task-agnostic play episodes) into a
    Zarr episode store (resumable: rerun to continue)."""
    from pipelines.generate import GenerateConfig, check_store, generate, load_config

    given = {"robot": robot, "tasks": list(task) if task else None, "episodes": episodes, "play": play,
             "variations": list(variation) if variation else None, "seed0": seed, "fps": fps,
             "camera_jitter": camera_jitter, "timing_random": timing_random}
    given = {k: v for k, v in given.items() if v is not None}
    try:
        cfg = load_config(str(config), **given) if config else GenerateConfig.from_dict(given, "options")
        if size is not None:
            cfg.camera = square_camera(size)
        cfg.check()
        check_writable(out_path)
        check_store(cfg, str(out_path))
    except (ValueError, OSError) as e:
        fail(str(e))
    check_ray(ray)
    from pipelines.store import StoreError

    with progress_bars("generating") as bar:
        job = bar.add_task("episodes", total=(cfg.episodes + cfg.play) * len(cfg.tasks))

        def on_event(ev):
            rate = ev["frames"] / max(ev["elapsed"], 1e-9)
            bar.update(job, completed=ev["written"], total=ev["requested"],
                       description=f"episodes  ok {ev['written']}/{ev['attempts']} tried  {rate:.1f} frames/s")

        try:
            summary = generate(cfg, str(out_path), workers=workers, ray_address=ray, overwrite=overwrite, progress=on_event)
        except (StoreError, ValueError) as e:
            fail(str(e))
    result = summary.to_dict()
    if as_json:
        return emit_json(result)
    n_play = sum(summary.play_written.values())
    play_note = f" and {n_play} play episodes" if cfg.play else ""
    err.print(f"wrote {sum(summary.written.values())} demos{play_note} ({summary.frames_written} frames) to {out_path} "
              f"in {summary.wall_s:.1f} s; failures: {summary.failures or 'none'}"
              + (f"; play dropped: {summary.play_failures or 'none'}" if cfg.play else ""))
    if not result["complete"]:
        err.print("[yellow]warning:[/] not every task reached the requested number of episodes")


@data_app.command("inspect")
def data_inspect(
    store: Path = typer.Argument(..., help="A .zarr episode store."),
    quick: bool = typer.Option(False, "--quick", help="Decode only the last episode's chunks (the others are "
                               "checked for presence): for very large stores."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
):
    """Robot, fps, resolution, episode/frame counts, per-task counts and keys; detects damage: the
    layout, every array's metadata, episode_ends, every chunk file's presence, and by default that
    every chunk decodes (about 0.4 s per 6,000 128-px frames here; exit code 1 when damaged)."""
    from pipelines.pairs import inspect_store
    from pipelines.store import StoreError

    try:
        summary = inspect_store(str(store), deep=not quick)
    except (StoreError, ValueError, FileNotFoundError) as e:
        fail(str(e))
    problems = summary["problems"]
    if as_json:
        emit_json(summary)
    else:
        table = Table("field", "value")
        for k in ("path", "robot", "fps", "resolution", "episodes", "frames"):
            table.add_row(k, str(summary.get(k)))
        table.add_row("keys", ", ".join(summary["keys"]))
        for k in ("pairs", "method", "source_store", "target_store", "excluded"):
            if k in summary:
                table.add_row(k, str(summary[k]))
        for t, v in summary["tasks"].items():
            onpolicy = f" / {v['onpolicy']} onpolicy" if v.get("onpolicy") else ""
            kinds = (f" ({v['demo']} demo / {v['play']} play{onpolicy}, {v['play_lifted']} play lifting an object)"
                     if v.get("play") or onpolicy else "")
            table.add_row(f"task {t}", f"{v['episodes']} episodes{kinds}, success {v['success']:.0%}")
        out.print(table)
        for p in problems:
            err.print(f"[bold red]damaged:[/] {p}")
    if problems:
        raise typer.Exit(1)


@data_app.command("retarget")
def data_retarget(
    src: str = typer.Option(..., "--src", help="Source arm that replays the episodes (see `djepa robots`)."),
    store: Path = typer.Option(..., "--store", help="Target store: episodes recorded by the target arm."),
    out_path: Path = typer.Option(..., "--out", "-o", help="Source store to write (same layout as the target store)."),
    pairs_path: Path = typer.Option(..., "--pairs", help="Pairs store to write (exact frame map, method 'retarget')."),
    tgt: Optional[str] = typer.Option(None, "--tgt", help="Target arm; must be the store's robot. Default: the store's."),
    task: Optional[list[str]] = typer.Option(None, "--task", "-t", help="Only these tasks (repeat). Default: all."),
    max_track_error: float = typer.Option(20.0, "--max-track-error", min=0.0, help="Exclude replays whose TCP error exceeds this (mm) on a frame where the hand pushes on nothing."),
    lead: int = typer.Option(1, min=0, help="Control ticks the joint command runs ahead of the pose (servo lag)."),
    base_search: bool = typer.Option(True, "--base-search/--no-base-search", help="Try nearby base offsets when a pose is out of reach."),
    workers: int = typer.Option(1, "--workers", "-w", min=1, max=256, help="Local worker processes."),
    ray: Optional[str] = typer.Option(None, "--ray", help="Run on a Ray cluster at ADDRESS ('local' starts one here)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace output stores written with different settings."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary on stdout."),
):
    """Replay a target store's episodes on another arm (mink IK on the calibrated TCP, same scene, same
    camera) and write the source store and the pairs store (resumable: rerun to continue)."""
    from pipelines.retarget.stage import RetargetConfig, RetargetError, retarget
    from pipelines.store import StoreError

    try:
        cfg = RetargetConfig(source=src, target=tgt, max_pos_err_mm=max_track_error, lead=lead,
                             base_search=base_search, tasks=list(task) if task else None)
        check_writable(out_path)
        check_writable(pairs_path)
    except (ValueError, OSError) as e:
        fail(str(e))
    check_ray(ray)
    with progress_bars("retargeting") as bar:
        on_event = done_progress(bar, "episodes", lambda ev: f"paired {ev['paired']}/{ev['done']}  last: {ev['task']} "
                                                             f"{'ok' if ev['success'] else ev['reason']}")
        try:
            summary = retarget(cfg, str(store), str(out_path), str(pairs_path), workers=workers, ray_address=ray,
                               overwrite=overwrite, progress=on_event)
        except (RetargetError, StoreError, ValueError) as e:   # ValueError: workers.PoolError (Ray)
            fail(str(e))
    result = summary.to_dict()
    if as_json:
        return emit_json(result)
    table = Table("task", "paired", "tried", "excluded", "pos mm med/p95/max", "rot deg med/max", "IK ms")
    for t in sorted(set(summary.attempted)):
        tr = summary.tracking.get(t)
        table.add_row(t, str(summary.paired.get(t, 0)), str(summary.attempted[t]),
                      ", ".join(f"{k} {v}" for k, v in summary.excluded.get(t, {}).items()) or "-",
                      f"{tr['pos_mm_median']:.1f} / {tr['pos_mm_p95']:.1f} / {tr['pos_mm_max']:.1f}" if tr else "-",
                      f"{tr['rot_deg_median']:.2f} / {tr['rot_deg_max']:.1f}" if tr else "-",
                      f"{tr['ik_ms_median']:.2f}" if tr else "-")
    out.print(table)
    err.print(f"{sum(summary.paired.values())} pairs written to {pairs_path} ({summary.existing} already there) "
              f"in {summary.wall_s:.1f} s")


@data_app.command("onpolicy")
def data_onpolicy(
    world_model: Path = typer.Option(..., "--world-model", help="A stage-0 (or stage-2) run whose planner acts."),
    store: Path = typer.Option(..., "--store", help="The store it trained on: the episodes go there (kind onpolicy)."),
    episodes: int = typer.Option(10, "--episodes", "-n", min=1, help="Training episodes per task to follow (one rollout each)."),
    task: list[str] = typer.Option([], "--task", "-t", help="Only these tasks (default: every task it trained on)."),
    kind: list[str] = typer.Option(["demo", "play"], "--kind", help="Kinds of training episode to follow: demo, play."),
    workers: int = typer.Option(1, "--workers", "-w", min=1, max=256, help="Rollouts in parallel (processes, one thread each)."),
    config: str = typer.Option("tiny", help="Preset or YAML whose `plan` (CEM), `imitate` and `stage1.n` (Delta) apply."),
    overrides: list[str] = typer.Option([], "--set", help="Override a field: --set imitate.max_steps_factor=1.5."),
    seed: int = typer.Option(0, help="Which episodes are followed, and the planner's seed."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary on stdout."),
):
    """Record the world model's own closed-loop episodes: its CEM planner follows the frames of episodes it
    trained on (play episodes, and demos of the tasks whose demos it trained on), in their scenes, and each
    rollout is appended to the store as an episode of kind `onpolicy`, which stage 0 then trains on (the
    states its planner visits). Resumable: rerun to continue."""
    from demojepa.checkpoint import CheckpointError
    from demojepa.data import DataError
    from demojepa.onpolicy import collect_onpolicy
    from pipelines.store import StoreError

    cfg = model_config(config, overrides)
    for flag, path in (("--world-model", world_model), ("--store", store)):
        if not path.exists():
            fail(f"{flag} {path} does not exist")
    try:
        with progress_bars("on-policy episodes") as bar:
            progress = done_progress(bar, "rollouts",
                                     lambda ev: f"{ev['recorded']} recorded, last: {ev['task']} {ev['reason']}")
            summary = collect_onpolicy(str(world_model), str(store), cfg, per_task=episodes, tasks=list(task) or None,
                                       kinds=tuple(kind), workers=workers, seed=seed, progress=progress)
    except (StoreError, DataError, CheckpointError, ValueError, OSError) as e:
        fail(str(e))
    if as_json:
        return emit_json(summary)
    table = Table("task", "recorded", "before", "frames", "task solved", "walked", "realised / promised", "s / step")
    for t, v in summary["tasks"].items():
        rop = v.get("realised_over_promised")
        table.add_row(t, str(v.get("recorded", 0)), str(v.get("existing", 0)), str(v.get("frames", 0)),
                      str(v.get("task_success", 0)), f"{v['progress_mean']:.2f}" if "progress_mean" in v else "-",
                      "-" if rop is None else f"{rop:.2f}", f"{v['seconds_per_step']:.2f}" if "seconds_per_step" in v else "-")
    out.print(table)


@data_app.command("video")
def data_video(
    store: Optional[Path] = typer.Argument(None, help="A .zarr episode store (or use --pairs)."),
    episode: int = typer.Option(0, "--episode", "-e", min=0, help="Episode index (pair index with --pairs)."),
    pairs: Optional[Path] = typer.Option(None, "--pairs", help="A pairs store: write source | target side by side."),
    out_dir: Path = typer.Option(Path("."), "--out", "-o", help="Directory for the mp4 and the PNG."),
    key: str = typer.Option("rgb", help="Image key (e.g. rgb_256 after `djepa data render`)."),
):
    """Write an H.264 mp4 (plays in browsers) and a PNG contact sheet of one episode, or of one pair
    (source | target, frame-matched) with --pairs."""
    from pipelines.pairs import PairsError
    from pipelines.store import StoreError
    from pipelines.video import episode_video

    try:
        result = episode_video(out_dir, episode, store=store and str(store), pairs=pairs and str(pairs), key=key)
    except (PairsError, StoreError, ValueError) as e:
        fail(str(e))
    emit_json(result)


@data_app.command("import")
def data_import(
    files: list[Path] = typer.Argument(..., help="Input: a robomimic .hdf5 file; ALOHA episode files or their folder; a LeRobot v3 folder."),
    fmt: str = typer.Option(..., "--format", "-f", help="robomimic | aloha | lerobot."),
    out_path: Path = typer.Option(..., "--out", "-o", help="Store to create."),
    robot: Optional[str] = typer.Option(None, help="Robot that recorded the data (a name; need not be one of `djepa robots`). Default: from the file (robomimic env_kwargs.robots, LeRobot robot_type), else 'imported'; ALOHA: 'aloha'."),
    task: Optional[str] = typer.Option(None, help="Task name for the episodes. Default: from the file (robomimic env_name), else 'imported'."),
    camera: Optional[str] = typer.Option(None, help="Camera key (robomimic obs key such as agentview_image, ALOHA camera, LeRobot video feature). Default: the first (our own robomimic export: every view it wrote). Comma-separated robomimic or LeRobot keys (agentview_image,robot0_eye_in_hand_image) are stacked top to bottom into one frame, as a wrist camera's store holds them (train with --set encoder.views=2)."),
    size: Optional[int] = typer.Option(None, min=16, max=2048, help="Resize images (each view) to SIZE x SIZE pixels. Default: keep."),
    fps: Optional[float] = typer.Option(None, help="Resample to this frame rate. Default: keep the file's."),
    fps_in: Optional[float] = typer.Option(None, "--fps-in", help="The file's frame rate, if it does not say (robomimic: env_kwargs.control_freq or 20; ALOHA: 50)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing store."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary (keys used, episodes, frames/s)."),
):
    """Import demonstrations recorded elsewhere into an episode store, mapping poses and gripper to our
    state/action conventions where the file has them (the summary says which keys were used)."""
    from pipelines.interop import import_dataset
    from pipelines.interop.common import ImportFormatError
    from pipelines.store import StoreError

    try:
        check_writable(out_path)
        with progress_bars("importing") as bar:
            job = bar.add_task("episodes", total=None)
            summary = import_dataset(fmt, [str(f) for f in files], str(out_path), robot=robot, task=task,
                                     camera=camera, size=size, fps=fps, fps_in=fps_in, overwrite=overwrite,
                                     progress=lambda ev: bar.update(job, completed=ev["episodes"],
                                                                    description=f"{ev['frames']} frames"))
    except (ImportFormatError, StoreError, ValueError, OSError) as e:
        fail(str(e))
    result = summary.to_dict()
    if as_json:
        return emit_json(result)
    err.print(f"imported {summary.episodes} episodes ({summary.frames} frames) into {out_path}")
    for k, v in summary.keys_used.items():
        err.print(f"  {k:<14} <- {v}")
    for k, v in summary.skipped.items():
        err.print(f"  [yellow]{k}: {v}[/]")


@data_app.command("export")
def data_export(
    store: Path = typer.Argument(..., help="A .zarr episode store."),
    out_path: Path = typer.Argument(..., help="Output: a .hdf5 file (robomimic) or a folder (lerobot)."),
    fmt: str = typer.Option(..., "--format", "-f", help="robomimic | lerobot."),
    key: str = typer.Option("rgb", help="Image key to export."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Export a store as a robomimic HDF5 file (with mask/train and mask/valid) or a LeRobot v3.0
    dataset folder (parquet frames, H.264 videos, meta/info.json, stats, tasks, episodes)."""
    from pipelines.interop import export_dataset
    from pipelines.store import StoreError

    try:
        check_writable(out_path)
        result = export_dataset(fmt, str(store), str(out_path), image_key=key, overwrite=overwrite)
    except (StoreError, ValueError, OSError) as e:
        fail(str(e))
    if as_json:
        return emit_json(result)
    err.print(f"exported {result['episodes']} episodes ({result['frames']} frames) to {out_path} "
              f"at {result['frames_per_s']:.0f} frames/s")


def _aligner_config(size, dim, temperature, mixture, window, per_task=True, overrides: list[str] = ()):
    """(AlignerConfig of the options and `--set field=value` overrides, the overrides as a dict: what a
    saved `--model` may take)."""
    from alignment.model import AlignerConfig

    fields = dict(size=size, dim=dim, temperature=temperature, mixture=mixture, window=window, per_task=per_task)
    explicit = parse_sets(overrides, "field=value")
    try:
        return AlignerConfig().replace({**fields, **explicit}), explicit
    except ValueError as e:
        fail(str(e))


# Options shared by `data align` and `data align-eval` (defaults = alignment.model.AlignerConfig's).
_ALIGN_MODEL = typer.Option(None, "--model", help="Use this trained aligner instead of training one.")
_ALIGN_STEPS = typer.Option(1000, min=1, help="Training steps.")
_ALIGN_SIZE = typer.Option(64, min=16, max=512, help="Frames are resized to SIZE x SIZE for the aligner.")
_ALIGN_DIM = typer.Option(32, min=1, help="Embedding dimension.")
_ALIGN_TEMPERATURE = typer.Option(0.1, min=1e-6, help="Soft nearest-neighbour temperature.")
_ALIGN_MIXTURE = typer.Option(2, min=1, help="GTCC mixture components of the matching distribution (1 = TCC).")
_ALIGN_WINDOW = typer.Option(5, min=1, help="Frames of context of the learned drop (odd).")
_ALIGN_PER_TASK = typer.Option(True, "--per-task/--shared", help="One aligner per task, or one shared by all tasks.")
_ALIGN_SET = typer.Option([], "--set", help="Any other aligner setting (alignment.model.AlignerConfig), e.g. "
                          "--set state_weight=0 --set progress_cost=3 (repeatable).")


@data_app.command("align")
def data_align(
    src: Path = typer.Option(..., "--src", help="Source store (episodes of the source arm)."),
    tgt: Path = typer.Option(..., "--tgt", help="Target store (episodes of the target arm, same tasks)."),
    out_path: Path = typer.Option(..., "--out", "-o", help="Pairs store to write (method 'gtcc')."),
    model: Optional[Path] = _ALIGN_MODEL,
    save_model: Optional[Path] = typer.Option(None, "--save-model", help="Save the trained aligner here (.pt)."),
    steps: int = _ALIGN_STEPS, size: int = _ALIGN_SIZE, dim: int = _ALIGN_DIM,
    temperature: float = _ALIGN_TEMPERATURE, mixture: int = _ALIGN_MIXTURE, window: int = _ALIGN_WINDOW,
    per_task: bool = _ALIGN_PER_TASK, overrides: list[str] = _ALIGN_SET,
    seed: int = typer.Option(0, help="Training seed."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a pairs store made with other settings."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Pair independently recorded episodes of two arms: GTCC embeddings + monotone DTW per (source,
    target) episode of a task -> a pairs store with per-frame confidence and progress."""
    from alignment.stage import align_stores
    from pipelines.store import StoreError

    cfg, explicit = _aligner_config(size, dim, temperature, mixture, window, per_task, overrides)
    try:
        check_writable(out_path)
        with progress_bars("aligning") as bar:
            on_event = training_progress(bar, steps, "align pairs")

            result = align_stores(str(src), str(tgt), str(out_path), cfg=cfg, model_path=str(model) if model else None,
                                  save_model=str(save_model) if save_model else None, steps=steps, seed=seed,
                                  overwrite=overwrite, alignment=explicit if model else None, progress=on_event)
    except (StoreError, ValueError, OSError) as e:
        fail(str(e))
    if as_json:
        return emit_json(result)
    err.print(f"wrote {result['pairs_written']} pairs to {out_path} in {result['wall_s']:.1f} s; "
              f"mean confidence {result['mean_confidence']}")


@data_app.command("align-eval")
def data_align_eval(
    pairs: Path = typer.Option(..., "--pairs", help="Retargeted pairs store (exact maps = ground truth)."),
    model: Optional[Path] = _ALIGN_MODEL,
    steps: int = _ALIGN_STEPS,
    warps: int = typer.Option(1, min=1, help="Random time warps (with pauses) per pair."),
    size: int = _ALIGN_SIZE, dim: int = _ALIGN_DIM,
    temperature: float = _ALIGN_TEMPERATURE, mixture: int = _ALIGN_MIXTURE, window: int = _ALIGN_WINDOW,
    per_task: bool = _ALIGN_PER_TASK, overrides: list[str] = _ALIGN_SET,
    holdout: float = typer.Option(0.0, min=0.0, max=0.9, help="Fraction of each task's pairs held out of training and scored "
                                  "(0: train on every episode it aligns, as `data align` does)."),
    save_model: Optional[Path] = typer.Option(None, "--save-model", help="Save the trained aligner here (.pt); "
                                              "re-score it with --model and --set context=... / step_penalty=..."),
    seed: int = typer.Option(0, help="Seed of training, warps and the held-out split."),
    task: Optional[list[str]] = typer.Option(None, "--task", "-t", help="Only these tasks (repeat). Default: all."),
    as_json: bool = typer.Option(False, "--json", help="Print the full JSON report."),
):
    """Measure alignment against ground truth: warp the source episodes of retargeted pairs, align them
    back, and compare GTCC with uniform time normalisation and pixel DTW (frame error, tau, progress)."""
    from alignment.evaluate import METHODS, align_eval
    from pipelines.store import StoreError

    cfg, explicit = _aligner_config(size, dim, temperature, mixture, window, per_task, overrides)
    try:
        with progress_bars("align-eval") as bar:
            on_event = training_progress(bar, steps, "evaluate")

            result = align_eval(str(pairs), cfg=cfg, model_path=str(model) if model else None, steps=steps,
                                warps=warps, seed=seed, tasks=list(task) if task else None, holdout=holdout,
                                save_model=str(save_model) if save_model else None,
                                alignment=explicit if model else None, progress=on_event)
    except (StoreError, ValueError, OSError) as e:
        fail(str(e))
    if as_json:
        return emit_json(result)
    table = Table("task", *[f"{m} err / <=1 / tau / prog" for m in METHODS])
    rows = list(result["per_task"]["gtcc"]) + ["all"]
    for task in rows:
        cells = []
        for m in METHODS:
            r = result["overall"][m] if task == "all" else result["per_task"][m][task]
            cells.append(f"{r['mean_frame_error']:.2f} / {r['within_1_frame']:.2f} / {r['kendall_tau']:.3f} / "
                         f"{r['progress_error']:.3f}")
        table.add_row(task, *cells)
    out.print(table)
    err.print(f"goals: {result['goals']}")


@data_app.command("render")
def data_render(
    store: Path = typer.Argument(..., help="A .zarr episode store."),
    size: Optional[int] = typer.Option(None, min=16, max=2048, help="New image width and height (px); default "
                                       "256, or with --camera that camera's size."),
    fovy: Optional[float] = typer.Option(None, help="New vertical field of view (deg); default: the store's."),
    camera: Optional[Path] = typer.Option(None, "--camera", help="A data config whose camera (pose, fov, views) "
                                          "replaces the store's, e.g. configs/data/workspace_side.yaml; "
                                          "per-episode jitter is then dropped."),
    key: Optional[str] = typer.Option(None, help="Destination key (default rgb_<size>)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Re-render a store's frames from the stored MuJoCo states at another resolution or through another
    camera (no re-planning)."""
    from pipelines.rerender import render_store
    from pipelines.store import StoreError

    try:
        spec = data_camera(camera)
        if spec is None and size is None:
            size = 256
        with progress_bars("rendering") as bar:
            job = bar.add_task("episodes", total=None)
            result = render_store(str(store), size=size, camera=spec, fovy=fovy, key=key,
                                  progress=lambda ev: bar.update(job, completed=ev["episode"], total=ev["episodes"]))
    except (StoreError, ValueError, OSError) as e:
        fail(str(e))
    if as_json:
        return emit_json(result)
    err.print(f"rendered {result['frames']} frames into {result['key']} at {result['frames_per_s']:.1f} frames/s")
