"""The training loop every stage shares: plain, visible, resumable.

`fit(objective, dataset, ...)` runs AdamW (no weight decay on biases and norms) with linear warm-up
then cosine decay, gradient clipping, bf16 autocast on CUDA, and data parallelism over `torchrun`
processes (DistributedDataParallel; one process without torchrun, CPU included). Every
`ckpt_every` steps and at the end it writes a training checkpoint (`demojepa.checkpoint`); a run
started again in the same directory resumes from the latest one exactly: weights, optimiser
moments, learning-rate position (a function of the step), data position (epoch, batch of a seeded
per-epoch permutation), RNG states. Per-step randomness (masks) comes from a generator seeded by
the step, so a resumed run draws what the uninterrupted one would have. Logs: `metrics.csv`
(truncated to the resumed step, so no duplicate rows) and TensorBoard under `tb/`.

An *objective* is any object with
  `module` (nn.Module holding every tensor to checkpoint), `trainable()` (the parameters to optimise),
  `loss(batch, g) -> (loss, {name: float})`, and optionally `after_step(progress)` (EMA updates),
  `validate(batch, g) -> {name: float}` and `clip_groups() -> {name: [parameters]}` (parameter groups
  whose gradients are clipped each on its own to `grad_clip`, logged as `grad_norm` for the first and
  `grad_norm_<name>` for the others; default: one group, every trainable parameter).
"""

from __future__ import annotations

import csv
import math
import os
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, Dataset

from demojepa.checkpoint import (CheckpointError, latest_checkpoint, load_checkpoint, load_optimizer,
                                 load_state_strict, optimizer_tensors, rng_state, save_checkpoint, set_rng_state)
from demojepa.config import OptimConfig, RunConfig, with_new_defaults
from demojepa.data import EpochBatchSampler
from pipelines.locking import locked_directory


@dataclass
class FitResult:
    run_dir: str
    steps: int
    total_steps: int
    resumed_from: int | None
    loss: float
    samples_per_s: float
    wall_s: float
    val: dict = field(default_factory=dict)
    val_initial: dict = field(default_factory=dict)   # validation before the first step (fresh runs)
    history: list[dict] = field(default_factory=list)
    phases: dict = field(default_factory=dict)        # a two-phase run's first phase (XSkill, VPP): its summary

    def summary(self, **extra) -> dict:
        """The `--json` summary of a training command: `extra` (stage, paths) and the run's figures."""
        return {**extra, "run_dir": self.run_dir, "steps": self.steps, "total_steps": self.total_steps,
                "resumed_from": self.resumed_from, "final_loss": self.loss, "samples_per_s": self.samples_per_s,
                "wall_s": self.wall_s, "validation": self.val, "validation_before": self.val_initial,
                "complete": self.steps >= self.total_steps, **({"phases": self.phases} if self.phases else {})}


def schedule(optim: OptimConfig, batches_per_epoch: int) -> tuple[int, int]:
    """(total steps, warm-up steps) of a config whose lengths are in steps or epochs."""
    per = 1 if optim.unit == "steps" else batches_per_epoch
    return max(1, int(math.ceil(optim.total * per))), int(math.ceil(optim.warmup * per))


def lr_at(step: int, optim: OptimConfig, total: int, warmup: int) -> float:
    """Linear warm-up to `lr` over `warmup` steps, then cosine decay to `min_lr` at `total`."""
    if step < warmup:
        return optim.lr * (step + 1) / warmup
    t = (step - warmup) / max(1, total - warmup)
    return optim.min_lr + 0.5 * (optim.lr - optim.min_lr) * (1 + math.cos(math.pi * min(t, 1.0)))


def clip_gradients(groups: dict[str, list[nn.Parameter]], max_norm: float) -> dict[str, torch.Tensor]:
    """Clip each group's gradients to `max_norm` (their global L2 norm; 0: no clipping) on its own, so
    that one group's large gradient does not scale down another's update; the norms before clipping, as
    `grad_norm` (the first group) and `grad_norm_<name>` (the others)."""
    norms = {}
    for i, (name, params) in enumerate(groups.items()):
        key = "grad_norm" if i == 0 else f"grad_norm_{name}"
        norms[key] = torch.nn.utils.clip_grad_norm_(params, max_norm) if max_norm > 0 else torch.tensor(0.0)
    return norms


def make_optimizer(params: list[nn.Parameter], optim: OptimConfig) -> torch.optim.AdamW:
    decay = [p for p in params if p.ndim >= 2]
    no_decay = [p for p in params if p.ndim < 2]
    return torch.optim.AdamW([{"params": decay, "weight_decay": optim.weight_decay},
                              {"params": no_decay, "weight_decay": 0.0}],
                             lr=optim.lr, betas=optim.betas)


