"""The report of a closed-loop evaluation: per-task and per-suite success rates with Wilson 95 %
intervals, failure reasons, sanity checks and tracking (`summarise`), written as `results.json`,
`results.md` (the shape of the paper's Tables 2 and 4), `results.csv` and a bar plot."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from demojepa.config import SplitConfig
from pipelines.actions import SHUT

SUITES = ("grounding", "bridging", "zero_shot")


def summarise(records: list[dict], methods: list[str], split: SplitConfig) -> dict:
    """Per-task and per-suite success rates, failure reasons, and the sanity checks of the issue."""
    by = defaultdict(list)
    for r in records:
        by[(r["task"], r["method"])].append(r)
    tasks = sorted({r["task"] for r in records})
    per_task = {t: {"suite": split.suite(t), **{m: _rate(by[(t, m)]) for m in methods if by[(t, m)]}} for t in tasks}
    suites = {}
    for s in SUITES + ("all",):
        ts = [t for t in tasks if s == "all" or per_task[t]["suite"] == s]
        if ts:
            suites[s] = {m: float(np.mean([per_task[t][m]["rate"] for t in ts if m in per_task[t]]))
                         for m in methods if any(m in per_task[t] for t in ts)}
    planned = [r for r in records if r.get("energy_first_iter") is not None]
    sanity = {
        "energy_decreases_over_cem_iterations": (
            float(np.mean([r["energy_last_iter"] < r["energy_first_iter"] for r in planned])) if planned else None),
        "mean_energy_first_vs_last_iteration": (
            [float(np.mean([r["energy_first_iter"] for r in planned])),
             float(np.mean([r["energy_last_iter"] for r in planned]))] if planned else None),
        # fraction of the demo walked through (goal index reached); only for methods that follow goals
        "progress_on_successes": _mean([_progress(r) for r in records if r["success"] and _follows_goals(r)]),
        "progress_on_failures": _mean([_progress(r) for r in records if not r["success"] and _follows_goals(r)]),
    }
    per_method = {m: {"progress": _mean([_progress(r) for r in rs if _follows_goals(r)]),
                      "distance_mean": _mean([r.get("distance_mean") for r in rs]),
                      "seconds_per_step": _mean([r["seconds"] / r["steps"] for r in rs if r.get("steps")]),
                      # F_wm's next-frame error / copy-last's on the visited states (demojepa.imitate.onpolicy)
                      "onpolicy_copy_last_ratio": _mean([r.get("onpolicy_copy_last_ratio") for r in rs]),
                      "progress_realised_over_promised": realised_over_promised(rs),
                      "disagreement_error_correlation": disagreement_error_correlation(rs),
                      "failures": sum(not r["success"] for r in rs),
                      "stalled_failures": sum(stalled(r) for r in rs)}
                  for m in methods if (rs := [r for r in records if r["method"] == m])}
    if "oracle" in methods and "random" in methods:
        sanity["oracle_minus_random_per_task"] = {
            t: per_task[t]["oracle"]["rate"] - per_task[t]["random"]["rate"]
            for t in tasks if "oracle" in per_task[t] and "random" in per_task[t]}
    reasons = defaultdict(lambda: defaultdict(int))
    for r in records:
        reasons[r["method"]][str(r["reason"]).split(":")[0]] += 1
    return {"per_task": per_task, "suites": suites, "per_method": per_method, "sanity": sanity,
            "reasons": {m: dict(v) for m, v in reasons.items()}, "rollouts": len(records),
            "videos": sorted(r["video"] for r in records if r.get("video"))}


def realised_over_promised(rs: list[dict]) -> float | None:
    """The goal distance the arm gained per step over what F_wm promised for the same actions, pooled over
    the rollouts' steps toward an unchanged goal (`progress_*` of `demojepa.imitate.onpolicy`)."""
    rs = [r for r in rs if r.get("progress_steps")]
    promised = sum(r["progress_promised"] * r["progress_steps"] for r in rs)
    return sum(r["progress_realised"] * r["progress_steps"] for r in rs) / promised if promised > 0 else None


def disagreement_error_correlation(rs: list[dict]) -> float | None:
    """Whether an ensemble's disagreement warns of its errors: the rank (Spearman) correlation, over the
    rollouts' steps, of the members' spread about their prediction with the prediction's error against the
    frame the arm then showed (`StepLog.disagreement`, `model_error`); None without an ensemble."""
    pairs = [(s["disagreement"], s["model_error"]) for r in rs for s in r.get("log", [])
             if s.get("disagreement") is not None and s.get("model_error") is not None]
    if len(pairs) < 3:
        return None
    from scipy.stats import spearmanr

    spread, error = np.asarray(pairs, dtype=float).T
    if np.ptp(spread) == 0 or np.ptp(error) == 0:    # a constant column ranks nothing
        return None
    return float(spearmanr(spread, error).statistic)   # tied values share their mean rank


