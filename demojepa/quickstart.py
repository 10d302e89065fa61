"""The quick start (`djepa quickstart`): the whole pipeline on small built-in defaults, and its report.

A small Panda dataset of three tasks (demos and one play episode each), its replay on another arm
(source store + exact pairs), independent UR5e demos paired with it by GTCC alignment, videos, the
`tiny` encoder, world model (stage 0), Dreamer Predictor (stage 1) and co-training (stage 2),
their evaluations, and closed-loop imitation of the source arm's videos by the Panda. Everything
ends up in OUT (`summary.json`, `report.md`).

Progress goes to one callback, `progress({"job": label, "done": n, "total": m | None, "note": str})`,
one label per piece of work, so that a front end can draw one bar per label.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

from pipelines.json_io import to_jsonable

TASKS = ["pick_and_lift", "push_button", "close_drawer"]
Progress = Callable[[dict], None]


def _quiet(ev: dict) -> None:
    pass


def _fit_events(progress: Progress, job: str) -> Callable[[dict], None]:
    """A training run's rows (`demojepa.train.loop.fit`) as quick-start progress events."""
    return lambda row: progress({"job": job, "done": row["step"], "total": row["total"],
                                 "note": f"loss {row['loss']:.4f}  {row['samples_per_s']:.0f} samples/s"})


def run_quickstart(out_dir: str | Path, *, episodes: int = 2, workers: int = 2, source: str = "sawyer",
                   train: bool = True, align: bool = True, progress: Progress | None = None) -> dict:
    """Run the quick start into `out_dir`; every figure (also written to OUT/summary.json, and OUT/report.md)."""
    from pipelines.generate import GenerateConfig, generate
    from pipelines.retarget.stage import RetargetConfig, retarget
    from pipelines.store import EpisodeStore

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    progress = progress or _quiet
    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = GenerateConfig(robot="panda", tasks=TASKS, episodes=episodes, play=1)   # stage 0 learns from both
    store_path = out_dir / "panda.zarr"
    source_path, pairs_path = out_dir / f"{source}.zarr", out_dir / f"{source}_pairs.zarr"
    total = (episodes + cfg.play) * len(TASKS)
    summary = generate(cfg, str(store_path), workers=workers,
                       progress=lambda ev: progress({"job": "target episodes", "done": ev["written"], "total": total}))
    rt = retarget(RetargetConfig(source=source), str(store_path), str(source_path), str(pairs_path), workers=workers,
                  progress=lambda ev: progress({"job": f"{source} replays", "done": ev["done"], "total": ev["total"]}))
    s = EpisodeStore.open(str(store_path), mode="r")
    result = {"generate": summary.to_dict(), "store": s.summary(), "retarget": rt.to_dict(),
              **_videos(out_dir, s, str(pairs_path), source)}
    if align:
        result["align"] = _align(out_dir, str(store_path), episodes, workers, progress)
    if train:
        result["training"] = _training(out_dir, str(store_path), str(pairs_path), progress)
        result["imitation"] = _imitation(out_dir, str(pairs_path), workers, progress)
    result["wall_s"] = time.perf_counter() - t_start
    (out_dir / "summary.json").write_text(json.dumps(to_jsonable(result), indent=2))
    (out_dir / "report.md").write_text(report(out_dir, result))
    return result


def _videos(out_dir: Path, s, pairs_path: str, source: str) -> dict:
    """An mp4 and a contact sheet of every target episode and of every pair (source | target)."""
    from pipelines.pairs import open_pairs
    from pipelines.video import contact_sheet, side_by_side, write_mp4

    fps = float(s.attrs["fps"])

    def write(stem: Path, frames) -> dict:
        return {"mp4": str(write_mp4(f"{stem}.mp4", frames, fps=fps)), "png": str(contact_sheet(f"{stem}.png", frames))}

    videos = []
    for ep in range(s.n_episodes):
        sl = s.episode_slice(ep)
        videos.append(write(out_dir / f"episode_{ep:03d}", s.frames("rgb", sl.start, sl.stop)))
    pairs = open_pairs(pairs_path)
    pair_videos = [write(out_dir / f"pair_{i:03d}_{source}_panda", side_by_side(*pairs.frames(i)))
                   for i in range(pairs.n_pairs)]
    return {"videos": videos, "pair_videos": pair_videos}


def _align(out_dir: Path, store: str, episodes: int, workers: int, progress: Progress) -> dict:
    """Independent UR5e demos of the same tasks (other seeds, timing randomised: speed and pauses),
    paired with the Panda's episodes by a GTCC aligner trained on both (a smoke run: 100 steps on six
    episodes per arm; the README's alignment figures take 2000 steps on ten per task)."""
    from alignment.stage import align_stores
    from pipelines.generate import GenerateConfig, generate

    ur5e = out_dir / "ur5e.zarr"
    cfg = GenerateConfig(robot="ur5e", tasks=TASKS, episodes=episodes, seed0=1000, timing_random=True)
    total = episodes * len(TASKS)
    gen = generate(cfg, str(ur5e), workers=workers, progress=lambda ev: progress(
        {"job": "ur5e episodes (independent)", "done": ev["written"], "total": total}))

    def on_align(ev):
        if ev["phase"] == "train":
            progress({"job": "gtcc align", "done": ev["step"], "total": ev["steps"], "note": f"loss {ev['loss']:.3f}"})
        else:
            progress({"job": "gtcc align", "done": ev["done"], "total": ev["total"], "note": "pairing"})

    aligned = align_stores(str(ur5e), store, str(out_dir / "ur5e_gtcc_pairs.zarr"), steps=100, progress=on_align)
    return {"generate": gen.to_dict(), "align": aligned}


