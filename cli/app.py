"""The `djepa` command line: a thin typer app over the pipelines.

Every command that produces figures takes `--json` and then prints one JSON object on stdout
(progress goes to stderr). Errors in the user's input exit with status 2 and one clear line.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import Optional

os.environ.setdefault("MUJOCO_GL", "egl")

import typer  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

app = typer.Typer(
    help="Demo-JEPA toolkit: paired cross-embodiment robot datasets, and one-shot imitation by latent planning.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
data_app = typer.Typer(help="Make, inspect, render and view datasets (Zarr episode stores).", no_args_is_help=True)
train_app = typer.Typer(help="Train the Demo-JEPA models: the JEPA encoder, the stage-0 world model, the "
                             "stage-1 Dreamer Predictor and stage-2 action co-training.", no_args_is_help=True)
eval_app = typer.Typer(help="Evaluate trained models: the world model and the Dreamer Predictor held out, "
                            "and closed-loop one-shot imitation in the simulator (`eval imitate`).",
                       no_args_is_help=True)
app.add_typer(data_app, name="data")
app.add_typer(train_app, name="train")
app.add_typer(eval_app, name="eval")

err = Console(stderr=True)
out = Console()


def fail(message: str) -> None:
    err.print(f"[bold red]error:[/] {message}", soft_wrap=True)
    raise typer.Exit(2)


def emit_json(obj) -> None:
    """Strict JSON on stdout: NaN / infinity (a loss never computed, a rate of nothing) become null."""
    sys.stdout.write(json.dumps(_finite(json.loads(json.dumps(obj, default=_json_default))), indent=2,
                                allow_nan=False) + "\n")


def _finite(x):
    if isinstance(x, float):
        return x if x == x and abs(x) != float("inf") else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    return x


def _check_ray(address: Optional[str]) -> None:
    """An unreachable Ray address fails in seconds with its name (ray.init would retry for minutes)."""
    if address in (None, "local", "auto"):
        return
    import socket

    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        socket.create_connection((host or "localhost", int(port or 6379)), timeout=3).close()
    except (OSError, ValueError) as e:
        fail(f"cannot reach the Ray cluster at {address!r} ({e}); start it (`ray start --head`) or use --ray local")


def _json_default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


# ---------------------------------------------------------------------- listings
@app.command()
def robots(as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table.")):
    """List the robot arms with their DoF and gripper."""
    from pipelines.robots import ROBOTS

    rows = [{"name": r.name, "model": r.model, "dof": r.dof, "gripper": r.gripper} for r in ROBOTS.values()]
    if as_json:
        return emit_json(rows)
    table = Table("robot", "dof", "gripper", "robosuite model")
    for r in rows:
        table.add_row(r["name"], str(r["dof"]), r["gripper"], r["model"])
    out.print(table)


@app.command()
def tasks(as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table.")):
    """List the tasks with their variations and success conditions."""
    from pipelines.tasks import all_tasks

    rows = [t.describe() for t in all_tasks().values()]
    if as_json:
        return emit_json(rows)
    table = Table("task", "origin", "variations", "success when")
    for r in rows:
        table.add_row(r["name"], r["origin"], str(r["variations"]), r["success"])
    out.print(table)


# ---------------------------------------------------------------------- data
def _camera(size: int):
    from pipelines.camera import CameraSpec

    try:
        return CameraSpec(width=size, height=size)
    except ValueError as e:
        fail(str(e))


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
        cfg = load_config(str(config), **given) if config else GenerateConfig(**given)
        if size is not None:
            cfg.camera = _camera(size)
        cfg.validate()
        _check_writable(out_path)
        check_store(cfg, str(out_path))
    except (ValueError, OSError) as e:
        fail(str(e))
    _check_ray(ray)
    from pipelines.store import StoreError

    with _progress("generating") as bar:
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
    from pipelines.store import EpisodeStore, StoreError

    try:
        s = EpisodeStore.open(str(store), mode="r")
    except (StoreError, ValueError, FileNotFoundError) as e:
        fail(str(e))
    summary = s.summary()
    problems = s.verify(deep=not quick)
    from pipelines.pairs import is_pairs, pairs_summary

    if is_pairs(s):
        summary.update(pairs_summary(str(store), s))
        problems = problems + summary["pair_problems"]
    summary["healthy"] = not problems
    summary["problems"] = problems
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
            kinds = f" ({v['demo']} demo / {v['play']} play)" if v.get("play") else ""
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
    from pipelines.retarget.stage import RetargetConfig, RetargetError, check_paths, open_target, retarget
    from pipelines.store import StoreError

    cfg = RetargetConfig(source=src, target=tgt, max_pos_err_mm=max_track_error, lead=lead,
                         base_search=base_search, tasks=list(task) if task else None)
    try:
        cfg.validate()
        open_target(str(store), cfg).close()
        check_paths(str(store), str(out_path), str(pairs_path))
        _check_writable(out_path)
        _check_writable(pairs_path)
    except (ValueError, OSError) as e:
        fail(str(e))
    _check_ray(ray)
    with _progress("retargeting") as bar:
        job = bar.add_task("episodes", total=None)

        def on_event(ev):
            bar.update(job, completed=ev["done"], total=ev["total"],
                       description=f"paired {ev['paired']}/{ev['done']}  last: {ev['task']} "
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
    from pipelines.pairs import PairsError, open_pairs
    from pipelines.store import EpisodeStore, StoreError
    from pipelines.video import contact_sheet, side_by_side, write_mp4

    if (store is None) == (pairs is None):
        fail("give either a store or --pairs PAIRS")
    try:
        if pairs is not None:
            p = open_pairs(str(pairs))
            src, tgt = p.frames(episode, key)
            frames, fps, name = side_by_side(src, tgt), float(p.store.attrs.get("fps", 5)), pairs.stem
        else:
            s = EpisodeStore.open(str(store), mode="r")
            if not 0 <= episode < s.n_episodes:
                fail(f"episode must be in 0..{s.n_episodes - 1}, got {episode}")
            if key not in s.keys:
                fail(f"no image key {key!r}; keys: {', '.join(s.keys)}")
            sl = s.episode_slice(episode)
            frames, fps, name = s.frames(key, sl.start, sl.stop), float(s.attrs.get("fps", 5)), store.stem
    except (PairsError, StoreError, ValueError) as e:
        fail(str(e))
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = out_dir / f"{name}_{'pair' if pairs is not None else 'ep'}{episode:04d}"
    mp4 = write_mp4(f"{stem}.mp4", frames, fps=fps)
    png = contact_sheet(f"{stem}.png", frames)
    emit_json({"mp4": str(mp4), "png": str(png), "frames": len(frames)})


@data_app.command("import")
def data_import(
    files: list[Path] = typer.Argument(..., help="Input: a robomimic .hdf5 file; ALOHA episode files or their folder; a LeRobot v3 folder."),
    fmt: str = typer.Option(..., "--format", "-f", help="robomimic | aloha | lerobot."),
    out_path: Path = typer.Option(..., "--out", "-o", help="Store to create."),
    robot: Optional[str] = typer.Option(None, help="Robot that recorded the data (a name; need not be one of `djepa robots`). Default: from the file (robomimic env_kwargs.robots, LeRobot robot_type), else 'imported'; ALOHA: 'aloha'."),
    task: Optional[str] = typer.Option(None, help="Task name for the episodes. Default: from the file (robomimic env_name), else 'imported'."),
    camera: Optional[str] = typer.Option(None, help="Camera key (robomimic obs key such as agentview_image, ALOHA camera, LeRobot video feature). Default: the first."),
    size: Optional[int] = typer.Option(None, min=16, max=2048, help="Resize images to SIZE x SIZE pixels. Default: keep."),
    fps: Optional[float] = typer.Option(None, help="Resample to this frame rate. Default: keep the file's."),
    fps_in: Optional[float] = typer.Option(None, "--fps-in", help="The file's frame rate, if it does not say (robomimic: env_kwargs.control_freq or 20; ALOHA: 50)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing store."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary (keys used, episodes, frames/s)."),
):
    """Import demonstrations recorded elsewhere into an episode store, mapping poses and gripper to our
    state/action conventions where the file has them (the summary says which keys were used)."""
    from pipelines.interop import FORMATS_IN
    from pipelines.interop.common import ImportFormatError
    from pipelines.store import StoreError

    if fmt not in FORMATS_IN:
        fail(f"unknown format {fmt!r}; valid: {', '.join(FORMATS_IN)}")
    paths = [str(f) for f in files]
    if fmt != "aloha" and len(paths) != 1:
        fail(f"--format {fmt} takes one input, got {len(paths)}")
    try:
        _check_writable(out_path)
        with _progress("importing") as bar:
            job = bar.add_task("episodes", total=None)
            prog = lambda ev: bar.update(job, completed=ev["episodes"], description=f"{ev['frames']} frames")  # noqa: E731
            if fmt == "robomimic":
                from pipelines.interop.robomimic import import_robomimic

                summary = import_robomimic(paths[0], str(out_path), robot=robot, task=task, camera=camera,
                                           size=size, fps=fps, fps_in=fps_in, overwrite=overwrite, progress=prog)
            elif fmt == "aloha":
                from pipelines.interop.aloha import ALOHA_FPS, import_aloha

                summary = import_aloha(paths, str(out_path), robot=robot or "aloha", task=task or "imported",
                                       camera=camera, size=size, fps=fps, fps_in=fps_in or ALOHA_FPS,
                                       overwrite=overwrite, progress=prog)
            else:
                from pipelines.interop.lerobot import import_lerobot

                if size is not None or fps is not None:
                    fail("--size and --fps are not supported for LeRobot imports")
                summary = import_lerobot(paths[0], str(out_path), robot=robot, camera=camera, overwrite=overwrite,
                                         progress=prog)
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
    from pipelines.interop import FORMATS_OUT
    from pipelines.store import StoreError

    if fmt not in FORMATS_OUT:
        fail(f"unknown format {fmt!r}; valid: {', '.join(FORMATS_OUT)}")
    if out_path.exists() and not overwrite:
        fail(f"{out_path} exists; pass --overwrite to replace it")
    try:
        _check_writable(out_path)
        if fmt == "robomimic":
            from pipelines.interop.robomimic import export_robomimic

            result = export_robomimic(str(store), str(out_path), image_key=key)
        else:
            from pipelines.interop.lerobot import export_lerobot

            result = export_lerobot(str(store), str(out_path), image_key=key, overwrite=overwrite)
    except (StoreError, ValueError, OSError) as e:
        fail(str(e))
    if as_json:
        return emit_json(result)
    err.print(f"exported {result['episodes']} episodes ({result['frames']} frames) to {out_path} "
              f"at {result['frames_per_s']:.0f} frames/s")


def _training_progress(bar, steps: int, label: str):
    """A progress callback for train-then-process jobs: training steps, then `label` items."""
    job = bar.add_task("train", total=steps)

    def on_event(ev):
        if ev["phase"] == "train":
            bar.update(job, completed=ev["step"], total=ev["steps"],
                       description=f"train {ev.get('task', '')} loss {ev['loss']:.3f}")
        else:
            bar.update(job, completed=ev["done"], total=ev["total"], description=label)

    return on_event


def _parse_sets(overrides: list[str], form: str) -> dict[str, str]:
    """`--set key=value` options as {key: raw value string}; a malformed one fails naming `form`."""
    out = {}
    for o in overrides:
        if "=" not in o:
            fail(f"--set expects {form}, got {o!r}")
        k, v = o.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def _aligner_config(size, dim, temperature, mixture, window, per_task=True, overrides: list[str] = ()):
    """(AlignerConfig of the options and `--set field=value` overrides, the overrides as a dict: what a
    saved `--model` may take)."""
    from alignment.model import AlignerConfig

    fields = dict(size=size, dim=dim, temperature=temperature, mixture=mixture, window=window, per_task=per_task)
    explicit = _parse_sets(overrides, "field=value")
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
        _check_writable(out_path)
        with _progress("aligning") as bar:
            on_event = _training_progress(bar, steps, "align pairs")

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
        with _progress("align-eval") as bar:
            on_event = _training_progress(bar, steps, "evaluate")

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
    size: int = typer.Option(256, min=16, max=2048, help="New image width and height (px)."),
    fovy: Optional[float] = typer.Option(None, help="New vertical field of view (deg); default: the store's."),
    key: Optional[str] = typer.Option(None, help="Destination key (default rgb_<size>)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Re-render a store's frames from the stored MuJoCo states at another resolution (no re-planning)."""
    from pipelines.rerender import check_render_key, render_source, render_store
    from pipelines.store import EpisodeStore, StoreError

    try:
        s = EpisodeStore.open(str(store), mode="r")
        base = render_source(s)
        camera = None if fovy is None else replace(base, fovy=fovy)
        _camera(size)  # validates the size before any work
        if key is not None:
            check_render_key(s, key)
    except (StoreError, ValueError) as e:
        fail(str(e))
    try:
        with _progress("rendering") as bar:
            job = bar.add_task("episodes", total=s.n_episodes)
            result = render_store(str(store), size=size, camera=camera, key=key,
                                  progress=lambda ev: bar.update(job, completed=ev["episode"]))
    except (StoreError, ValueError) as e:
        fail(str(e))
    if as_json:
        return emit_json(result)
    err.print(f"rendered {result['frames']} frames into {result['key']} at {result['frames_per_s']:.1f} frames/s")


