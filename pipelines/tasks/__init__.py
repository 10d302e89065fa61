"""The tasks: a registry of the task modules of this package, by task name.

Every module of this package except the helpers (`HELPERS`) defines tasks and registers them with
`@register`; the first look-up imports them all.
"""

from __future__ import annotations

TASKS: dict = {}
HELPERS = frozenset({"base", "common"})  # modules of this package that register no task
_loaded = False


def register(cls):
    """Class decorator: add a task class to the registry under `cls.name`."""
    TASKS[cls.name] = cls()
    return cls


def _load_all() -> None:
    """Import every task module of this package, once (their `@register` decorators fill TASKS)."""
    global _loaded
    if _loaded:
        return
    import importlib
    import pkgutil

    for info in pkgutil.iter_modules(__path__):
        if info.name not in HELPERS:
            importlib.import_module(f"{__name__}.{info.name}")
    _loaded = True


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