STALL_STEPS = 20   # steps on one goal that make a failure "stalled"


def stalled(r: dict) -> bool:
    """A failure that waited on a goal it never reached: its last `STALL_STEPS` steps or more planned
    toward one goal short of the demo's last (the loop's commonest failure; `imitate.patience` passes
    such a goal). False for a success, a method without goals, or a record without its step log."""
    log = r.get("log") or []
    if r["success"] or not _follows_goals(r) or not log or not r.get("source_length"):
        return False
    last = log[-1]["i"]
    held = next((k for k, step in enumerate(reversed(log)) if step["i"] != last), len(log))
    return last < r["source_length"] - 1 - r["delta"] and held >= STALL_STEPS


def _follows_goals(r: dict) -> bool:
    """Whether the rollout's method walks the demo by goals (`random` and `dp` do not; records
    written before the field existed: every method but `random`)."""
    return bool(r.get("follows_goals", r["method"] != "random"))


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial rate (95 % for z = 1.96); (0, 1) when n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def _rate(rs: list[dict]) -> dict:
    k = int(sum(r["success"] for r in rs))
    return {"rate": float(np.mean([r["success"] for r in rs])), "n": len(rs), "successes": k,
            "wilson95": list(wilson(k, len(rs))),
            "steps_mean": float(np.mean([r.get("steps", 0) for r in rs])),
            # the arm against the paired target recording (`evaluate.tracking`), median over rollouts
            "tcp_error_median_mm": _median([r.get("tcp_error_median_mm") for r in rs]),
            "tcp_error_final_mm": _median([r.get("tcp_error_final_mm") for r in rs]),
            **_closest(rs)}


def _closest(rs: list[dict]) -> dict:
    """From each rollout's `closest_approach` (`evaluate.tracking.closest_approach`), its nearest task object:
    `closest_mm` the median distance (mm) over rollouts, `shut_at_closest` how many rollouts had the
    gripper shut (`pipelines.actions.SHUT`) there; and from `first_shut`, `shut_early` how many shut it while
    the goal's recording frame still showed it open; {} for rollouts without the field (a task
    without objects)."""

    nearest = [min(r["closest_approach"].values(), key=lambda c: c["mm"]) for r in rs if r.get("closest_approach")]
    if not nearest:
        return {}
    return {"closest_mm": float(np.median([c["mm"] for c in nearest])),
            "shut_at_closest": int(sum(c["gripper"] >= SHUT for c in nearest)), "closest_n": len(nearest),
            "shut_early": int(sum(r.get("first_shut", {}).get("early", False) for r in rs))}


def _progress(r: dict) -> float | None:
    """Fraction of the demo walked through: goal index reached / (N - Delta), 1 at the demo's end."""
    if not r.get("source_length"):
        return None
    return min(1.0, r["final_index"] / max(1, r["source_length"] - r["delta"]))