class _LossModule(nn.Module):
    """Lets DistributedDataParallel see the objective's forward pass."""

    def __init__(self, objective):
        super().__init__()
        self.net = objective.module
        self._objective = [objective]

    def forward(self, batch, g):
        return self._objective[0].loss(batch, g)


def _distributed() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def seed_everything(seed: int) -> None:
    """Seed torch, numpy and Python before models are built (fixed initialisation)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def is_main_process() -> bool:
    """Rank 0 (or no process group): the process that writes exports."""
    return not dist.is_initialized() or dist.get_rank() == 0


def default_device() -> torch.device:
    if torch.cuda.is_available():
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return torch.device("cpu")


def _to(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}


def _config_diff(a, b, where="") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _config_diff(a.get(k), b.get(k), f"{where}.{k}" if where else k)
        return out
    return [] if a == b else [f"{where}: {a!r} -> {b!r}"]


class _Logs:
    """metrics.csv + TensorBoard, rank 0 only; on resume rows after the resumed step are dropped."""

    def __init__(self, run_dir: Path, resumed_step: int | None, enabled: bool):
        self.enabled = enabled
        self.path = run_dir / "metrics.csv"
        self.fields: list[str] | None = None
        self.tb = None
        if not enabled:
            return
        rows = []
        if resumed_step is not None and self.path.exists():
            with self.path.open() as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= resumed_step]
        elif resumed_step is None and self.path.exists():
            self.path.unlink()
        if rows:
            self.fields = list(rows[0])
            self._rewrite(rows)
        try:
            from torch.utils.tensorboard import SummaryWriter
            self.tb = SummaryWriter(str(run_dir / "tb"), purge_step=(resumed_step + 1) if resumed_step else None)
        except ImportError:  # tensorboard is a dependency; stay usable without it
            self.tb = None

    def write(self, row: dict) -> None:
        if not self.enabled:
            return
        if self.fields is None:
            self.fields = list(row)
        new_fields = [k for k in row if k not in self.fields]
        if new_fields:
            self.fields += new_fields
            if self.path.exists():                 # e.g. the first validation row: widen the header
                with self.path.open() as f:
                    self._rewrite(list(csv.DictReader(f)))
        new = not self.path.exists()
        with self.path.open("a", newline="") as f:
            w = csv.DictWriter(f, self.fields)
            if new:
                w.writeheader()
            w.writerow(row)
        if self.tb is not None:
            for k, v in row.items():
                if k not in ("step", "epoch") and isinstance(v, (int, float)):
                    self.tb.add_scalar(k, v, row["step"])

    def _rewrite(self, rows: list[dict]) -> None:
        with self.path.open("w", newline="") as f:
            w = csv.DictWriter(f, self.fields)
            w.writeheader()
            w.writerows(rows)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def fit(objective, dataset: Dataset, optim: OptimConfig, run: RunConfig, run_dir: str | Path, config: dict, *,
        val_dataset: Dataset | None = None, val_batches: int = 8, workers: int = 0,
        device: torch.device | None = None, max_steps: int | None = None,
        progress: Callable[[dict], None] | None = None) -> FitResult:
    """Train `objective` on `dataset` until the schedule's total steps (or `max_steps`, to stop
    early and resume later). Resumes from the latest checkpoint in `run_dir` when its config equals
    `config`; a different config is an error naming the fields (use a new directory). One run per
    directory: a second process training into `run_dir` is refused (`DirectoryBusy`)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    with locked_directory(run_dir, "run directory", enabled=_distributed()[0] == 0):
        return _fit(objective, dataset, optim, run, run_dir, config, val_dataset=val_dataset,
                    val_batches=val_batches, workers=workers, device=device, max_steps=max_steps,
                    progress=progress)


