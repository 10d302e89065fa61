"""The task suite: registry of tasks by name."""

from __future__ import annotations

TASKS: dict = {}


def register(cls):
    """Class decorator: add a task class to the registry under `cls.name`."""
    TASKS[cls.name] = cls()
    return cls


def _load_all() -> None:
    from pipelines.tasks import suite  # noqa: F401  (registers the tasks)


def get_task(name: str):
    """Look up a task by name; a `ValueError` lists the valid names otherwise."""
    _load_all()
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(sorted(TASKS))}") from None


def all_tasks() -> dict:
    _load_all()
    return dict(sorted(TASKS.items()))
