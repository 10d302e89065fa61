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
from demojepa.latents import PairLatents, pool_grid
from demojepa.train.phases import both_arms_videos, fit_first_phase
from demojepa.xskill import SkillClips, SkillModel, SkillObjective, XSkillAdapter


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
    """Skill discovery (resumed in `run_dir/skill_discovery`); (adapter, its FitResult), adapter None
    while unfinished."""
    c = cfg.xskill
    data = both_arms_videos(latents, encoder, cfg, "xskill", c.pool, lambda i, arm: arm)
    model = SkillModel(c, encoder.cfg)
    result = fit_first_phase(SkillObjective(model), SkillClips, data, c, cfg, run_dir, "skill_discovery",
                             "xskill-skills", device=device, max_steps=max_steps, progress=progress)
    if result.steps < result.total_steps:
        return None, result
    model = model.cpu().eval().requires_grad_(False)
    result.val.update(agreement(model, latents, latents.task_ids(cfg.split.stage1_tasks, "split.stage1_tasks")[1],
                                c.pool))
    return XSkillAdapter(model, c, encoder.cfg, {"step": result.steps, "validation": result.val}), result
