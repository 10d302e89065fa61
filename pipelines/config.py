"""One idiom for every settings object of the toolkit, and one loader.

Settings are pydantic models derived from `Config`: typed fields with their ranges declared on the
field, unknown fields refused, errors that name the field, `to_dict()` for what is saved beside a
result. A family picks its strictness with
`model_config` (the training configs are strict and frozen; the data and alignment settings
accept "32" for 32, since they come from the command line). `load_config(cls, path_or_preset,
overrides)` reads any of them from YAML (dotted overrides: `{"stage0.optim.total": 50}`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError


class ConfigError(ValueError):
    """A config file or override is invalid; the message names the field."""


def format_error(err: ValidationError, where: str) -> str:
    """A pydantic error as one line naming each bad field (`encoder.depth: ...`)."""
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"] if not str(p).startswith("function-after"))
        msg = "unknown field" if e["type"] == "extra_forbidden" else e["msg"]
        lines.append(f"{loc or '(config)'}: {msg}")
    return f"{where}: " + "; ".join(lines)


class Config(BaseModel):
    """Base of every settings object (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", validate_default=True)

    def to_dict(self) -> dict:
        return self.model_dump(mode="json")

    @classmethod
    def from_dict(cls, raw: dict, where: str = "config"):
        """Validate a mapping of fields (YAML, JSON) into the model; a ConfigError names the bad fields."""
        if not isinstance(raw, dict):
            raise ConfigError(f"{where}: expected a mapping of {cls.__name__} fields")
        try:
            return cls.model_validate(_lists_to_tuples(raw) if cls.model_config.get("strict") else raw)
        except ValidationError as e:
            raise ConfigError(format_error(e, where)) from None


def _lists_to_tuples(x):
    """YAML lists as tuples (strict models type their sequences as tuples: hashable, frozen)."""
    if isinstance(x, dict):
        return {k: _lists_to_tuples(v) for k, v in x.items()}
    if isinstance(x, list):
        return tuple(_lists_to_tuples(v) for v in x)
    return x


def set_dotted(raw: dict, key: str, value: Any) -> None:
    """raw["a"]["b"] = value for key "a.b" (sections created as needed)."""
    node = raw
    parts = key.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"override {key!r}: {p!r} is not a section")
    node[parts[-1]] = value


def read_yaml(path: str | Path) -> dict:
    """A YAML file's mapping; a ConfigError for a missing, unreadable or non-mapping file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config {path}: no such file")
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({' '.join(str(e).split())})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot be read as a YAML config ({e})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected a mapping of config fields")
    return raw


def load_config(cls: type[Config], name_or_path: str | Path, overrides: dict[str, Any] | None = None,
                presets: dict[str, Path] | None = None):
    """`cls` from a preset name (a key of `presets`) or a YAML file, plus dotted overrides; the file's
    own errors are blamed on the file, the overrides' on `--set`."""
    presets = presets or {}
    if str(name_or_path) in presets:
        path = presets[str(name_or_path)]
    else:
        path = Path(name_or_path)
        if not path.is_file():
            names = f"neither a preset ({', '.join(presets)}) nor a file" if presets else "no such file"
            raise ConfigError(f"config {str(name_or_path)!r} is {names}")
    raw = read_yaml(path)
    cfg = cls.from_dict(raw, str(path))
    if not overrides:
        return cfg
    for k, v in overrides.items():
        set_dotted(raw, k, v)
    return cls.from_dict(raw, f"--set {', '.join(overrides)}")
