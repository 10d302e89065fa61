"""`djepa data align-eval`: alignment error against ground truth, with two baselines in the same run.

Ground truth comes from retargeted pairs (exact maps: source frame k is target frame k). Each source
episode is re-timed by a random monotone warp with pauses (`warps.random_warp`), so the true map of
the warped source is known. The aligner is trained on the two stores' (unwarped, unlabelled)
episodes, then every (target, warped source) pair is aligned by

* **gtcc**: DTW on the aligner's embeddings and progress estimates;
* **uniform**: time normalisation, target k -> round(k (M - 1) / (N - 1));
* **pixel_dtw**: DTW on raw 16 x 16 grey-level frames (the same DTW, step penalty included);

and scored with `metrics`: mean absolute frame error (original time, frames at the store's fps),
fraction within one frame, Kendall's tau of the nearest-neighbour sequence and progress error.

With `holdout` > 0 a seeded fraction of each task's pairs is held out: the aligner trains on the
other pairs' episodes only and is scored on the held-out ones (demos it never saw); with 0 it is
trained on every episode it then aligns, as `djepa data align` does. `save_model` keeps the trained
aligner; a saved one (`model_path`) can be re-scored with other `alignment` settings (DTW costs,
context) without retraining.
"""

from __future__ import annotations

import time
from collections import defaultdict

import numpy as np

from alignment import metrics
from alignment.dtw import align, align_embedded, pairwise_sq_dist, progress as arc_progress
from alignment.frames import load_episodes, to_tensor
from alignment.model import AlignerConfig
from alignment.train import fit_aligners, load_aligners, model_for, save_aligners
from alignment.warps import random_warp
from pipelines.interop.common import resize_frames
from pipelines.pairs import open_pairs

METHODS = ("gtcc", "uniform", "pixel_dtw")


def _pixels(frames: np.ndarray) -> np.ndarray:
    small = resize_frames(frames, 16).astype(np.float32).mean(-1) / 255.0
    return small.reshape(len(frames), -1)


def _nn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return pairwise_sq_dist(a, b).argmin(1)


def held_out_pairs(tasks: list[str], fraction: float, seed: int) -> set[int]:
    """Indices of the pairs held out from training: round(fraction * n) of each task's n pairs (at
    least one when fraction > 0, at most n - 2 so that each arm keeps two training episodes)."""
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"holdout must be in [0, 1), got {fraction}")
    rng = np.random.default_rng(seed)
    out: set[int] = set()
    for task in sorted(set(tasks)):
        idx = [i for i, t in enumerate(tasks) if t == task]
        k = 0 if fraction == 0 else min(max(1, round(fraction * len(idx))), len(idx) - 2)
        if fraction > 0 and k < 1:
            raise ValueError(f"task {task!r} has {len(idx)} pairs: holding any out leaves fewer than two "
                             "training episodes per arm; add episodes or use --holdout 0")
        out.update(int(i) for i in rng.choice(idx, size=k, replace=False))
    return out


