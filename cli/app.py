"""The `djepa` command line: a thin typer app over the library. Each command parses its options,
calls one library function and prints; the groups live beside this file (`data`, `train`,
`evaluate`), what they share in `common`.

Every command that produces figures takes `--json` and then prints one JSON object on stdout
(progress goes to stderr). Errors in the user's input exit with status 2 and one clear line.
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import typer  # noqa: E402
from rich.table import Table  # noqa: E402

from cli.common import emit_json, fail, job_bars, out, progress_bars  # noqa: E402
from cli.data import data_app  # noqa: E402
from cli.evaluate import eval_app  # noqa: E402
from cli.train import train_app  # noqa: E402

app = typer.Typer(
    help="Demo-JEPA toolkit: paired cross-embodiment robot datasets, and one-shot imitation by latent planning.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.add_typer(data_app, name="data")
app.add_typer(train_app, name="train")
app.add_typer(eval_app, name="eval")


@app.command()
def robots(as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table.")):
    """List the robot arms: DoF, gripper, source (robosuite, or the spec file of a user arm from
    DJEPA_ROBOTS / the demojepa.robots entry points) and notes (what an arm cannot do); robosuite's
    single-arm robots that do not work here are listed last (`supported` false), with the reason."""
    from pipelines.robots import NOT_SUPPORTED, all_robots

    try:
        rows = [r.describe() | {"supported": True} for r in all_robots().values()]
    except ValueError as e:
        fail(str(e))
    rows += [row | {"supported": False} for row in NOT_SUPPORTED.values()]
    if as_json:
        return emit_json(rows)
    table = Table("robot", "dof", "gripper", "source", "notes")
    for r in rows:
        name = r["name"] if r["supported"] else f"{r['name']} (not supported)"
        table.add_row(name, str(r["dof"]), r["gripper"], r["source"], "below" if r["notes"] else "")
    out.print(table)
    for r in rows:
        if r["notes"]:
            out.print(f"[bold]{r['name']}[/bold]: {r['notes']}", highlight=False)


@app.command()
def tasks(as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table.")):
    """List the tasks with their variations and success conditions."""
    from pipelines.tasks import all_tasks

    try:
        rows = [t.describe() for t in all_tasks().values()]
    except ValueError as e:   # a user task file (DJEPA_TASKS) that is missing or broken
        fail(str(e))
    if as_json:
        return emit_json(rows)
    table = Table("task", "origin", "variations", "success when")
    for r in rows:
        table.add_row(r["name"], r["origin"], str(r["variations"]), r["success"])
    out.print(table)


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
    from demojepa.quickstart import run_quickstart
    from pipelines.store import StoreError

    try:
        with progress_bars("quickstart") as bar:
            result = run_quickstart(out_dir, episodes=episodes, workers=workers, source=source, train=train,
                                    align=align, progress=job_bars(bar))
    except (StoreError, ValueError, OSError) as e:
        fail(str(e))
    emit_json(result)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
