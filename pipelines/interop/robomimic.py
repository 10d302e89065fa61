"""robomimic HDF5 (also MimicGen's): import into an episode store, and export from one.

Layout (robomimic docs, `robomimic/utils/file_utils.py`):

```
data/                  attrs: total (frames), env_args (JSON: env_name, env_version, type, env_kwargs)
  demo_<i>/            attrs: num_samples
    actions (N, A)     states (N, S) flattened MuJoCo states   rewards (N,)   dones (N,)
    obs/<key> (N, ...) e.g. agentview_image (N, H, W, 3) uint8, robot0_eef_pos (N, 3),
                       robot0_eef_quat (N, 4) xyzw (robosuite order), robot0_joint_pos (N, J),
                       robot0_gripper_qpos (N, 2)
mask/train, mask/valid 1-D byte strings of demo names
```

Import mapping, in order of preference (the summary reports what was used):
* `state`: `obs/djepa_state` (our own export: exact), else `robot0_eef_pos` + `robot0_eef_quat`
  + gripper (`obs/djepa_gripper`, else the finger opening of `robot0_gripper_qpos`, normalised over
  the file: widest = 0 open, narrowest = 1 closed); without an EE pose the store is action-free;
* `action`: from consecutive states (DESIGN.md); the file's own `actions` are kept as `native_action`;
* `rgb`: `obs/<camera>` (default: the first `*_image` key; for our own export every view it wrote);
  several keys (`agentview_image,robot0_eye_in_hand_image`) are stacked top to bottom into one
  frame, as a store holds the workspace camera with the wrist view (`camera.wrist`; a model reads
  them as two views with `encoder.views: 2`); `joint_pos`: `robot0_joint_pos`;
* `sim_state`: `states`, only for files this toolkit exported (other files' states describe another
  MuJoCo model and are kept as `native_state`).
"""

from __future__ import annotations

import json
import time

import numpy as np

from pipelines.camera import WRIST_CAMERA
from pipelines.interop.common import (ImportFormatError, ImportSummary, check_images, check_robot_name,
                                      export_source, open_hdf5, read, resample_indices, resize_frames,
                                      split_views, stack_views, state_from_pose, validate_episode, view_names,
                                      with_actions, write_episodes, written_beside)

EXPORT_MARK = "djepa_store_attrs"  # data attr written by `export_robomimic`


def _demo_names(data, path: str) -> list[str]:
    names = [k for k in data.keys() if k.startswith("demo_") and k[5:].isdigit()]
    if not names:
        raise ImportFormatError(f"{path}: no data/demo_<i> groups (found {sorted(data.keys())[:10]})")
    return sorted(names, key=lambda k: int(k[5:]))