def align_eval(pairs_path: str, *, cfg: AlignerConfig | None = None, model_path: str | None = None,
               steps: int = 1000, warps: int = 1, seed: int = 0, tasks: list[str] | None = None,
               holdout: float = 0.0, save_model: str | None = None, alignment: dict | None = None,
               progress=None) -> dict:
    t0 = time.perf_counter()
    p = open_pairs(pairs_path)
    if p.store.attrs.get("method") != "retarget":
        raise ValueError(f"{pairs_path} was made by {p.store.attrs.get('method')!r}; align-eval needs exact "
                         "(retargeted) pairs as ground truth")
    src_path, tgt_path = p.source.path, p.target.path
    if model_path:
        models = load_aligners(model_path, alignment)
        cfg = next(iter(models.values())).cfg
    else:
        cfg = cfg or AlignerConfig()
    only = set(tasks) if tasks else None
    if only:   # a filter that selects nothing is a mistake, not an empty concatenation deep inside
        have = {str(t) for t in p.store.meta_table()["task"].tolist()}
        if only - have:
            raise ValueError(f"{pairs_path} has no pairs of task(s) {sorted(only - have)}; its tasks: "
                             f"{', '.join(sorted(have))}")
    src = {e.index: e for e in load_episodes(src_path, cfg.size, tasks=only)}
    tgt = {e.index: e for e in load_episodes(tgt_path, cfg.size, tasks=only)}
    pairs = [p.pair(i) for i in range(p.n_pairs)]
    chosen = [i for i, pair in enumerate(pairs) if only is None or pair["task"] in only]
    held = held_out_pairs([pairs[i]["task"] for i in chosen], holdout, seed)
    held = {chosen[k] for k in held}
    evaluated = [i for i in chosen if not held or i in held]
    if not model_path:
        train_src = [src[pairs[i]["source_episode"]] for i in chosen if i not in held]
        train_tgt = [tgt[pairs[i]["target_episode"]] for i in chosen if i not in held]
        models = fit_aligners(train_src, train_tgt, cfg, steps=steps, seed=seed,
                              progress=lambda ev: progress and progress({"phase": "train", **ev}))
        if save_model:
            save_aligners(models, save_model)
    rng = np.random.default_rng(seed)
    acc = {m: defaultdict(lambda: ([], [], [])) for m in METHODS}
    for done, i in enumerate(evaluated):
        pair = pairs[i]
        s, t = src[pair["source_episode"]], tgt[pair["target_episode"]]
        if not np.array_equal(pair["frame_map"], np.arange(len(t.frames))):
            raise ValueError(f"pair {i} is not frame-exact; align-eval needs retargeted pairs")
        model = model_for(models, t.task)
        et = model.embed(to_tensor(t.frames))
        es_full = model.embed(to_tensor(s.frames))
        pt, ps_full = _pixels(t.frames), _pixels(s.frames)
        for _ in range(warps):
            w = random_warp(len(s.frames), rng)
            n, m = len(t.frames), len(w)
            es, ps = es_full[w], ps_full[w]
            fmap, _, _ = align_embedded(et, es, cfg)
            uniform = np.round(np.arange(n) * (m - 1) / max(n - 1, 1)).astype(int)
            pred = {"gtcc": (fmap, _nn(et.z, es.z), es.progress),
                    "uniform": (uniform, uniform, np.arange(m) / max(m - 1, 1)),
                    "pixel_dtw": (align(pt, ps, step_penalty=cfg.step_penalty)[0], _nn(pt, ps), arc_progress(ps))}
            for method, (fm, nn, prog) in pred.items():
                e, tau, pe = acc[method][t.task]
                e.append(metrics.frame_errors(fm, w))
                tau.append(metrics.kendall_tau(nn, w))
                pe.append(metrics.progress_error(prog, w, n))
        if progress:
            progress({"phase": "eval", "done": done + 1, "total": len(evaluated)})
    table = {m: {task: metrics.summarize(*v) for task, v in sorted(acc[m].items())} for m in METHODS}
    overall = {m: metrics.summarize(*[sum((v[k] for v in acc[m].values()), []) for k in range(3)]) for m in METHODS}
    g, u, px = (overall[m]["mean_frame_error"] for m in METHODS)
    goals = {"gtcc_error_le_1_frame": g <= 1.0, "gtcc_2x_better_than_uniform": g * 2 <= u,
             "gtcc_better_than_pixel_dtw": g < px, "kendall_tau_ge_0.95": overall["gtcc"]["kendall_tau"] >= 0.95}
    return {"pairs": pairs_path, "fps": p.store.attrs.get("fps"), "warps_per_pair": warps, "holdout": holdout,
            "pairs_evaluated": len(evaluated), "pairs_trained_on": len(chosen) - len(held) if not model_path else None,
            "per_task": table,
            "overall": overall, "goals": goals, "config": cfg.to_dict(), "steps": steps,
            "wall_s": time.perf_counter() - t0}