# ---------------------------------------------------------------------- training
def _model_config(config: str, overrides: list[str]):
    """A preset / YAML config plus `--set section.field=value` overrides (values parsed as YAML)."""
    import yaml

    from demojepa.config import ConfigError, load_config

    pairs = {k: yaml.safe_load(v) for k, v in _parse_sets(overrides, "section.field=value").items()}
    try:
        return load_config(config, pairs)
    except ConfigError as e:
        fail(str(e))


def _check_encoder_sets(encoder: Path, overrides: list[str]) -> None:
    """`--set encoder.<field>=v` cannot change a trained encoder: a value other than the --encoder run's
    own is an error (it was silently ignored, and the run's metadata recorded it)."""
    import yaml

    from demojepa.checkpoint import CheckpointError, resolve_model
    from demojepa.encoder_io import VJEPA2_SUFFIXES

    sets = {k.split(".", 1)[1]: yaml.safe_load(v) for k, v in _parse_sets(overrides, "section.field=value").items()
            if k.startswith("encoder.")}
    if not sets or encoder.suffix in VJEPA2_SUFFIXES:    # V-JEPA 2 weights take img_size / heads from the config
        return
    try:
        found = json.loads(resolve_model(encoder, "encoder").with_suffix(".json").read_text())["encoder"]
    except (CheckpointError, OSError, KeyError, ValueError):
        return                                           # the training call reports a missing / broken encoder
    diffs = [f"{k}={v!r} (the encoder has {found.get(k)!r})" for k, v in sets.items() if found.get(k) != v]
    if diffs:
        fail(f"--set {', '.join(diffs)}: the architecture comes from --encoder {encoder}; drop the --set or "
             f"train another encoder")