def import_robomimic(path: str, out: str, *, robot: str | None = None, task: str | None = None, camera: str | None = None,
                     size: int | None = None, fps: float | None = None, fps_in: float | None = None,
                     overwrite: bool = False, progress=None) -> ImportSummary:
    """Import every demo of a robomimic HDF5 file into a new store at `out`. `robot` defaults to the
    file's `env_kwargs.robots[0]` (lower case), else "imported"."""
    f = open_hdf5(path)
    try:
        if "data" not in f:
            raise ImportFormatError(f"{path}: no 'data' group; top-level keys: {sorted(f.keys())}")
        data = f["data"]
        env_args = json.loads(data.attrs.get("env_args", "{}") or "{}")
        ours = json.loads(data.attrs[EXPORT_MARK]) if EXPORT_MARK in data.attrs else None
        kwargs = env_args.get("env_kwargs", {}) if isinstance(env_args, dict) else {}
        robots = kwargs.get("robots") or ["imported"]
        robot = check_robot_name(robot or str(robots[0] if isinstance(robots, list) else robots))
        fps_in = float(fps_in or (ours or {}).get("fps") or kwargs.get("control_freq") or 20)
        fps = float(fps or fps_in)
        names = _demo_names(data, path)
        first = data[names[0]]
        obs_keys = sorted(first["obs"].keys()) if "obs" in first else []
        images = [k for k in obs_keys if k.endswith("_image")]
        ours_views = [f"{v}_image" for v in kwargs.get("camera_names") or []] if ours else []
        if camera is None and images:   # our own export: every view it wrote, stacked back; else the first
            camera = ",".join(ours_views) if ours_views and set(ours_views) <= set(obs_keys) else images[0]
        cameras = [c.strip() for c in camera.split(",")] if camera else []
        for c in cameras:
            if c not in obs_keys:
                raise ImportFormatError(f"{path}: no obs key {c!r}; image keys found: {images or 'none'}")
        summary = ImportSummary(out, "robomimic")
        used = summary.keys_used
        if cameras:
            used["rgb"] = " + ".join(f"obs/{c}" for c in cameras) + (" (stacked top to bottom)" if len(cameras) > 1 else "")
        grip_source = "none"   # where the closing fraction comes from: djepa | command | fingers | none
        if "djepa_state" in obs_keys:
            used["state"] = "obs/djepa_state"
        elif {"robot0_eef_pos", "robot0_eef_quat"} <= set(obs_keys):
            grip_source = ("djepa" if "djepa_gripper" in obs_keys else "command" if _binary_gripper_command(data, names)
                           else "fingers" if "robot0_gripper_qpos" in obs_keys else "none")
            grip = {"djepa": "obs/djepa_gripper",
                    "command": "actions[:, -1] (the recorded gripper command: -1 open, +1 closed)",
                    "fingers": "obs/robot0_gripper_qpos (finger opening, normalised over the file: no binary "
                               "gripper command in actions)",
                    "none": "none (0 = open)"}[grip_source]
            used["state"] = f"obs/robot0_eef_pos + obs/robot0_eef_quat (xyzw) + gripper: {grip}"
        else:
            summary.skipped["state"] = ("no obs/robot0_eef_pos + robot0_eef_quat: imported without state and "
                                        "action (an action-free store)")
        if not camera and "state" not in used:
            hint = (" — a raw robosuite demo file (states + actions): make observations with robomimic's "
                    "`dataset_states_to_obs.py --dataset FILE --output_name obs.hdf5 --camera_names agentview` "
                    "and import that") if "states" in first and not obs_keys else ""
            raise ImportFormatError(f"{path}: neither images nor end-effector poses in obs (keys: {obs_keys}){hint}")
        if "robot0_joint_pos" in obs_keys:
            used["joint_pos"] = "obs/robot0_joint_pos"
        if "actions" in first and not ours:  # our own export's actions are the DESIGN.md ones
            used["native_action"] = "actions"
        for src in obs_keys:
            if src.startswith("djepa_") and src != "djepa_state":
                used[src.removeprefix("djepa_")] = f"obs/{src}"
        if "states" in first:
            used["sim_state" if ours else "native_state"] = "states"
        width_range = _gripper_range(data, names) if grip_source == "fingers" else None
        required = [k for k in obs_keys if k in cameras or k.startswith("djepa_") or k in (
            "robot0_eef_pos", "robot0_eef_quat", "robot0_joint_pos", "robot0_gripper_qpos")]
        task_name = task or (ours or {}).get("task") or env_args.get("env_name") or "imported"
        # the exported camera's description holds for the frame it stacked, not for a view of it
        camera_attrs = (ours or {}).get("camera", {}) if cameras == ours_views else {}
        attrs = {"robot": robot, "fps": fps, "camera": camera_attrs,
                 "config": {"import": {"format": "robomimic", "file": str(path), "camera": camera, "size": size,
                                       "fps_in": fps_in, "fps": fps, "task": task_name}},
                 "import": {"format": "robomimic", "file": str(path), "keys_used": used, "env_args": env_args}}
        if ours:
            attrs["conventions"] = ours.get("conventions", {})

        def episodes():
            for i, name in enumerate(names):
                yield _episode(data[name], f"{path}:data/{name}", used, required, cameras, size, fps_in, fps,
                               grip_source, width_range, bool(ours)), _meta(data[name], name, i, task_name)

        write_episodes(out, attrs, episodes(), overwrite, summary, progress)
        return summary
    finally:
        f.close()


