"""What every command shares: the consoles, clear errors, `--json` output, progress bars and the
parsing of `--set` overrides. Nothing here knows about a particular command."""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from pipelines.json_io import to_jsonable

err = Console(stderr=True)
out = Console()

CONFIG_HELP = "Preset (tiny, base, paper) or a YAML file of the same shape (configs/model/)."
SET_HELP = "Override one config field, e.g. --set stage0.optim.total=50 (repeatable)."
JSON_HELP = "Print a JSON summary on stdout."


def fail(message: str) -> None:
    """One line naming the problem on stderr, exit status 2."""
    err.print(f"[bold red]error:[/] {message}", soft_wrap=True)
    raise typer.Exit(2)


def emit_json(obj) -> None:
    """Strict JSON on stdout: NaN / infinity (a loss never computed, a rate of nothing) become null."""
    sys.stdout.write(json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n")


def rank() -> int:
    """torchrun's process rank (0 without torchrun); only rank 0 prints."""
    return int(os.environ.get("RANK", "0"))


def progress_bars(label: str):
    """A rich progress display on stderr (silent on ranks other than 0)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn(f"[bold]{label}[/]"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.description}"), TimeElapsedColumn(), console=err, transient=False,
                    disable=rank() != 0)


def job_bars(bar) -> Callable[[dict], None]:
    """A callback drawing one bar per `job` of events {"job", "done", "total", "note"}."""
    jobs = {}

    def on_event(ev):
        if ev["job"] not in jobs:
            jobs[ev["job"]] = bar.add_task(ev["job"], total=ev.get("total"))
        bar.update(jobs[ev["job"]], completed=ev["done"], total=ev.get("total"),
                   description=ev.get("note") or ev["job"])

    return on_event


def done_progress(bar, label: str, describe: Callable[[dict], str]) -> Callable[[dict], None]:
    """A callback for events {"done", "total", ...}: one bar of `label`, its text `describe(event)`."""
    job = bar.add_task(label, total=None)

    def on_event(ev):
        bar.update(job, completed=ev["done"], total=ev["total"], description=describe(ev))

    return on_event


def fit_progress(bar, label: str):
    """A callback for the rows of a training run (`demojepa.train.loop.fit`)."""
    if rank() != 0:
        return None
    job = bar.add_task(label, total=None)

    def on_row(row):
        bar.update(job, completed=row["step"], total=row["total"],
                   description=f"loss {row['loss']:.4f}  {row['samples_per_s']:.0f} samples/s")

    return on_row


def training_progress(bar, steps: int, label: str):
    """A callback for train-then-process jobs (alignment): training steps, then `label` items."""
    job = bar.add_task("train", total=steps)

    def on_event(ev):
        if ev["phase"] == "train":
            bar.update(job, completed=ev["step"], total=ev["steps"],
                       description=f"train {ev.get('task', '')} loss {ev['loss']:.3f}")
        else:
            bar.update(job, completed=ev["done"], total=ev["total"], description=label)

    return on_event


def parse_sets(overrides: list[str], form: str) -> dict[str, str]:
    """`--set key=value` options as {key: raw value string}; a malformed one fails naming `form`."""
    pairs = {}
    for o in overrides:
        if "=" not in o:
            fail(f"--set expects {form}, got {o!r}")
        k, v = o.split("=", 1)
        pairs[k.strip()] = v.strip()
    return pairs


def yaml_sets(overrides: list[str]) -> dict:
    """`--set section.field=value` options with their values parsed as YAML."""
    import yaml

    return {k: yaml.safe_load(v) for k, v in parse_sets(overrides, "section.field=value").items()}


def model_config(config: str, overrides: list[str]):
    """A preset / YAML config plus `--set section.field=value` overrides."""
    from demojepa.config import ConfigError, load_config

    try:
        cfg = load_config(config, yaml_sets(overrides))
    except ConfigError as e:
        fail(str(e))
    if cfg.plan.bf16:
        from demojepa.cem import bf16_pays

        if not bf16_pays("cpu"):
            err.print("plan.bf16: this CPU has no bfloat16 kernels (AVX-512 / AMX), where autocast is ~7x slower "
                      "than float32; the planner runs in float32", highlight=False)
    return cfg


def check_writable(path: Path) -> None:
    """An output path whose nearest existing parent is a writable directory (else ValueError)."""
    parent = path.resolve().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise ValueError(f"output path {path} is not writable")


def check_ray(address: Optional[str]) -> None:
    """An unreachable Ray address fails in seconds with its name (ray.init would retry for minutes)."""
    if address in (None, "local", "auto"):
        return
    import socket

    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        socket.create_connection((host or "localhost", int(port or 6379)), timeout=3).close()
    except (OSError, ValueError) as e:
        fail(f"cannot reach the Ray cluster at {address!r} ({e}); start it (`ray start --head`) or use --ray local")


def square_camera(size: int):
    """The square camera of `--size` (a clear error for a size the renderer refuses)."""
    from pipelines.camera import CameraSpec

    try:
        return CameraSpec(width=size, height=size)
    except ValueError as e:
        fail(str(e))


def data_camera(path: Optional[Path]):
    """The camera of a data config (`--camera configs/data/....yaml`), or None without one (a clear
    error for a missing or invalid file)."""
    if path is None:
        return None
    from pipelines.generate import load_config

    try:
        return load_config(str(path)).camera
    except (ValueError, OSError) as e:
        fail(str(e))