def _rank() -> int:
    """torchrun's process rank (0 without torchrun); only rank 0 prints."""
    return int(os.environ.get("RANK", "0"))


def _fit_progress(bar, label: str):
    if _rank() != 0:
        return None
    job = bar.add_task(label, total=None)

    def on_row(row):
        bar.update(job, completed=row["step"], total=row["total"],
                   description=f"loss {row['loss']:.4f}  {row['samples_per_s']:.0f} samples/s")

    return on_row


def _train(label: str, run, extra: dict, as_json: bool) -> None:
    """Run a training job `run(progress_bar) -> FitResult` with clear errors; rank 0 reports."""
    from demojepa.checkpoint import CheckpointError
    from demojepa.data import DataError
    from pipelines.store import StoreError

    try:
        with _progress(label) as bar:
            result = run(bar)
    except (StoreError, DataError, CheckpointError, ValueError, OSError) as e:
        fail(str(e))
    if _rank() != 0:
        return
    summary = _fit_summary(result, extra)
    if as_json:
        return emit_json(summary)
    err.print(f"{result.steps}/{result.total_steps} steps, loss {result.loss:.4f}, "
              f"{result.samples_per_s:.1f} samples/s; run in {result.run_dir}")


def _fit_summary(result, extra: dict) -> dict:
    return {**extra, "run_dir": result.run_dir, "steps": result.steps, "total_steps": result.total_steps,
            "resumed_from": result.resumed_from, "final_loss": result.loss,
            "samples_per_s": result.samples_per_s, "wall_s": result.wall_s, "validation": result.val,
            "validation_before": result.val_initial,
            "complete": result.steps >= result.total_steps}