def _binary_gripper_command(data, names) -> bool:
    """Whether every demo's last action column is a binary gripper command (robosuite: -1 open, +1
    closed): then it, not the finger opening, says whether the gripper is closed (robosuite's Panda
    starts half-open, narrower than around a grasped cube, so widths cannot be normalised)."""
    for n in names:
        a = data[n].get("actions")
        if a is None or a.ndim != 2 or a.shape[1] < 7:
            return False
        g = np.asarray(a[:, -1])
        if not np.all(np.isclose(np.abs(g), 1.0, atol=1e-3)):
            return False
    return True


def _gripper_range(data, names) -> tuple[float, float]:
    widths = []
    for n in names:
        q = np.asarray(data[n]["obs"]["robot0_gripper_qpos"])
        widths.append(np.abs(q[:, 0] - q[:, -1]))
    w = np.concatenate(widths)
    return float(w.min()), float(w.max())


def _episode(demo, where, used, required, cameras, size, fps_in, fps, grip_source, width_range, ours) -> dict:
    if "obs" not in demo:
        raise ImportFormatError(f"{where}: no 'obs' group (keys: {sorted(demo.keys())})")
    obs = demo["obs"]
    missing = [k for k in required if k not in obs]
    if missing:
        raise ImportFormatError(f"{where}: missing obs keys {missing} (found {sorted(obs.keys())})")
    n = len(obs[required[0]]) if required else 0
    if n < 2:
        raise ImportFormatError(f"{where}: {n} frame(s); an episode needs at least 2")
    idx = resample_indices(n, fps_in, fps)
    out: dict[str, np.ndarray] = {}
    if cameras:
        out["rgb"] = stack_views([resize_frames(check_images(read(obs, c, where), f"{where}/obs/{c}")[idx], size)
                                  for c in cameras], where)
    if "state" in used:
        if "djepa_state" in obs:
            out["state"] = read(obs, "djepa_state", where).astype(np.float32)[idx]
        else:
            pos = read(obs, "robot0_eef_pos", where)[idx]
            xyzw = read(obs, "robot0_eef_quat", where)[idx]
            wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
            if grip_source == "djepa":
                grip = read(obs, "djepa_gripper", where).reshape(-1)[idx]
            elif grip_source == "command":   # closing fraction 0 (open) .. 1 (closed)
                grip = (np.clip(read(demo, "actions", where)[idx, -1], -1, 1) + 1) / 2
            elif width_range is not None:
                q = read(obs, "robot0_gripper_qpos", where)[idx]
                lo, hi = width_range
                grip = (hi - np.abs(q[:, 0] - q[:, -1])) / max(hi - lo, 1e-9)
            else:
                grip = np.zeros(len(idx))
            out["state"] = state_from_pose(pos, wxyz, grip)
            out["eef_pose"] = np.concatenate([pos, wxyz], axis=1).astype(np.float32)
            out["gripper"] = np.asarray(grip, dtype=np.float32)
    for src in obs.keys():  # keys written by our own export, restored as they were
        if src.startswith("djepa_") and src != "djepa_state":
            out[src.removeprefix("djepa_")] = read(obs, src, where)[idx]
    if "joint_pos" in used and "djepa_joint_pos" not in obs:
        out["joint_pos"] = read(obs, "robot0_joint_pos", where)[idx].astype(np.float32)
    if "native_action" in used:
        out["native_action"] = read(demo, "actions", where)[idx].astype(np.float32)
    if "states" in demo and ("sim_state" in used or "native_state" in used):
        out["sim_state" if ours else "native_state"] = read(demo, "states", where)[idx].astype(np.float64)
    return validate_episode(with_actions(out), where)


def _meta(demo, name: str, i: int, task: str) -> dict:
    a = demo.attrs
    return {"task": str(a.get("djepa_task", task)), "variation": int(a.get("djepa_variation", 0)),
            "seed": int(a.get("djepa_seed", i)), "success": True,
            "scene_id": str(a.get("djepa_scene_id", f"{task}/import/{name}")), "source_demo": name}