def _mean(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def _median(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return float(np.median(xs)) if xs else None


def _cell(r: dict) -> str:
    lo, hi = r["wilson95"]
    return f"{r['rate']:.2f} ({r['successes']}/{r['n']}) [{lo:.2f}, {hi:.2f}]"


def markdown_table(summary: dict, methods: list[str]) -> str:
    """Per-task success rates grouped by suite, with suite averages (paper Tables 2 / 4)."""
    lines = ["| suite | task | " + " | ".join(methods) + " |", "|" + " --- |" * (len(methods) + 2)]
    for s in SUITES:
        ts = [t for t, v in summary["per_task"].items() if v["suite"] == s]
        for t in ts:
            row = summary["per_task"][t]
            cells = [_cell(row[m]) if m in row else "-" for m in methods]
            lines.append(f"| {s} | {t} | " + " | ".join(cells) + " |")
        if ts:
            avg = summary["suites"][s]
            lines.append(f"| **{s}** | *average* | " + " | ".join(
                f"**{avg[m]:.2f}**" if m in avg else "-" for m in methods) + " |")
    if "all" in summary["suites"]:
        avg = summary["suites"]["all"]
        lines.append("| **all** | *average* | " + " | ".join(f"**{avg[m]:.2f}**" if m in avg else "-"
                                                               for m in methods) + " |")
    per = summary.get("per_method", {})
    for label, key, always in (("seconds per planned action", "seconds_per_step", True),
                               ("world model on the visited states, next-frame error / copy-last's",
                                "onpolicy_copy_last_ratio", False),
                               ("goal distance gained per step, realised / F_wm's promise",
                                "progress_realised_over_promised", False),
                               ("ensemble disagreement vs next-frame error, rank correlation",
                                "disagreement_error_correlation", False)):
        cells = [per.get(m, {}).get(key) for m in methods]
        if always or any(c is not None for c in cells):
            lines.append(f"| | {label} | " + " | ".join("-" if c is None else f"{c:.2f}" for c in cells) + " |")
    if any(per.get(m, {}).get("stalled_failures") for m in methods):
        lines.append(f"| | failures stalled on a goal short of the last ({STALL_STEPS}+ steps) | " + " | ".join(
            f"{per[m]['stalled_failures']} of {per[m]['failures']}" if "failures" in per.get(m, {}) else "-"
            for m in methods) + " |")
    lines += ["", "Success rate (successes / rollouts) [Wilson 95 % interval]; suite averages are means of "
              "the per-task rates.", "",
              "Tracking of the paired target recording (`evaluate.tracking`), median over rollouts: the tool "
              "position after each step against the recording's at the goal's frame (median over steps) / "
              "at the end against the recording's last frame, mm:", "",
              "| task | " + " | ".join(methods) + " |", "|" + " --- |" * (len(methods) + 1)]
    for t, row in summary["per_task"].items():
        lines.append(f"| {t} | " + " | ".join(_mm(row.get(m)) for m in methods) + " |")
    near = {t: row for t, row in summary["per_task"].items() if any("closest_mm" in row.get(m, {}) for m in methods)}
    if near:
        lines += ["", "Closest approach of the tool to a task object's starting position (`closest_approach` in "
                  "rollouts.jsonl), median mm over rollouts (rollouts whose gripper was shut there; rollouts whose "
                  "gripper shut while the goal's recording frame still showed it open, `first_shut`):",
                  "", "| task | " + " | ".join(methods) + " |", "|" + " --- |" * (len(methods) + 1)]
        for t, row in near.items():
            lines.append(f"| {t} | " + " | ".join(_near(row.get(m)) for m in methods) + " |")
    return "\n".join(lines) + "\n"


def _near(r: dict | None) -> str:
    if not r or "closest_mm" not in r:
        return "-"
    return f"{r['closest_mm']:.0f} ({r['shut_at_closest']}/{r['closest_n']} shut there; {r['shut_early']} early)"


def _mm(r: dict | None) -> str:
    """"step / final" mm; a method without goals (`dp`) has no goal frame per step: "- / final"."""
    if not r or r.get("tcp_error_final_mm") is None:
        return "-"
    step = r.get("tcp_error_median_mm")
    return f"{'-' if step is None else f'{step:.0f}'} / {r['tcp_error_final_mm']:.0f}"


def write_reports(out: Path, summary: dict, methods: list[str]) -> None:
    (out / "results.json").write_text(json.dumps(summary, indent=2, default=float))
    (out / "results.md").write_text(markdown_table(summary, methods))
    rows = ["suite,task,method,success_rate,successes,rollouts,wilson95_low,wilson95_high,steps_mean"]
    for t, v in summary["per_task"].items():
        for m in methods:
            if m in v:
                lo, hi = v[m]["wilson95"]
                rows.append(f"{v['suite']},{t},{m},{v[m]['rate']:.4f},{v[m]['successes']},{v[m]['n']},"
                            f"{lo:.4f},{hi:.4f},{v[m]['steps_mean']:.1f}")
    (out / "results.csv").write_text("\n".join(rows) + "\n")
    bar_plot(out / "success.png", summary["suites"], methods)


COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]


def bar_plot(path: Path, suites: dict[str, dict[str, float]], methods: list[str], size=(720, 360)) -> Path:
    """Grouped bars: success rate per suite (groups) and method (colours), drawn with Pillow."""
    from PIL import Image, ImageDraw

    W, H = size
    img = Image.new("RGB", size, "white")
    d = ImageDraw.Draw(img)
    left, right, top, bottom = 50, W - 150, 20, H - 40
    d.line([(left, top), (left, bottom), (right, bottom)], fill="black")
    for k in range(6):
        y = bottom - (bottom - top) * k / 5
        d.line([(left - 4, y), (left, y)], fill="black")
        d.text((8, y - 6), f"{k / 5:.1f}", fill="black")
        d.line([(left + 1, y), (right, y)], fill=(225, 225, 225))
    groups = list(suites)
    gw = (right - left) / max(1, len(groups))
    bw = gw * 0.8 / max(1, len(methods))
    for g, s in enumerate(groups):
        x0 = left + g * gw + gw * 0.1
        for j, m in enumerate(methods):
            v = suites[s].get(m)
            if v is None:
                continue
            x = x0 + j * bw
            y = bottom - (bottom - top) * v
            d.rectangle([x, y, x + bw - 2, bottom], fill=COLOURS[j % len(COLOURS)])
            d.text((x + bw / 2 - 10, y - 13), f"{v:.2f}", fill="black")
        d.text((left + g * gw + gw / 2 - 3 * len(s), bottom + 8), s, fill="black")
    for j, m in enumerate(methods):
        y = top + 18 * j
        d.rectangle([right + 15, y, right + 27, y + 12], fill=COLOURS[j % len(COLOURS)])
        d.text((right + 32, y), m, fill="black")
    d.text((left, 2), "success rate", fill="black")
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)
    return path