def _fit(objective, dataset: Dataset, optim: OptimConfig, run: RunConfig, run_dir: Path, config: dict, *,
         val_dataset: Dataset | None, val_batches: int, workers: int, device: torch.device | None,
         max_steps: int | None, progress: Callable[[dict], None] | None) -> FitResult:
    device = device or default_device()
    rank, world = _distributed()
    objective.module.to(device)
    params = objective.trainable()
    opt = make_optimizer(params, optim)
    clip_groups = objective.clip_groups() if hasattr(objective, "clip_groups") else {"": params}
    sampler = EpochBatchSampler(len(dataset), optim.batch_size, run.seed, rank, world)
    total, warmup = schedule(optim, len(sampler))
    step, epoch, batch_pos, resumed = 0, 0, 0, None

    ckpt = latest_checkpoint(run_dir)
    if ckpt is not None:
        model_t, train_t, meta = load_checkpoint(ckpt)
        diff = _config_diff(with_new_defaults(meta["config"]), config)
        if diff:
            raise CheckpointError(f"{run_dir} holds a run with another config ({'; '.join(diff[:6])}); "
                                  f"resume with the same config or use a new run directory")
        load_state_strict(objective.module, {k: v.to(device) for k, v in model_t.items()}, f"checkpoint {ckpt}")
        load_optimizer(opt, train_t, meta["optimizer"])
        set_rng_state(train_t, meta["rng"])
        step, epoch, batch_pos, resumed = meta["step"], meta["epoch"], meta["batch"], meta["step"]
    logs = _Logs(run_dir, resumed, enabled=rank == 0)

    model = _LossModule(objective)
    if world > 1:
        model = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    use_bf16 = run.bf16 and device.type == "cuda"

    def checkpoint():
        if rank != 0:
            return
        t_opt, m_opt = optimizer_tensors(opt)
        t_rng, m_rng = rng_state()
        save_checkpoint(run_dir, step, objective.module.state_dict(), {**t_opt, **t_rng},
                        {"config": config, "epoch": epoch, "batch": batch_pos, "optimizer": m_opt, "rng": m_rng,
                         "total_steps": total}, keep=run.keep_checkpoints)

    def validate() -> dict:
        if val_dataset is None or not len(val_dataset) or not hasattr(objective, "validate"):
            return {}
        objective.module.eval()
        loader = DataLoader(val_dataset, batch_size=optim.batch_size, shuffle=False, num_workers=0,
                            generator=torch.Generator().manual_seed(run.seed))
        sums: dict[str, float] = {}
        n = 0
        with torch.no_grad(), torch.autocast(device.type, dtype=torch.bfloat16, enabled=use_bf16):
            for i, b in enumerate(loader):
                if i >= val_batches:
                    break
                for k, v in objective.validate(_to(b, device), torch.Generator().manual_seed(run.seed + i)).items():
                    sums[k] = sums.get(k, 0.0) + v
                n += 1
        objective.module.train()
        return {f"val_{k}": v / n for k, v in sums.items()} if n else {}

    stop = total if max_steps is None else min(total, max_steps)
    history: list[dict] = []
    last_loss, t0, samples, last_ckpt = float("nan"), time.perf_counter(), 0, step
    t_log, n_log = time.perf_counter(), 0
    val_initial = validate() if step == 0 and stop > 0 else {}
    objective.module.train()
    while step < stop:
        sampler.set_position(epoch, batch_pos)
        # the loader's own generator: making an iterator would otherwise draw from torch's global RNG,
        # which dropout also draws from, once per epoch in a straight run but also at a resume
        loader = DataLoader(dataset, batch_sampler=sampler, num_workers=workers,
                            generator=torch.Generator().manual_seed(run.seed * 7919 + epoch),
                            pin_memory=device.type == "cuda", persistent_workers=False)
        for b in loader:
            lr = lr_at(step, optim, total, warmup)
            for group in opt.param_groups:
                group["lr"] = lr
            g = torch.Generator().manual_seed(run.seed * 7919 + step)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=use_bf16):
                loss, parts = model(_to(b, device), g)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            grad_norms = clip_gradients(clip_groups, optim.grad_clip)
            opt.step()
            if hasattr(objective, "after_step"):
                objective.after_step((step + 1) / total)
            step += 1
            batch_pos += 1
            n_b = len(next(iter(b.values())))
            samples += n_b * world
            n_log += n_b * world
            last_loss = float(loss.detach())
            if step % run.log_every == 0 or step == stop:
                now = time.perf_counter()
                row = {"step": step, "epoch": epoch, "lr": lr, "loss": last_loss, **parts,
                       **{k: float(v) for k, v in grad_norms.items()}, "samples_per_s": n_log / max(now - t_log, 1e-9)}
                t_log, n_log = now, 0
                if step % run.ckpt_every == 0 or step == stop:
                    row.update(validate())
                history.append(row)
                logs.write(row)
                if progress:
                    progress({**row, "total": total})
            if step % run.ckpt_every == 0 and step != last_ckpt:
                checkpoint()
                last_ckpt = step
            if step >= stop:
                break
        if batch_pos >= len(sampler):
            epoch, batch_pos = epoch + 1, 0
    if step != last_ckpt:
        checkpoint()
    wall = time.perf_counter() - t0
    last = history[-1] if history and history[-1]["step"] == step else {}
    val = {k: v for k, v in last.items() if k.startswith("val_")} or validate()
    logs.close()
    return FitResult(str(run_dir), step, total, resumed, last_loss, samples / max(wall, 1e-9), wall, val,
                     val_initial, history)
