"""`djepa eval world-model`: how well `F_wm` predicts held-out episodes, against honest baselines.

On held-out episodes (the run's validation split when the store is its training store, every
episode of any other store):

- **k-step latent error**: from a window's first frame, `rollout` with the recorded actions
  (states integrated from the actions, exactly as the planner calls it) for 1..k steps; mean L1 to
  the true layer-normed latents `h_{t+j}`, against the *copy-last* baseline `|h_t - h_{t+j}|`
  (a model that predicts no change). Ratio < 1 = better than copying.
- **action sensitivity**: for held-out transitions, the energy `|F_wm(h_t, s_t, a) - h_{t+1}|` of the
  recorded action vs `random_actions` actions drawn from other held-out transitions (real actions,
  the wrong ones); the fraction of (transition, random action) comparisons the recorded action wins.
- **ranks**: the recorded action's rank among those alternatives (`fraction_rank_1`, `median_rank`)
  and among copies of itself moved `near_mm` (10 mm) in random directions (`near_action_rank`: can
  the energy tell a centimetre, the precision a push or grasp needs?).
- **state probe** (world models with one): tool-position error (mm) of the probe on held-out frames.
- **gripper sensitivity**: on held-out transitions where the gripper opens or closes, the recorded
  action against itself with the gripper held: can the energy see a grasp?
- **planning to recorded goals**: CEM (the `plan` config) with the recording's own frame H steps
  ahead as the goal: the planned H-step translation's distance (mm) from the recorded one, and how
  often the plan scores below the recorded actions (the model preferring other actions); with the
  store's camera, that error and the recorded motion split along each view's ray, across it and up
  in its picture (`by_direction`: one view cannot see along its ray, `djepa eval views`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from demojepa.config import PlanConfig
from demojepa.data import DataError, StoreFrames
from demojepa.latents import encode_source
from demojepa.runs import load_world_models
from demojepa.world_model import check_view_weights, energy
from pipelines.store import EpisodeStore


def same_path(a: str | Path, b: str | Path) -> bool:
    try:
        return Path(a).resolve() == Path(b).resolve()
    except OSError:
        return False


def is_training_store(store: str | Path, meta: dict) -> bool:
    """Whether `store` is the one a world model trained on (then its held-out split applies; any
    other store is unseen). A store recorded by a path relative to where it trained, which does not
    exist from here, cannot be told apart: an error, since calling it "another store" would count
    every episode held out, the training scenes too."""
    recorded = Path(meta["store"])
    if not recorded.is_absolute() and not recorded.exists():
        raise DataError(f"the world model's training store is recorded as {str(recorded)!r}, relative to where it "
                        f"was trained, and is not found from {Path.cwd()}: run from that directory, so that its "
                        f"held-out scenes are known")
    return same_path(store, recorded)


def held_out_episodes(store: str | Path, meta: dict) -> tuple[list[int], str]:
    """The episodes of `store` a world model (its saved `meta`) can be evaluated on, and how they were
    chosen: on the store it trained on, its validation split; on another store, every episode whose
    scene (`scene_id`) it did not train on -- a copy of its training store, or one sharing scenes
    with it, must not count the training scenes held out (when the training store is gone, every
    episode)."""
    if is_training_store(store, meta):
        return list(meta["split"]["val"]), "validation split"
    with EpisodeStore.open(str(store)) as s:
        n, ids = s.n_episodes, s.meta_table().get("scene_id")
    trained: set[str] = set()
    if ids is not None and Path(meta["store"]).exists():
        with EpisodeStore.open(str(meta["store"])) as t:
            t_ids = t.meta_table().get("scene_id")
            trained = {str(t_ids[e]) for e in meta["split"]["train"]} if t_ids is not None else set()
    keep = [e for e in range(n) if ids is None or str(ids[e]) not in trained]
    return keep, "all episodes" if len(keep) == n else "episodes of scenes it did not train on"


@dataclass
class HeldOutLatents:
    """A world model and its held-out episodes of a store, encoded: `h` (frames, N, D) layer-normed
    latents of every frame of `episodes` back to back (episode e's rows from `source.offsets[e]`),
    `states`, `actions` (frames, 7) float32 on the CPU, `tasks` the store's task per episode."""
    encoder: torch.nn.Module
    wm: torch.nn.Module
    meta: dict
    episodes: list[int]
    held_out: str
    source: StoreFrames
    h: torch.Tensor
    states: torch.Tensor
    actions: torch.Tensor
    tasks: list[str]
    camera: dict | None

    def window_rows(self, frames: int, n: int, rng: np.random.Generator) -> np.ndarray:
        """First rows (into `h`, `states`, `actions`) of up to `n` windows of `frames` consecutive frames
        inside one held-out episode, drawn without replacement by `rng`, in order."""
        windows = self.source.windows(frames)
        if not len(windows):
            raise DataError(f"held-out episodes are shorter than {frames} frames")
        windows = windows[np.sort(rng.choice(len(windows), size=min(n, len(windows)), replace=False))]
        return np.array([self.source.offsets[e] + s for e, s in windows])


def held_out_latents(checkpoint: str | Path, store: str, device: torch.device, view_weights=None,
                     ensemble: tuple[str | Path, ...] = ()) -> HeldOutLatents:
    """Load a world model (with `ensemble`, it and more runs as one `MeanWorldModel`: `load_world_models`)
    and encode its held-out episodes of `store` (`held_out_episodes`); clear errors for a store of another
    arm, no held-out episodes, frames of another size, `view_weights` (the planner's) of another view count."""
    encoder, wm, meta = load_world_models(checkpoint, tuple(ensemble), device)
    check_view_weights(view_weights, encoder.cfg.views)
    with EpisodeStore.open(store) as s:
        robot, camera = s.attrs.get("robot"), s.attrs.get("camera")
        tasks = [str(t) for t in s.meta_table()["task"]]
    if meta.get("robot") and robot != meta["robot"]:
        raise DataError(f"the world model was trained on a {meta['robot']} store; {store} is a {robot} store")
    episodes, held_out = held_out_episodes(store, meta)
    if not episodes:
        raise DataError(f"no held-out episodes in {store} ({held_out}: the run's validation split is empty "
                        "(data.val_fraction = 0), or the store holds only scenes the model trained on)")
    source = StoreFrames(store, episodes, meta.get("data_key", "rgb"), in_memory=True)
    encoder.check_frames(*source.frame_shape[:2])
    return HeldOutLatents(encoder, wm, meta, episodes, held_out, source, encode_source(encoder, source, device),
                          torch.from_numpy(source.all_rows("state").astype(np.float32)),
                          torch.from_numpy(source.all_rows("action").astype(np.float32)), tasks, camera)


def eval_world_model(checkpoint: str | Path, store: str, *, steps: int = 3, max_windows: int = 256,
                     random_actions: int = 16, near_mm: float = 10.0, seed: int = 0, plan_windows: int = 32, plan_cfg=None,
                     device: torch.device | None = None, ensemble: tuple[str | Path, ...] = (),
                     progress: Callable[[int, int], None] | None = None) -> dict:
    """The held-out figures above; with `ensemble` (more world-model runs) of the members' mean prediction,
    and CEM toward recorded goals plans as `eval imitate --ensemble` does (`plan.disagreement` included)."""
    device = device or torch.device("cpu")
    plan_cfg = plan_cfg or PlanConfig()
    vw = plan_cfg.view_weights   # the energy's view weights: the rankings below score what CEM scores
    d = held_out_latents(checkpoint, store, device, vw, ensemble)
    encoder, wm, meta, episodes, h = d.encoder, d.wm, d.meta, d.episodes, d.h
    states, actions, offsets = d.states, d.actions, d.source.offsets
    rng = np.random.default_rng(seed)
    rows = d.window_rows(steps + 1, max_windows, rng)

    V = encoder.cfg.views             # stacked views: their channels side by side in the latents
    err_v, copy_v = np.zeros((V, steps)), np.zeros((V, steps))
    with torch.inference_mode():
        for i in range(0, len(rows), 32):
            r = torch.as_tensor(rows[i:i + 32])
            idx = r[:, None] + torch.arange(steps + 1)[None]
            hw, sw, aw = h[idx].to(device), states[idx].to(device), actions[idx].to(device)
            pred = wm.rollout(hw[:, 0], sw[:, 0], aw[:, :steps])             # every window at once
            e_abs, c_abs = (pred - hw[:, 1:]).abs(), (hw[:, :1] - hw[:, 1:]).abs()
            for v, (ev, cv) in enumerate(zip(e_abs.chunk(V, dim=-1), c_abs.chunk(V, dim=-1))):
                err_v[v] += ev.mean(dim=(2, 3)).sum(0).cpu().numpy()
                copy_v[v] += cv.mean(dim=(2, 3)).sum(0).cpu().numpy()
            if progress:
                progress(min(i + 32, len(rows)), 2 * len(rows))
        err_v /= len(rows)
        copy_v /= len(rows)
        err, copy = err_v.mean(0), copy_v.mean(0)   # the views are equally wide: the mean over all channels

        # action sensitivity on one-step transitions: the recorded action's energy (to the true next
        # frame) against real actions of other transitions, and against itself moved `near_mm` in a
        # random direction (can the model tell a centimetre?); rank 1 = the recorded action wins
        wins, total, ratios, ranks, near_ranks = 0, 0, [], [], []
        pool = actions[rows].to(device)
        gen = torch.Generator().manual_seed(seed)
        for j, row in enumerate(rows):
            pick = rng.choice(len(rows) - 1, size=min(random_actions, len(rows) - 1), replace=False)
            pick = pick + (pick >= j)
            rec = actions[row:row + 1].to(device)
            direction = torch.randn(random_actions, 3, generator=gen)
            near = rec.repeat(random_actions, 1)
            near[:, :3] += (near_mm * 1e-3 * direction / direction.norm(dim=1, keepdim=True)).to(device)
            cand = torch.cat([rec, pool[pick], near], dim=0)[:, None]   # (1 + M + M', 1, 7)
            pred = wm.rollout(h[row].to(device), states[row].to(device), cand)[:, 0]
            e = energy(pred, h[row + 1].to(device), view_weights=vw)
            e_other, e_near = e[1:1 + len(pick)], e[1 + len(pick):]
            wins += int((e[0] < e_other).sum())
            total += len(pick)
            ratios.append(float(e[0] / e_other.mean()))
            ranks.append(1 + int((e_other < e[0]).sum()))
            near_ranks.append(1 + int((e_near < e[0]).sum()))
            if progress and j % 16 == 0:
                progress(len(rows) + j, 2 * len(rows))
        probe = probe_errors(wm, h, states, device) if wm.state_probe is not None else None
        gripper = gripper_sensitivity(wm, h, states, actions, offsets, [d.tasks[e] for e in episodes], device,
                                      view_weights=vw)

        # windows hold steps + 1 frames of one episode, so a goal H <= steps ahead stays inside it
        planning = plan_to_recorded(wm, h, states, actions, rows, plan_cfg, plan_windows, rng, device,
                                    camera_directions(d.camera)) \
            if plan_windows and plan_cfg.horizon <= steps else None
    if progress:
        progress(2 * len(rows), 2 * len(rows))
    per_step = [{"step": k + 1, "error": float(err[k]), "copy_last": float(copy[k]),
                 "ratio": float(err[k] / max(copy[k], 1e-12))} for k in range(steps)]
    return {"checkpoint": str(checkpoint), "ensemble": [str(e) for e in ensemble], "store": str(store), "held_out": d.held_out,
            "episodes": len(episodes), "windows": int(len(rows)), "rollout": per_step,
            "mean_ratio": float(np.mean([p["ratio"] for p in per_step])),
            # per view of a stacked-view frame (top to bottom): error / copy-last per step, and how far
            # its latents move per step (copy-last L1 at step 1: the view that moves most dominates the energy)
            "per_view": [{"view": v, "ratio": (err_v[v] / np.maximum(copy_v[v], 1e-12)).tolist(),
                          "copy_last_1": float(copy_v[v, 0])} for v in range(V)] if V > 1 else None,
            "action_sensitivity": {"fraction_recorded_lower": wins / max(total, 1), "comparisons": total,
                                   "median_energy_ratio": float(np.median(ratios)) if ratios else float("nan"),
                                   "candidates": 1 + random_actions,
                                   "fraction_rank_1": float(np.mean(np.array(ranks) == 1)),
                                   "median_rank": float(np.median(ranks))},
            "near_action_rank": {"offset_mm": near_mm, "candidates": 1 + random_actions,
                                 "fraction_rank_1": float(np.mean(np.array(near_ranks) == 1)),
                                 "median_rank": float(np.median(near_ranks))},
            "state_probe": probe, "gripper_sensitivity": gripper,
            "planning_to_recorded_goals": planning, "world_model_step": meta.get("step")}


def gripper_sensitivity(wm, h, states, actions, offsets, episode_tasks: list[str], device,
                        min_change: float = 0.1, view_weights: tuple[float, ...] | None = None) -> dict:
    """Does the energy see the gripper? Every held-out transition whose recorded gripper changes by
    more than `min_change` (closing fraction per frame): the recorded action's energy to the true
    next frame against the same action with the gripper held (dgripper 0). Per task: how often the
    recorded action is lower (0.5 = the energy cannot tell) and the median margin (held - recorded)."""
    per_task: dict[str, list[float]] = {}
    with torch.inference_mode():
        for j, task in enumerate(episode_tasks):
            rows = [t for t in range(int(offsets[j]), int(offsets[j + 1]) - 1) if abs(float(actions[t, 6])) > min_change]
            if not rows:
                continue
            r = torch.as_tensor(rows)
            rec = actions[r].to(device)
            held = rec.clone()
            held[:, 6] = 0.0
            cand = torch.stack([rec, held], dim=1).flatten(0, 1)[:, None]      # (2T, 1, 7): each recorded, then held
            pred = wm.rollout(h[r].to(device).repeat_interleave(2, 0), states[r].to(device).repeat_interleave(2, 0),
                              cand)[:, 0].unflatten(0, (len(rows), 2))          # (T, 2, N, D)
            e = energy(pred, h[r + 1].to(device)[:, None], view_weights=view_weights)   # (T, 2)
            per_task.setdefault(task, []).extend((e[:, 1] - e[:, 0]).cpu().tolist())
    return {"min_change": min_change,
            "tasks": {t: {"transitions": len(m), "fraction_recorded_lower": float(np.mean(np.array(m) > 0)),
                          "median_margin": float(np.median(m))} for t, m in sorted(per_task.items())}}


def probe_errors(wm, h, states, device, batch: int = 256) -> dict:
    """The state probe on held-out frames: tool-position error (mm) and gripper error (fraction)."""
    xyz, grip = [], []
    for i in range(0, len(h), batch):
        p = wm.probe_state(h[i:i + batch].to(device)).cpu()
        xyz.append(1e3 * (p[:, :3] - states[i:i + batch, :3]).norm(dim=1))
        grip.append((p[:, 3] - states[i:i + batch, 6]).abs())
    xyz, grip = torch.cat(xyz).numpy(), torch.cat(grip).numpy()
    return {"frames": int(len(xyz)), "position_error_mm_median": float(np.median(xyz)),
            "position_error_mm_mean": float(xyz.mean()), "gripper_error_mean": float(grip.mean())}


def camera_directions(camera: dict | None) -> dict[str, np.ndarray]:
    """Each view's ray / across / up unit directions (world frame) of a store's recorded camera
    attributes; none for a store without one (an imported dataset)."""
    if not camera or "azimuth" not in camera:
        return {}
    from demojepa.evaluate.views import view_directions
    from pipelines.camera import CameraSpec

    return view_directions(CameraSpec.from_attrs(camera))


def plan_to_recorded(wm, h, states, actions, rows, plan_cfg, n: int, rng, device,
                     directions: dict[str, np.ndarray] | None = None) -> dict:
    """CEM with the recording's own frame H steps ahead as the goal, on `n` held-out windows: how far
    (mm) the planned translation over H steps is from the recorded one (against the recorded motion
    itself), and how often CEM's plan scores a lower energy than the recorded actions (the model
    preferring other actions than the demonstration's). With `directions` (unit vectors, world
    frame: `camera_directions`), the median |error| and |recorded motion| along each of them."""
    from demojepa.cem import CEMPlanner

    H = plan_cfg.horizon
    pick = rows[np.sort(rng.choice(len(rows), size=min(n, len(rows)), replace=False))]
    planner = CEMPlanner(plan_cfg, wm, device)
    errs, moved, lower, err_vec, rec_vec = [], [], 0, [], []
    for j, row in enumerate(pick):
        goal = h[row + H].to(device)
        res = planner.plan(h[row], states[row], goal, torch.Generator().manual_seed(j))
        rec = actions[row:row + H]
        e_rec = float(planner.energies(h[row], states[row], goal, rec[None])[0])
        lower += res.energy < e_rec
        err_vec.append(1e3 * (res.actions[:, :3].sum(0) - rec[:, :3].sum(0)).cpu().numpy())
        rec_vec.append(1e3 * rec[:, :3].sum(0).cpu().numpy())
        errs.append(float(np.linalg.norm(err_vec[-1])))
        moved.append(float(np.linalg.norm(rec_vec[-1])))
    err_vec, rec_vec = np.array(err_vec).reshape(-1, 3), np.array(rec_vec).reshape(-1, 3)
    by_direction = {name: {"error_mm_median": float(np.median(np.abs(err_vec @ v))),
                           "recorded_mm_median": float(np.median(np.abs(rec_vec @ v)))}
                    for name, v in (directions or {}).items()}
    return {"windows": len(pick), "horizon": H, "translation_error_mm_median": float(np.median(errs)),
            "recorded_translation_mm_median": float(np.median(moved)),
            "error_over_motion": float(np.median(errs)) / max(float(np.median(moved)), 1e-9),
            "fraction_plan_energy_below_recorded": lower / max(1, len(pick)), "by_direction": by_direction}
