"""`djepa train xskill`: XSkill's two phases on our pairs store (issue 19; models in `demojepa.xskill`).

1. Skill discovery (`run_dir/skill_discovery`, resumable): the skill encoder and prototypes on the videos of
   both arms -- every training pair's target and source episode of `split.stage1_tasks` (the tasks
   whose paired videos stage I sees), no frame map, no actions.
2. Skill transfer (`run_dir`, `demojepa.train.policy`): the frozen skill encoder labels every target
   frame with its clip's skill `z_t` and every target demo with its snapshot; the Diffusion Policy
   (conditioned on `z_t`) and the alignment transformer (snapshot + current frame -> `z_t`) train
   jointly on the target demos of `split.stage2_tasks`, as DP does.

The run ends with `skills.*` (encoder + prototypes), `aligner.*`, `policy.*`, `encoder.*`.
"""

from __future__ import annotations

from pathlib import Path

import torch

from demojepa.config import DemoJepaConfig
from demojepa.data import DataError
from demojepa.latents import PairLatents, pool_grid
from demojepa.train.loop import fit
from demojepa.xskill import SkillClips, SkillModel, SkillObjective, XSkillAdapter


def _episodes(latents: PairLatents, ids: list[int], tasks) -> list[tuple[int, int, int]]:
    """(first row in the stacked target + source rows, length, embodiment 0 target / 1 source) of
    both sides of the pairs `ids` of `tasks` (all when empty)."""
    n_t = len(latents.h_t)
    out = []
    for i in ids:
        if not tasks or latents.tasks[i] in tasks:
            t0, s0, fm = latents.pairs[i]
            out += [(t0, len(fm), 0), (n_t + s0, latents.source_length(i), 1)]
    return out


def agreement(model: SkillModel, latents: PairLatents, ids: list[int], pool: int) -> dict:
    """How shared the skills are across the arms, on held-out pairs (the frame map used only here):
    the fraction of target frames whose clip's nearest prototype is that of the matched source
    frame's clip, against chance (the two arms' prototype marginals)."""
    hits, total, pt, ps = 0, 0, 0, 0
    K = model.cfg.prototypes
    with torch.no_grad():
        for i in ids:
            t0, s0, fm = latents.pairs[i]
            L = len(fm)
            ls = latents.source_length(i)
            kt = model.prototypes(model.clip_skills(pool_grid(latents.h_t[t0:t0 + L], pool))).argmax(-1)
            ks = model.prototypes(model.clip_skills(pool_grid(latents.h_s[s0:s0 + ls], pool))).argmax(-1)
            hits += int((kt == ks[torch.as_tensor(fm, dtype=torch.long)]).sum())
            total += L
            pt = pt + torch.bincount(kt, minlength=K)
            ps = ps + torch.bincount(ks[torch.as_tensor(fm, dtype=torch.long)], minlength=K)
    if not total:
        return {}
    chance = float((pt / pt.sum() * ps / ps.sum()).sum())
    return {"prototype_agreement": hits / total, "prototype_agreement_chance": chance,
            "prototypes_used": int(((pt + ps) > 0).sum())}


def prepare_xskill(latents: PairLatents, encoder, cfg: DemoJepaConfig, run_dir: Path, *, device=None,
                   max_steps=None, progress=None):
    """Skill discovery (resumed in `run_dir/skill_discovery`); (adapter, its FitResult), adapter None while
    unfinished."""
    if cfg.policy.vision != "latents":
        raise DataError("XSkill's skills live on the encoder's latents: policy.vision must be latents")
    c = cfg.xskill
    g = encoder.cfg.img_size // encoder.cfg.patch_size
    if g % c.pool:
        raise DataError(f"xskill.pool {c.pool} must divide the encoder's {g}x{g} patch grid")
    tasks = cfg.split.stage1_tasks
    pooled = torch.cat([pool_grid(latents.h_t, c.pool), pool_grid(latents.h_s, c.pool)])
    train_eps, val_eps = _episodes(latents, latents.train, tasks), _episodes(latents, latents.val, tasks)
    if not train_eps:
        raise DataError(f"no videos for skill discovery: no training pair of split.stage1_tasks {list(tasks)}")
    model = SkillModel(c, encoder.cfg)
    config = {**cfg.to_dict(), "stage": "xskill-skills"}
    result = fit(SkillObjective(model), SkillClips(pooled, train_eps, c), c.optim, cfg.run, run_dir / "skill_discovery", config,
                 val_dataset=SkillClips(pooled, val_eps, c) if val_eps else None, device=device,
                 max_steps=max_steps, progress=progress)
    if result.steps < result.total_steps:
        return None, result
    model = model.cpu().eval().requires_grad_(False)
    val_ids = [i for i in latents.val if not tasks or latents.tasks[i] in tasks]
    result.val.update(agreement(model, latents, val_ids, c.pool))
    meta = {"step": result.steps, "validation": result.val}
    return XSkillAdapter(model, cfg.xskill, encoder.cfg, meta), result