_CONFIG_HELP = "Preset (tiny, base, paper) or a YAML file of the same shape (configs/model/)."
_SET_HELP = "Override one config field, e.g. --set stage0.optim.total=50 (repeatable)."


@train_app.command("encoder")
def train_encoder_cmd(
    store: Path = typer.Option(..., "--store", help="Episode store whose frames to learn from."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Run directory (rerun the same command to resume)."),
    config: str = typer.Option("tiny", "--config", "-c", help=_CONFIG_HELP),
    overrides: list[str] = typer.Option([], "--set", help=_SET_HELP),
    max_steps: Optional[int] = typer.Option(None, min=1, help="Stop after this many steps (resume later)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Self-supervised V-JEPA pretraining of the encoder E: masked spatio-temporal blocks, a predictor
    regressing an EMA target encoder's features, L1. Writes OUT/encoder.safetensors (+ .json)."""
    from demojepa.train.encoder import train_encoder

    cfg = _model_config(config, overrides)
    _train("encoder", lambda bar: train_encoder(str(store), cfg, out_dir, max_steps=max_steps,
                                                progress=_fit_progress(bar, "train")),
           {"stage": "encoder", "store": str(store), "config": cfg.name,
            "encoder": str(out_dir / "encoder.safetensors")}, as_json)


@train_app.command("stage0")
def train_stage0_cmd(
    store: Path = typer.Option(..., "--store", help="Target store (frames, states, actions)."),
    encoder: Optional[Path] = typer.Option(None, "--encoder", help="A `djepa train encoder` run directory, its "
                                           "encoder.safetensors, or a V-JEPA 2 checkpoint file (.pt/.pth). "
                                           "Default: pretrain one first, in OUT/encoder_pretrain."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Run directory (rerun the same command to resume)."),
    config: str = typer.Option("tiny", "--config", "-c", help=_CONFIG_HELP),
    overrides: list[str] = typer.Option([], "--set", help=_SET_HELP),
    max_steps: Optional[int] = typer.Option(None, min=1, help="Stop after this many steps (resume later)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Stage 0: the action-conditioned world model F_wm (V-JEPA 2-AC) on the frozen encoder's latents;
    teacher-forcing + rollout L1. Writes OUT/world_model.safetensors and OUT/encoder.safetensors."""
    from demojepa.train.encoder import train_encoder
    from demojepa.train.stage0 import train_stage0

    cfg = _model_config(config, overrides)
    if encoder is not None:
        _check_encoder_sets(encoder, overrides)

    def run(bar):
        enc = encoder
        if enc is None:
            enc = out_dir / "encoder_pretrain"
            train_encoder(str(store), cfg, enc, progress=_fit_progress(bar, "encoder"))
        enc_job = bar.add_task("encode frames", total=None)
        return train_stage0(str(store), cfg, out_dir, str(enc), max_steps=max_steps,
                            progress=_fit_progress(bar, "train"),
                            encode_progress=lambda d, n: bar.update(enc_job, completed=d, total=n))

    _train("stage 0", run, {"stage": "stage0", "store": str(store), "config": cfg.name,
                            "encoder": str(encoder or out_dir / "encoder_pretrain"),
                            "world_model": str(out_dir / "world_model.safetensors")}, as_json)


@train_app.command("stage1")
def train_stage1_cmd(
    pairs: Path = typer.Option(..., "--pairs", help="Pairs store (from `djepa data retarget` or `djepa data align`)."),
    encoder: Path = typer.Option(..., "--encoder", help="The stage-0 run (its frozen encoder defines the goal space)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Run directory (rerun the same command to resume)."),
    config: str = typer.Option("tiny", "--config", "-c", help=_CONFIG_HELP),
    fusion: Optional[str] = typer.Option(None, help="conv3d (the paper) or meanpool (the w/o-Conv3D ablation). "
                                         "Default: the config's dreamer.fusion."),
    overrides: list[str] = typer.Option([], "--set", help=_SET_HELP),
    max_steps: Optional[int] = typer.Option(None, min=1, help="Stop after this many steps (resume later)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Stage 1: the Dreamer Predictor on paired videos (frozen encoder): cross-attention for
    embodiment and motion, Conv3D fusion, 4 blocks -> latent goal; L2 to E(o^t_{k+n}); temporal
    perturbation delta ~ U(-r, r). Writes OUT/dreamer.safetensors (+ .json) and OUT/encoder.*."""
    from demojepa.train.stage1 import train_stage1

    if fusion is not None:
        overrides = [*overrides, f"dreamer.fusion={fusion}"]
    cfg = _model_config(config, overrides)
    _check_encoder_sets(encoder, overrides)

    def run(bar):
        job = bar.add_task("encode frames", total=None)
        return train_stage1(str(pairs), cfg, out_dir, str(encoder), max_steps=max_steps,
                            progress=_fit_progress(bar, "train"),
                            encode_progress=lambda d, n: bar.update(job, completed=d, total=n))

    _train("stage 1", run, {"stage": "stage1", "pairs": str(pairs), "config": cfg.name, "fusion": cfg.dreamer.fusion,
                            "dreamer": str(out_dir / "dreamer.safetensors")}, as_json)


@train_app.command("stage2")
def train_stage2_cmd(
    pairs: Path = typer.Option(..., "--pairs", help="Pairs store whose target store has actions."),
    stage0: Path = typer.Option(..., "--stage0", help="The stage-0 run (world model to fine-tune, encoder)."),
    stage1: Path = typer.Option(..., "--stage1", help="The stage-1 run (frozen Dreamer Predictor, same encoder)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Run directory (rerun the same command to resume)."),
    config: str = typer.Option("tiny", "--config", "-c", help=_CONFIG_HELP),
    overrides: list[str] = typer.Option([], "--set", help=_SET_HELP),
    max_steps: Optional[int] = typer.Option(None, min=1, help="Stop after this many steps (resume later)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
):
    """Stage 2: action co-training. P frozen; F_wm fine-tuned so its rollout with the recorded target
    actions reaches P's goal (L_plan), plus stage2.stage0_weight x the stage-0 loss. Writes
    OUT/world_model.*, OUT/encoder.*, OUT/dreamer.* (what the planner loads)."""
    from demojepa.train.stage2 import train_stage2

    cfg = _model_config(config, overrides)

    def run(bar):
        job = bar.add_task("encode frames", total=None)
        return train_stage2(str(pairs), cfg, out_dir, str(stage0), str(stage1), max_steps=max_steps,
                            progress=_fit_progress(bar, "train"),
                            encode_progress=lambda d, n: bar.update(job, completed=d, total=n))

    _train("stage 2", run, {"stage": "stage2", "pairs": str(pairs), "config": cfg.name,
                            "world_model": str(out_dir / "world_model.safetensors")}, as_json)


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


@eval_app.command("world-model")
def eval_world_model_cmd(
    checkpoint: Path = typer.Option(..., "--checkpoint", help="A `djepa train stage0` run directory."),
    store: Path = typer.Option(..., "--store", help="Store to evaluate on: the training store (its held-out "
                               "validation episodes are used) or another store of the same arm (all episodes)."),
    steps: int = typer.Option(3, min=1, help="Rollout horizon k (1..k-step errors)."),
    windows: int = typer.Option(256, min=1, help="Held-out windows to evaluate (a seeded sample)."),
    random_actions: int = typer.Option(16, min=1, help="Wrong actions per transition in the action-sensitivity check."),
    plan_windows: int = typer.Option(32, min=0, help="Windows on which CEM plans toward the recorded frame H ahead (0: skip)."),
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
        with _progress("eval world model") as bar:
            job = bar.add_task("rollouts", total=None)
            result = eval_world_model(str(checkpoint), str(store), steps=steps, max_windows=windows,
                                      random_actions=random_actions, seed=seed, plan_windows=plan_windows,
                                      plan_cfg=_model_config(config, overrides).plan,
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
    p = result["planning_to_recorded_goals"]
    if p:
        out.print(f"CEM toward the recorded frame {p['horizon']} ahead: planned translation "
                  f"{p['translation_error_mm_median']:.1f} mm from the recorded one (which moved "
                  f"{p['recorded_translation_mm_median']:.1f} mm, medians); plan scores below the recorded "
                  f"actions in {100 * p['fraction_plan_energy_below_recorded']:.0f} % of {p['windows']} windows")


@eval_app.command("imitate")
def eval_imitate_cmd(
    world_model: Path = typer.Option(..., "--world-model", "--checkpoint", help="World model: a stage-2 run "
                                     "(it also holds the predictor) or a stage-0 run."),
    pairs: Path = typer.Option(..., "--pairs", help="Pairs store of source prompts and target scenes (held-out "
                               "scenes of the world model's split are used)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Results, videos and the resumable rollout log."),
    method: list[str] = typer.Option(["demojepa", "naive", "oracle"], "--method", "-m",
                                     help="Goal source(s): demojepa, demojepa-meanpool, naive, oracle, random."),
    suite: str = typer.Option("all", help="grounding | bridging | zeroshot | all (by the predictor's task split)."),
    episodes: int = typer.Option(10, "--episodes", "-n", min=1, help="Held-out scenes per task (at most; 10 tell a "
                                 "rate of 0.3 from 0.6 at 95 %: the Wilson intervals are in the results)."),
    workers: int = typer.Option(1, "--workers", "-w", min=1, max=256, help="Rollouts in parallel (processes, one thread each)."),
    predictor: Optional[Path] = typer.Option(None, help="Dreamer Predictor run (stage 1 or 2) for `demojepa`; "
                                          "default: the --world-model run when it is a stage-2 run."),
    meanpool: Optional[Path] = typer.Option(None, help="Mean-pool-fusion predictor run for `demojepa-meanpool`."),
    task: list[str] = typer.Option([], "--task", "-t", help="Only these tasks (default: every task of the suite)."),
    videos: int = typer.Option(1, min=0, help="Scenes per task and method that get a video (source | target)."),
    config: str = typer.Option("tiny", help="Preset or YAML whose `plan` (CEM) and `imitate` sections apply."),
    overrides: list[str] = typer.Option([], "--set", help="Override a field: --set plan.samples=200."),
    seed: int = typer.Option(0),
    as_json: bool = typer.Option(False, "--json", help="Print the JSON summary."),
):
    """Closed-loop one-shot imitation (Algorithms 1 and 3): for each held-out scene the source arm's
    video is the prompt, the target arm starts at home in the same scene and plans with CEM in the
    world model toward each goal, advancing through the demo when the goal is reached. Writes
    per-task success rates and suite averages (markdown, CSV, JSON), a bar plot and videos; an
    interrupted run resumes."""
    from demojepa.checkpoint import CheckpointError, resolve_model
    from demojepa.data import DataError
    from demojepa.evaluate.imitation import eval_imitation
    from pipelines.store import StoreError

    cfg = _model_config(config, overrides)
    for flag, path in (("--world-model", world_model), ("--pairs", pairs), ("--predictor", predictor),
                       ("--meanpool", meanpool)):
        if path is not None and not path.exists():
            fail(f"{flag} {path} does not exist")
    if predictor is None and any(m == "demojepa" for m in method):
        try:
            resolve_model(world_model, "dreamer")
            predictor = world_model
        except (CheckpointError, OSError, ValueError):
            pass
    try:
        with _progress("eval imitate") as bar:
            job = bar.add_task("rollouts", total=None)

            def progress(ev):
                bar.update(job, completed=ev["done"], total=ev["total"],
                           description=f"{ev['success']}/{ev['done']} succeeded")

            result = eval_imitation(str(world_model), str(pairs), out_dir, cfg, methods=list(method), suite=suite,
                                    episodes=episodes, workers=workers, predictor=predictor and str(predictor),
                                    meanpool=meanpool and str(meanpool), tasks=list(task) or None, videos=videos,
                                    seed=seed, progress=progress)
    except (StoreError, DataError, CheckpointError, ValueError, OSError) as e:
        fail(str(e))
    if as_json:
        return emit_json(result)
    out.print((out_dir / "results.md").read_text())
    out.print(f"results, plot and videos in {out_dir}")


# ---------------------------------------------------------------------- quick start
@app.command()
def quickstart(
    out_dir: Path = typer.Option(Path("runs/quickstart"), "--out", "-o", help="Where stores, videos and the report go."),
    episodes: int = typer.Option(2, min=1, help="Episodes per task."),
    workers: int = typer.Option(2, min=1, max=256, help="Worker processes."),
    source: str = typer.Option("sawyer", help="Arm that replays the Panda episodes (cross-embodiment pairs)."),
    train: bool = typer.Option(True, "--train/--no-train", help="Also train the tiny encoder, world model, "
                               "Dreamer Predictor and co-training on these stores, evaluate them, and run "
                               "closed-loop imitation on the held-out scenes (about 15 minutes on 2 cores)."),
    align: bool = typer.Option(True, "--align/--no-align", help="Also record independent (timing-randomised) "
                               "UR5e demos and pair them with the Panda's by GTCC alignment."),
):
    """Run the whole pipeline on small built-in defaults: a small Panda dataset of three tasks, its
    replay on a Sawyer (source store + exact pairs), independent UR5e demos aligned to it (GTCC),
    videos, the `tiny` JEPA encoder, world model (stage 0), Dreamer Predictor (stage 1) and
    co-training (stage 2), their evaluations, and closed-loop imitation of the Sawyer's videos by
    the Panda (`demojepa`, `naive`, `oracle` goals). Everything ends up in OUT/report.md."""
    from pipelines.generate import GenerateConfig, generate
    from pipelines.pairs import open_pairs
    from pipelines.retarget.stage import RetargetConfig, retarget
    from pipelines.store import EpisodeStore
    from pipelines.video import contact_sheet, side_by_side, write_mp4

    import time

    t_start = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    tasks_ = ["pick_and_lift", "push_button", "close_drawer"]
    # the demos and one task-agnostic play episode per task (stage 0 learns from both)
    cfg = GenerateConfig(robot="panda", tasks=tasks_, episodes=episodes, play=1)
    store_path = out_dir / "panda.zarr"
    source_path, pairs_path = out_dir / f"{source}.zarr", out_dir / f"{source}_pairs.zarr"
    with _progress("quickstart") as bar:
        job = bar.add_task("target episodes", total=(episodes + cfg.play) * len(tasks_))
        summary = generate(cfg, str(store_path), workers=workers,
                           progress=lambda ev: bar.update(job, completed=ev["written"]))
        job = bar.add_task(f"{source} replays", total=episodes * len(tasks_))
        rt = retarget(RetargetConfig(source=source), str(store_path), str(source_path), str(pairs_path),
                      workers=workers, progress=lambda ev: bar.update(job, completed=ev["done"], total=ev["total"]))
    s = EpisodeStore.open(str(store_path), mode="r")
    fps = float(s.attrs["fps"])
    videos = []
    for ep in range(s.n_episodes):
        sl = s.episode_slice(ep)
        frames = s.frames("rgb", sl.start, sl.stop)
        stem = out_dir / f"episode_{ep:03d}"
        videos.append({"mp4": str(write_mp4(f"{stem}.mp4", frames, fps=fps)),
                       "png": str(contact_sheet(f"{stem}.png", frames))})
    pairs = open_pairs(str(pairs_path))
    pair_videos = []
    for i in range(pairs.n_pairs):
        frames = side_by_side(*pairs.frames(i))
        stem = out_dir / f"pair_{i:03d}_{source}_panda"
        pair_videos.append({"mp4": str(write_mp4(f"{stem}.mp4", frames, fps=fps)),
                            "png": str(contact_sheet(f"{stem}.png", frames))})
    result = {"generate": summary.to_dict(), "store": s.summary(), "retarget": rt.to_dict(),
              "videos": videos, "pair_videos": pair_videos}
    if align:
        result["align"] = _quickstart_align(out_dir, str(store_path), tasks_, episodes, workers)
    if train:
        result["training"] = _quickstart_training(out_dir, str(store_path), str(pairs_path))
        result["imitation"] = _quickstart_imitation(out_dir, str(pairs_path), workers)
    result["wall_s"] = time.perf_counter() - t_start
    (out_dir / "summary.json").write_text(json.dumps(result, indent=2, default=_json_default))
    (out_dir / "report.md").write_text(_quickstart_report(out_dir, result))
    emit_json(result)


def _quickstart_align(out_dir: Path, store: str, tasks_: list[str], episodes: int, workers: int) -> dict:
    """Independent UR5e demos of the same tasks (other seeds, timing randomised: speed and pauses),
    paired with the Panda's episodes by a GTCC aligner trained on both (a smoke run: 100 steps on six
    episodes per arm; the README's alignment figures take 2000 steps on ten per task)."""
    from alignment.stage import align_stores
    from pipelines.generate import GenerateConfig, generate

    ur5e = out_dir / "ur5e.zarr"
    cfg = GenerateConfig(robot="ur5e", tasks=tasks_, episodes=episodes, seed0=1000, timing_random=True)
    with _progress("quickstart") as bar:
        job = bar.add_task("ur5e episodes (independent)", total=episodes * len(tasks_))
        gen = generate(cfg, str(ur5e), workers=workers, progress=lambda ev: bar.update(job, completed=ev["written"]))
        on_event = _training_progress(bar, 100, "gtcc align")
        aligned = align_stores(str(ur5e), store, str(out_dir / "ur5e_gtcc_pairs.zarr"), steps=100, progress=on_event)
    return {"generate": gen.to_dict(), "align": aligned}


def _quickstart_training(out_dir: Path, store: str, pairs: str) -> dict:
    """Encoder, stage 0, stage 1, stage 2 and the evaluations: the `tiny` preset, shortened (300 /
    300 / 200 / 100 steps; a smoke run of the training path on six episodes; README "Measured" has
    the real recipe)."""
    from demojepa.config import load_config
    from demojepa.evaluate.predictor import eval_predictor
    from demojepa.evaluate.world_model import eval_world_model
    from demojepa.train.encoder import train_encoder
    from demojepa.train.stage0 import train_stage0
    from demojepa.train.stage1 import train_stage1
    from demojepa.train.stage2 import train_stage2

    cfg = load_config("tiny", {"pretrain.optim.total": 300, "stage0.optim.total": 300,
                               "stage1.optim.total": 200, "stage2.optim.total": 100})
    enc_dir, s0_dir, s1_dir, s2_dir = (out_dir / d for d in ("encoder", "stage0", "stage1", "stage2"))
    with _progress("quickstart") as bar:
        enc = train_encoder(store, cfg, enc_dir, progress=_fit_progress(bar, "encoder"))
        s0 = train_stage0(store, cfg, s0_dir, str(enc_dir), progress=_fit_progress(bar, "world model"))
        s1 = train_stage1(pairs, cfg, s1_dir, str(s0_dir), progress=_fit_progress(bar, "dreamer predictor"))
        s2 = train_stage2(pairs, cfg, s2_dir, str(s0_dir), str(s1_dir), progress=_fit_progress(bar, "co-training"))
    return {"encoder": _fit_summary(enc, {"stage": "encoder"}), "stage0": _fit_summary(s0, {"stage": "stage0"}),
            "stage1": _fit_summary(s1, {"stage": "stage1"}), "stage2": _fit_summary(s2, {"stage": "stage2"}),
            "eval_world_model": eval_world_model(str(s0_dir), store),
            "eval_predictor": eval_predictor(str(s1_dir), pairs),
            "note": "a smoke run: six episodes are too few for a world model that beats copy-last "
                    "(ratio < 1); see the README's stage-0 recipe for one that does"}


def _quickstart_imitation(out_dir: Path, pairs: str, workers: int) -> dict:
    """Closed-loop imitation of the held-out scenes' Sawyer videos by the Panda with the stage-2
    models (`tiny` plan / imitate settings, step limit 1.5 x the demo), with the random-action floor."""
    from demojepa.config import load_config
    from demojepa.evaluate.imitation import eval_imitation

    cfg = load_config("tiny", {"imitate.max_steps_factor": 1.5})
    s2 = str(out_dir / "stage2")
    with _progress("quickstart") as bar:
        job = bar.add_task("imitation rollouts", total=None)
        return eval_imitation(s2, pairs, out_dir / "imitate", cfg, methods=["demojepa", "naive", "oracle", "random"],
                              episodes=1, workers=workers, predictor=s2, videos=1,
                              progress=lambda ev: bar.update(job, completed=ev["done"], total=ev["total"],
                                                             description=f"{ev['success']}/{ev['done']} succeeded"))


def _quickstart_report(out_dir: Path, r: dict) -> str:
    """OUT/report.md: what was made, the figures, links to the plot and videos (paths relative to OUT)."""
    rel = lambda p: os.path.relpath(p, out_dir)  # noqa: E731
    g, rt = r["generate"], r["retarget"]
    lines = ["# demo-jepa quick start", "",
             f"Wall time: {r['wall_s'] / 60:.1f} min. Everything here was generated and trained by this run "
             "(`summary.json` holds every figure).", "", "## Data", "",
             f"- Panda demos: {json.dumps(g.get('written'))} (`panda.zarr`)",
             f"- Sawyer replays (exact pairs): {json.dumps(rt.get('paired'))} (`sawyer_pairs.zarr`)"]
    if "align" in r:
        a = r["align"]["align"]
        lines.append(f"- Independent UR5e demos aligned by GTCC: {a['pairs_written']} pairs, mean confidence "
                     f"{json.dumps({k: round(v, 2) for k, v in a['mean_confidence'].items()})} (`ur5e_gtcc_pairs.zarr`)")
    lines += ["", "Pair videos (source | target): " + ", ".join(f"[{Path(v['mp4']).name}]({rel(v['mp4'])})"
                                                               for v in r["pair_videos"][:3])]
    if "training" in r:
        t = r["training"]
        lines += ["", "## Training (tiny preset, shortened)", "", "| stage | steps | final loss | validation |",
                  "| --- | --- | --- | --- |"]
        for k in ("encoder", "stage0", "stage1", "stage2"):
            f = t[k]
            lines.append(f"| {k} | {f.get('steps')} | {f.get('final_loss', float('nan')):.4f} | "
                         f"{json.dumps({a: round(b, 4) for a, b in (f.get('validation') or {}).items()})} |")
        wm = t["eval_world_model"]["rollout"]
        lines += ["", "World model vs copy-last (L1 ratio, held-out): " +
                  ", ".join(f"{x['step']}-step {x['ratio']:.2f}" for x in wm), "", t["note"]]
    if "imitation" in r:
        im = r["imitation"]
        lines += ["", "## Closed-loop imitation (Sawyer video -> Panda)", "",
                  (out_dir / "imitate" / "results.md").read_text(), "![success rates](imitate/success.png)", "",
                  "Sanity checks: " + json.dumps(im["sanity"]), "", "Failure reasons: " + json.dumps(im["reasons"]),
                  "", "Videos (source goal frame | target execution): " +
                  ", ".join(f"[{rel(v)}]({rel(v)})" for v in im["videos"]),
                  "", "These are six-episode smoke-scale models: expect zeros. The README's \"Measured\" section "
                  "has the larger runs."]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- helpers
def _progress(label: str):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn(f"[bold]{label}[/]"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.description}"), TimeElapsedColumn(), console=err, transient=False,
                    disable=_rank() != 0)


def _check_writable(path: Path) -> None:
    parent = path.resolve().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise ValueError(f"output path {path} is not writable")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
