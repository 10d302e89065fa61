"""The tasks: a registry of tasks by name.

Every module of this package except the helpers (`HELPERS`) defines tasks and registers them with
`@register`; the first look-up imports them all, then the user's tasks:

- task files named in the environment variable `DJEPA_TASKS` (paths of .py files, or importable
  module names, separated by `os.pathsep`): worker processes inherit it, so every stage sees the
  same tasks (`add_task_module` loads one and adds it there);
- modules of installed packages that declare the entry point group `demojepa.tasks`
  (`[project.entry-points."demojepa.tasks"] my_task = "my_package.my_task"`).

A user's task is one file: a `Task` subclass with `@register` (README "Add a task").
"""

from __future__ import annotations

import os

TASKS: dict = {}
HELPERS = frozenset({"base", "common"})  # modules of this package that register no task
USER_TASKS_ENV = "DJEPA_TASKS"
ENTRY_POINTS = "demojepa.tasks"
_loaded = False
_user_modules: dict[str, list[str]] = {}   # task file or module -> the task names it registered


def register(cls):
    """Class decorator: add a task class to the registry under `cls.name`."""
    if not getattr(cls, "name", ""):
        raise ValueError(f"task class {cls.__name__} has no `name`")
    if cls.name in TASKS and type(TASKS[cls.name]) is not cls:
        raise ValueError(f"task {cls.name!r} is registered twice ({type(TASKS[cls.name]).__module__} and "
                         f"{cls.__module__})")
    TASKS[cls.name] = cls()
    return cls


def load_task_module(spec: str) -> list[str]:
    """Import a user's task file (a path ending in .py) or module (a dotted name), once; the names of
    the tasks it registered. A ValueError names a missing file, a module that fails to import and
    one that registers no task."""
    import importlib
    import importlib.util

    _load_all()
    key = str(os.path.abspath(spec)) if spec.endswith(".py") else spec
    if key in _user_modules:
        return _user_modules[key]
    before = set(TASKS)
    try:
        if spec.endswith(".py"):
            if not os.path.isfile(spec):
                raise ValueError(f"task module {spec}: no such file")
            name = f"djepa_user_tasks.m{len(_user_modules)}_{os.path.splitext(os.path.basename(spec))[0]}"
            loader_spec = importlib.util.spec_from_file_location(name, spec)
            module = importlib.util.module_from_spec(loader_spec)
            loader_spec.loader.exec_module(module)
        else:
            importlib.import_module(spec)
    except ValueError:
        raise
    except Exception as e:  # noqa: BLE001 - any error in the user's file is reported, in one line
        raise ValueError(f"task module {spec}: {type(e).__name__}: {e}") from None
    added = sorted(set(TASKS) - before)
    if not added:
        raise ValueError(f"task module {spec} registers no task (decorate a Task subclass with "
                         f"@pipelines.tasks.register)")
    for n in added:
        TASKS[n].origin = f"user: {spec}"
    _user_modules[key] = added
    return added


def add_task_module(spec: str) -> list[str]:
    """`load_task_module`, and name it in `DJEPA_TASKS` so that worker processes load it too."""
    names = load_task_module(spec)
    parts = [p for p in os.environ.get(USER_TASKS_ENV, "").split(os.pathsep) if p]
    if spec not in parts:
        os.environ[USER_TASKS_ENV] = os.pathsep.join([*parts, spec])
    return names


def _load_user_tasks() -> None:
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINTS):
        load_task_module(ep.value.split(":")[0])
    for spec in os.environ.get(USER_TASKS_ENV, "").split(os.pathsep):
        if spec:
            load_task_module(spec)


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
    _load_user_tasks()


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
