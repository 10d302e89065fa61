"""`djepa data align`: pair the episodes of two stores (same tasks, recorded independently) with GTCC.

Trains the aligner on both stores' episodes (frames, and their recorded tool state as a training
target of the tool-state head), or loads `model`; embeds every episode from its frames, and for every
(source episode, target episode) of a task aligns them with monotone DTW, writing a pairs store
(`pipelines.pairs`, method `gtcc`): `frame_map` target -> source, `confidence` per target frame, and
`progress` (0 -> 1) of each target frame. A rerun with the same settings skips pairs already written.
"""

from __future__ import annotations

import time
from collections import defaultdict

import numpy as np

from alignment.dtw import align_embedded
from alignment.frames import load_episodes, to_tensor
from alignment.model import AlignerConfig
from alignment.train import fit_aligners, load_aligners, model_for, save_aligners
from pipelines.pairs import append_pair, pairs_attrs
from pipelines.store import EpisodeStore

MIN_TRAIN_EPISODES = 2  # per store, to train a model (a loaded model needs one)


def check_stores(src: str, tgt: str, need_training: bool) -> tuple[EpisodeStore, EpisodeStore, list[str]]:
    s, t = EpisodeStore.open(src, mode="r"), EpisodeStore.open(tgt, mode="r")
    for name, st in (("source", s), ("target", t)):
        if st.attrs.get("kind") == "pairs":
            raise ValueError(f"the {name} store {st.path} is a pairs store; pass episode stores")
    if float(s.attrs["fps"]) != float(t.attrs["fps"]):
        raise ValueError(f"the stores were recorded at different frame rates ({s.attrs['fps']} vs {t.attrs['fps']} "
                         "fps); re-import one of them at the other's rate")
    st, tt = set(s.meta_table()["task"].tolist()), set(t.meta_table()["task"].tolist())
    tasks = sorted(st & tt)
    if not tasks:
        raise ValueError(f"the stores share no task (source: {sorted(st)}, target: {sorted(tt)})")
    if need_training and min(s.n_episodes, t.n_episodes) < MIN_TRAIN_EPISODES:
        raise ValueError(f"training the aligner needs at least {MIN_TRAIN_EPISODES} episodes per store "
                         f"(source {s.n_episodes}, target {t.n_episodes}); pass --model to use a trained one")
    return s, t, tasks


def align_stores(src: str, tgt: str, out: str, *, cfg: AlignerConfig | None = None, model_path: str | None = None,
                 save_model: str | None = None, steps: int = 1000, seed: int = 0, overwrite: bool = False,
                 alignment: dict | None = None, progress=None) -> dict:
    """Pairs store `out` of every (source, target) episode pair of each shared task; with `model_path`,
    `alignment` {field: value} may change the alignment-only settings (`ALIGNMENT_FIELDS`)."""
    t0 = time.perf_counter()
    s, t, tasks = check_stores(src, tgt, need_training=model_path is None)
    if model_path:
        models = load_aligners(model_path, alignment)
        cfg = next(iter(models.values())).cfg
    else:
        cfg = cfg or AlignerConfig()
    src_eps = load_episodes(src, cfg.size, tasks=set(tasks))
    tgt_eps = load_episodes(tgt, cfg.size, tasks=set(tasks))
    if not model_path:
        models = fit_aligners(src_eps, tgt_eps, cfg, steps=steps, seed=seed,
                              progress=lambda ev: progress and progress({"phase": "train", **ev}))
        if save_model:
            save_aligners(models, save_model)
    emb = {}
    for e in src_eps + tgt_eps:
        emb[(e.store, e.index)] = model_for(models, e.task).embed(to_tensor(e.frames))
    config = {"aligner": cfg.to_dict(), "steps": steps, "seed": seed, "model": model_path or "trained"}
    pairs = EpisodeStore.create(out, pairs_attrs(out, method="gtcc", source_store=src, target_store=tgt,
                                                 source_robot=s.attrs["robot"], target_robot=t.attrs["robot"],
                                                 fps=t.attrs["fps"], config=config, camera=t.attrs.get("camera")),
                                overwrite=overwrite)
    tmeta = t.meta_table()
    done = set()
    if pairs.n_episodes:
        m = pairs.meta_table()
        done = set(zip(m["source_episode"].tolist(), m["target_episode"].tolist()))
    conf_by_task, written = defaultdict(list), 0
    total = sum(1 for a in tgt_eps for b in src_eps if a.task == b.task)
    try:
        for te in tgt_eps:
            et = emb[(tgt, te.index)]
            for se in (e for e in src_eps if e.task == te.task):
                if (se.index, te.index) in done:
                    continue
                fmap, conf, cost = align_embedded(et, emb[(src, se.index)], cfg)
                append_pair(pairs, task=te.task, variation=int(tmeta["variation"][te.index]),
                            seed=int(tmeta["seed"][te.index]), source_episode=se.index, target_episode=te.index,
                            frame_map=fmap, confidence=conf, extra_data={"progress": et.progress},
                            mean_confidence=float(conf.mean()), dtw_cost=cost)
                conf_by_task[te.task].append(float(conf.mean()))
                written += 1
                if progress:
                    progress({"phase": "align", "done": written, "total": total})
    finally:
        pairs.close()
    return {"pairs_store": out, "pairs_written": written, "pairs_existing": len(done), "tasks": tasks,
            "mean_confidence": {k: float(np.mean(v)) for k, v in conf_by_task.items()},
            "models": sorted(models),
            "wall_s": time.perf_counter() - t0}