# ---------------------------------------------------------------------- export
def export_robomimic(store_path: str, out: str, *, image_key: str = "rgb", camera_name: str = "agentview",
                     val_ratio: float = 0.1, progress=None) -> dict:
    """Write the store as a robomimic HDF5 file: one demo per episode with `obs`, `next_obs` (obs one
    frame ahead, the last frame repeated, as robomimic writes it), `actions`, `states`, `rewards`
    (robosuite's sparse reward: 1 on the frames where the task's success check holds, recomputed from
    each recorded MuJoCo state; without states, 1 on a successful demo's last frame) and `dones`;
    `mask/train` / `mask/valid` (at least one valid demo when there are two or more). A frame of
    stacked views is split into one key per view (`view_names`): with the wrist camera
    `obs/<camera_name>_image` and `obs/robot0_eye_in_hand_image`, both in `env_kwargs.camera_names`,
    as robosuite's own two-camera files hold them.

    `env_args` names robosuite's robot class (`Panda`, ...) and environment where robosuite has the
    task (`lift` -> `Lift`, `stack` -> `Stack`, `door` -> `Door`), else our task name. robomimic keeps
    one environment per file: a multi-task store's file names its first task there, every demo
    carries its own in the `djepa_task` attribute, and the summary lists them (export one store per
    task to roll out in robosuite)."""
    import h5py

    t0 = time.perf_counter()
    store = export_source(store_path)
    keys = store.keys
    meta = store.meta_table()
    a = store.attrs
    tasks = sorted(set(meta["task"].tolist()))
    views = view_names(a.get("camera") or {}, camera_name, WRIST_CAMERA) if image_key == "rgb" else [camera_name]
    env_args = {"env_name": ROBOSUITE_ENVS.get(str(meta["task"][0]), str(meta["task"][0])),
                "env_version": a.get("package_versions", {}).get("robosuite", ""),
                "type": 1, "env_kwargs": {"robots": [_robosuite_robot(a.get("robot"))], "control_freq": a.get("fps"),
                                           "camera_names": views}}
    rewards_from = _reward_source(store, meta)
    rewards = _all_rewards(store, meta, rewards_from)
    with written_beside(out) as tmp:   # out.partial, moved into place on success, deleted on an error
        frames = 0
        with h5py.File(tmp, "w") as f:
            data = f.create_group("data")
            names = []
            for i in range(store.n_episodes):
                ep = store.episode(i)
                name = f"demo_{i}"
                names.append(name)
                g = data.create_group(name)
                n = len(next(iter(ep.values())))
                g.attrs["num_samples"] = n
                for k in ("task", "variation", "seed", "scene_id"):
                    g.attrs[f"djepa_{k}"] = meta[k][i].item() if hasattr(meta[k][i], "item") else meta[k][i]
                obs = {}
                if image_key in keys:   # each stacked view under its own key (robosuite's camera names)
                    for view, frames_v in zip(views, split_views(ep[image_key], len(views))):
                        obs[f"{view}_image"] = frames_v
                if "eef_pose" in ep:  # robosuite's names, for other tools
                    obs["robot0_eef_pos"] = ep["eef_pose"][:, :3].astype(np.float64)
                    q = ep["eef_pose"][:, 3:].astype(np.float64)
                    obs["robot0_eef_quat"] = np.concatenate([q[:, 1:], q[:, :1]], axis=1)  # xyzw, robosuite order
                if "joint_pos" in ep:
                    obs["robot0_joint_pos"] = ep["joint_pos"]
                for k, v in ep.items():  # every other key as obs/djepa_<key>, so import gives it back exactly
                    if k not in (image_key, "action", "sim_state"):
                        obs[f"djepa_{k}"] = v
                # next_obs (obs one frame ahead, the last repeated): robomimic's SequenceDataset loads it by default
                for group, arrays in (("obs", obs), ("next_obs", {k: np.concatenate([v[1:], v[-1:]]) for k, v in obs.items()})):
                    grp = g.create_group(group)
                    for k, v in arrays.items():
                        grp.create_dataset(k, data=v, **({"compression": "gzip", "compression_opts": 1} if v.ndim == 4 else {}))
                if "action" in ep:
                    g["actions"] = ep["action"].astype(np.float64)
                if "sim_state" in ep:
                    g["states"] = ep["sim_state"]
                g["rewards"] = rewards[i]
                dones = np.zeros(n, dtype=np.int64)
                dones[-1] = 1
                g["dones"] = dones
                frames += n
                if progress:
                    progress({"episodes": i + 1, "frames": frames})
            data.attrs["total"] = frames
            data.attrs["env_args"] = json.dumps(env_args, indent=4)
            data.attrs[EXPORT_MARK] = json.dumps({"robot": a.get("robot"), "fps": a.get("fps"), "camera": a.get("camera", {}),
                                                  "task": str(meta["task"][0]), "tasks": tasks,
                                                  "conventions": a.get("conventions", {})})
            order = np.random.default_rng(0).permutation(len(names))
            n_val = max(1, int(round(val_ratio * len(names)))) if len(names) > 1 else 0   # robomimic validates on it
            valid = sorted((names[j] for j in order[:n_val]), key=lambda s: int(s[5:]))
            train = [n for n in names if n not in valid]
            mask = f.create_group("mask")
            mask["train"] = np.array(train, dtype="S")
            mask["valid"] = np.array(valid, dtype="S")
    wall = time.perf_counter() - t0
    return {"out": out, "format": "robomimic", "episodes": store.n_episodes, "frames": frames, "wall_s": wall,
            "frames_per_s": frames / max(wall, 1e-9), "train": len(train), "valid": len(valid),
            "env_name": env_args["env_name"], "tasks": tasks, "rewards": rewards_from}


