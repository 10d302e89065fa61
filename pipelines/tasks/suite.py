"""Imports every task module of this package so that their `@register` decorators run."""

import importlib
import pkgutil

import pipelines.tasks as _pkg

for _info in pkgutil.iter_modules(_pkg.__path__):
    if _info.name not in {"base", "suite"}:
        importlib.import_module(f"pipelines.tasks.{_info.name}")