def _training(out_dir: Path, store: str, pairs: str, progress: Progress) -> dict:
    """Encoder, stage 0, stage 1, stage 2 and the evaluations: the `tiny` preset, shortened (300 /
    300 / 200 / 100 steps; a smoke run of the training path on six episodes; README "Measured" has
    the real recipe)."""
    from demojepa.config import load_config
    from demojepa.evaluate.predictor import eval_predictor
    from demojepa.evaluate.world_model import eval_world_model
    from demojepa.train.encoder import train_encoder
    from demojepa.train.stage0 import train_stage0
    from demojepa.train.stage1 import train_stage1
    from demojepa.train.stage2 import train_stage2

    cfg = load_config("tiny", {"pretrain.optim.total": 300, "stage0.optim.total": 300,
                               "stage1.optim.total": 200, "stage2.optim.total": 100})
    enc_dir, s0_dir, s1_dir, s2_dir = (out_dir / d for d in ("encoder", "stage0", "stage1", "stage2"))
    enc = train_encoder(store, cfg, enc_dir, progress=_fit_events(progress, "encoder"))
    s0 = train_stage0(store, cfg, s0_dir, str(enc_dir), progress=_fit_events(progress, "world model"))
    s1 = train_stage1(pairs, cfg, s1_dir, str(s0_dir), progress=_fit_events(progress, "dreamer predictor"))
    s2 = train_stage2(pairs, cfg, s2_dir, str(s0_dir), str(s1_dir), progress=_fit_events(progress, "co-training"))
    return {"encoder": enc.summary(stage="encoder"), "stage0": s0.summary(stage="stage0"),
            "stage1": s1.summary(stage="stage1"), "stage2": s2.summary(stage="stage2"),
            "eval_world_model": eval_world_model(str(s0_dir), store),
            "eval_predictor": eval_predictor(str(s1_dir), pairs),
            "note": "a smoke run: six episodes are too few for a world model that beats copy-last "
                    "(ratio < 1); see the README's stage-0 recipe for one that does"}


def _imitation(out_dir: Path, pairs: str, workers: int, progress: Progress) -> dict:
    """Closed-loop imitation of the held-out scenes' source videos by the Panda with the stage-2
    models (`tiny` plan / imitate settings, step limit 1 x the demo: enough to walk it once; the smoke
    run's models reach no goal, so every rollout runs to the limit, and at 1.5 x this step took 440 of
    the quick start's 1007 s on an AVX2-only 2-core EPYC), with the random-action floor."""
    from demojepa.config import load_config
    from demojepa.evaluate.imitation import eval_imitation

    cfg = load_config("tiny", {"imitate.max_steps_factor": 1.0})
    s2 = str(out_dir / "stage2")
    return eval_imitation(s2, pairs, out_dir / "imitate", cfg, methods=["demojepa", "naive", "oracle", "random"],
                          episodes=1, workers=workers, predictor=s2, videos=1,
                          progress=lambda ev: progress({"job": "imitation rollouts", "done": ev["done"],
                                                        "total": ev["total"],
                                                        "note": f"{ev['success']}/{ev['done']} succeeded"}))


def report(out_dir: Path, r: dict) -> str:
    """OUT/report.md: what was made, the figures, links to the plot and videos (paths relative to OUT)."""
    rel = lambda p: os.path.relpath(p, out_dir)  # noqa: E731
    g, rt = r["generate"], r["retarget"]
    lines = ["# demo-jepa quick start", "",
             f"Wall time: {r['wall_s'] / 60:.1f} min. Everything here was generated and trained by this run "
             "(`summary.json` holds every figure).", "", "## Data", "",
             f"- Panda demos: {json.dumps(g.get('written'))} (`panda.zarr`)",
             f"- Sawyer replays (exact pairs): {json.dumps(rt.get('paired'))} (`sawyer_pairs.zarr`)"]
    if "align" in r:
        a = r["align"]["align"]
        lines.append(f"- Independent UR5e demos aligned by GTCC: {a['pairs_written']} pairs, mean confidence "
                     f"{json.dumps({k: round(v, 2) for k, v in a['mean_confidence'].items()})} (`ur5e_gtcc_pairs.zarr`)")
    lines += ["", "Pair videos (source | target): " + ", ".join(f"[{Path(v['mp4']).name}]({rel(v['mp4'])})"
                                                               for v in r["pair_videos"][:3])]
    if "training" in r:
        t = r["training"]
        lines += ["", "## Training (tiny preset, shortened)", "", "| stage | steps | final loss | validation |",
                  "| --- | --- | --- | --- |"]
        for k in ("encoder", "stage0", "stage1", "stage2"):
            f = t[k]
            lines.append(f"| {k} | {f.get('steps')} | {f.get('final_loss', float('nan')):.4f} | "
                         f"{json.dumps({a: round(b, 4) for a, b in (f.get('validation') or {}).items()})} |")
        wm = t["eval_world_model"]["rollout"]
        lines += ["", "World model vs copy-last (L1 ratio, held-out): " +
                  ", ".join(f"{x['step']}-step {x['ratio']:.2f}" for x in wm), "", t["note"]]
    if "imitation" in r:
        im = r["imitation"]
        lines += ["", "## Closed-loop imitation (Sawyer video -> Panda)", "",
                  (out_dir / "imitate" / "results.md").read_text(), "![success rates](imitate/success.png)", "",
                  "Sanity checks: " + json.dumps(im["sanity"]), "", "Failure reasons: " + json.dumps(im["reasons"]),
                  "", "Videos (source goal frame | target execution): " +
                  ", ".join(f"[{rel(v)}]({rel(v)})" for v in im["videos"]),
                  "", "These are six-episode smoke-scale models: expect zeros. The README's \"Measured\" section "
                  "has the larger runs."]
    return "\n".join(lines) + "\n"
