"""Checkpoints: safetensors for tensors, a small JSON for config and metadata, written atomically.

Two kinds of file set:

- **Training checkpoints** `<run>/checkpoints/step_<N>/` = `model.safetensors` (every tensor of
  the objective: trained weights, EMA target, buffers), `train_state.safetensors` (optimiser
  moments, torch RNG state) and `meta.json` (config, step, data position, optimiser hyper-
  parameters, numpy / Python RNG). A directory is written under a temporary name and renamed into
  place, so a killed job leaves either the whole checkpoint or none; the latest complete one wins.
- **Exported models** `<run>/<name>.safetensors` + `<name>.json` (what later stages load: the frozen
  encoder, the world model). The JSON is written last and names the step that the safetensors
  header also records; a pair that disagrees (killed between the two writes) is refused.
"""

from __future__ import annotations

import json
import os
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

MODEL_FORMAT = "djepa-model"


class CheckpointError(ValueError):
    """A checkpoint is missing, incomplete or of another architecture; the message says which."""


def _write_json(path: Path, obj: dict) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, sort_keys=True))
    os.replace(tmp, path)


def _contiguous(tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.detach().to("cpu").contiguous() for k, v in tensors.items()}


# ------------------------------------------------------------------------------- training checkpoints
def optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"optim/{pid}/{k}"] = v
            else:
                scalars[f"{pid}/{k}"] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def load_optimizer(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    state: dict[int, dict] = {}
    for key, v in tensors.items():
        if key.startswith("optim/"):
            _, pid, k = key.split("/", 2)
            state.setdefault(int(pid), {})[k] = v
    for key, v in meta["scalars"].items():
        pid, k = key.split("/", 1)
        state.setdefault(int(pid), {})[k] = v
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def rng_state() -> tuple[dict[str, torch.Tensor], dict]:
    np_state = np.random.get_state()
    py = random.getstate()
    return ({"rng/torch": torch.get_rng_state()},
            {"numpy": [np_state[0], np_state[1].tolist(), *np_state[2:]], "python": [py[0], list(py[1]), py[2]]})


def set_rng_state(tensors: dict[str, torch.Tensor], meta: dict) -> None:
    torch.set_rng_state(tensors["rng/torch"])
    n = meta["numpy"]
    np.random.set_state((n[0], np.array(n[1], dtype=np.uint32), *n[2:]))
    p = meta["python"]
    random.setstate((p[0], tuple(p[1]), p[2]))


def save_checkpoint(run_dir: str | Path, step: int, model: dict[str, torch.Tensor],
                    train: dict[str, torch.Tensor], meta: dict, keep: int = 2) -> Path:
    root = Path(run_dir) / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"step_{step:08d}"
    tmp = root / f".tmp_step_{step:08d}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    save_file(_contiguous(model), str(tmp / "model.safetensors"), metadata={"step": str(step)})
    save_file(_contiguous(train), str(tmp / "train_state.safetensors"), metadata={"step": str(step)})
    (tmp / "meta.json").write_text(json.dumps({**meta, "step": step}, indent=1, sort_keys=True))
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    for old in sorted(root.glob("step_*"))[:-keep] if keep > 0 else []:
        shutil.rmtree(old, ignore_errors=True)
    return final


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The newest complete training checkpoint of a run, or None."""
    done = [p for p in sorted((Path(run_dir) / "checkpoints").glob("step_*")) if (p / "meta.json").exists()]
    return done[-1] if done else None


def load_checkpoint(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor], dict]:
    return (load_file(str(path / "model.safetensors")), load_file(str(path / "train_state.safetensors")),
            json.loads((path / "meta.json").read_text()))


# ------------------------------------------------------------------------------- exported models
def save_model(path_stem: str | Path, tensors: dict[str, torch.Tensor], meta: dict) -> Path:
    """Write `<stem>.safetensors` then `<stem>.json` (the commit) atomically."""
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    step = int(meta.get("step", 0))
    tmp = stem.with_name(stem.name + ".safetensors.tmp")
    save_file(_contiguous(tensors), str(tmp), metadata={"step": str(step), "kind": str(meta["kind"])})
    os.replace(tmp, stem.with_suffix(".safetensors"))
    _write_json(stem.with_suffix(".json"), {"format": MODEL_FORMAT, **meta, "step": step})
    return stem.with_suffix(".safetensors")


_TRAINED_BY = {"encoder": "encoder", "world_model": "stage0", "dreamer": "stage1", "policy": "dp` or `djepa train demo-dp"}  # kind -> `djepa train` command


def resolve_model(path: str | Path, kind: str) -> Path:
    """A run directory, `<stem>.safetensors` or `<stem>.json` -> the stem of a `kind` model."""
    p = Path(path)
    if p.is_dir():
        p = p / kind
    elif p.suffix in (".safetensors", ".json"):
        p = p.with_suffix("")
    if not p.with_suffix(".json").exists():
        raise CheckpointError(f"no {kind} model at {path} (expected {p.with_suffix('.json')} and "
                              f"{p.with_suffix('.safetensors')}; train one with `djepa train "
                              f"{_TRAINED_BY.get(kind, 'stage0')}`)")
    return p


def load_model(path: str | Path, kind: str) -> tuple[dict[str, torch.Tensor], dict]:
    """Tensors and metadata of an exported model; refuses another kind or a torn write."""
    stem = resolve_model(path, kind)
    meta = json.loads(stem.with_suffix(".json").read_text())
    if meta.get("format") != MODEL_FORMAT or meta.get("kind") != kind:
        raise CheckpointError(f"{stem}.json is a {meta.get('kind', 'unknown')!r} model, expected {kind!r}")
    st = stem.with_suffix(".safetensors")
    if not st.exists():
        raise CheckpointError(f"{st} is missing")
    from safetensors import safe_open
    with safe_open(str(st), "pt") as f:
        header_step = (f.metadata() or {}).get("step")
    if header_step != str(meta["step"]):
        raise CheckpointError(f"{st} (step {header_step}) and its JSON (step {meta['step']}) disagree: "
                              f"the export was interrupted; re-export from the run's last checkpoint")
    return load_file(str(st)), meta


def check_architecture(expected: dict[str, Any], found: dict[str, Any], what: str) -> None:
    """Compare two config sections; raise naming every field that differs."""
    diffs = [f"{k}: {found.get(k)!r} in the checkpoint, {v!r} expected" for k, v in expected.items()
             if found.get(k) != v]
    if diffs:
        raise CheckpointError(f"{what} is of another architecture ({'; '.join(diffs)})")


def load_state_strict(module: torch.nn.Module, tensors: dict[str, torch.Tensor], what: str) -> None:
    """`load_state_dict` that reports missing / unexpected names and shape mismatches by name."""
    own = module.state_dict()
    missing = sorted(set(own) - set(tensors))
    unexpected = sorted(set(tensors) - set(own))
    shapes = [f"{k} {tuple(tensors[k].shape)} vs {tuple(own[k].shape)}" for k in own
              if k in tensors and tensors[k].shape != own[k].shape]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"missing {missing[:5]}{' ...' if len(missing) > 5 else ''}")
        if unexpected:
            parts.append(f"unexpected {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}")
        if shapes:
            parts.append(f"shape mismatch {shapes[:5]}")
        raise CheckpointError(f"{what} does not match the model: " + "; ".join(parts))
    module.load_state_dict(tensors)