# robosuite environments that are our tasks (the file's env_args can then build them with robosuite.make)
ROBOSUITE_ENVS = {"lift": "Lift", "stack": "Stack", "door": "Door"}


def _robosuite_robot(name: str | None) -> str | None:
    """robosuite's robot class for a registry name (`panda` -> `Panda`); other names unchanged."""
    from pipelines.robots import ROBOTS

    return ROBOTS[name].model if name in ROBOTS else name


def _reward_source(store, meta: dict) -> str:
    """"success_check": each frame's task check on its restored MuJoCo state (a store we recorded:
    a registry robot, `sim_state`); else "last_frame" (1 on a successful demo's last frame)."""
    from pipelines.robots import ROBOTS
    from pipelines.tasks import all_tasks

    tasks = set(meta["task"].tolist())
    ours = store.attrs.get("robot") in ROBOTS and "sim_state" in store.keys and tasks <= set(all_tasks())
    return "success_check" if ours else "last_frame"


def _all_rewards(store, meta: dict, source: str) -> list[np.ndarray]:
    """Per-episode reward arrays. With "success_check" the episodes are visited scene by scene
    (sorted by task and variation), so each scene is compiled once however the store interleaves them."""
    n_ep = store.n_episodes
    if source != "success_check":
        out = [np.zeros(int(n)) for n in meta["length"]]
        for i, r in enumerate(out):
            r[-1] = float(bool(meta["success"][i])) if "success" in meta else 0.0
        return out
    from pipelines.episode import SceneCache, frame_successes

    scenes, out = SceneCache(max_scenes=1), [None] * n_ep
    robot = store.attrs["robot"]
    for i in sorted(range(n_ep), key=lambda i: (str(meta["task"][i]), int(meta["variation"][i]))):
        sl = store.episode_slice(i)
        size = int(meta["sim_state_size"][i]) if "sim_state_size" in meta else None
        states = store.frames("sim_state", sl.start, sl.stop)[:, :size]
        out[i] = frame_successes(robot, str(meta["task"][i]), int(meta["variation"][i]), int(meta["seed"][i]),
                                 states, scenes).astype(np.float64)
    return out
