"""Where a closed-loop rollout's tool went, against the paired target recording: diagnostics that
need no latents (`djepa eval imitate` adds them to every rollout's record). `tracking`: the tool
against the recording per step and at the end (mm; split along the camera's ray); `closest_approach`:
the tool's nearest point to each task object and the gripper there; `first_shut`: when the gripper
first shut against when the recording shuts it. World frame, metres in, mm out.
"""

from __future__ import annotations

import numpy as np

from demojepa.imitate import StepLog, matched_target_frame
from pipelines.actions import SHUT

def tracking(log: list[StepLog], target_states: np.ndarray, frame_map: np.ndarray, delta: int,
             ray: np.ndarray | None = None) -> dict:
    """How closely the arm followed the paired target recording in space, a diagnostic independent
    of latents: per step, the tool position after it against the recording's at the frame of the goal
    of source index i before the step (i + Delta matched by `matched_target_frame`): the goal planned
    toward, or with `imitate.lookahead` L the walk's own goal, L source frames short of it; in mm;
    and the last position against the recording's last frame, where the demo ended (for `reach`: at
    the marker). `target_states` (T, 7) of the paired recording.
    With `ray` (the camera's unit ray, `CameraSpec.ray`) the final offset is also split along it
    (signed, + toward the camera: what one view cannot see) and across it, mm."""
    if not log:
        return {"tcp_error_median_mm": None, "tcp_error_final_mm": None}
    target_states = np.asarray(target_states, dtype=np.float64)
    errors, i_before = [], 0
    for step in log:
        j = matched_target_frame(frame_map, i_before + delta)
        errors.append(1e3 * float(np.linalg.norm(np.asarray(step.state[:3]) - target_states[j, :3])))
        i_before = step.i
    offset = 1e3 * (np.asarray(log[-1].state[:3]) - target_states[-1, :3])
    out = {"tcp_error_median_mm": float(np.median(errors)), "tcp_error_final_mm": float(np.linalg.norm(offset))}
    if ray is not None:
        along = float(offset @ ray)
        out.update(tcp_final_along_ray_mm=along, tcp_final_across_ray_mm=float(np.linalg.norm(offset - along * ray)))
    return out


def closest_approach(log: list[StepLog], objects: dict[str, np.ndarray]) -> dict:
    """Where the tool came closest to each task object's starting position (m, world: the paired
    recording's first `object_pose`, the same scene): the distance (mm), the step, and the gripper
    fraction there (0 open, 1 closed). A grasp needs both at once, so this tells a failed grasp's
    position (never near) from its timing (closed before arriving, still open when there)."""
    if not log or not objects or any(len(s.state) < 7 for s in log):
        return {}
    tool = np.array([s.state[:3] for s in log], dtype=np.float64)
    out = {}
    for name, pos in objects.items():
        d = 1e3 * np.linalg.norm(tool - np.asarray(pos, dtype=np.float64)[:3], axis=1)
        k = int(d.argmin())
        out[name] = {"mm": float(d[k]), "step": k, "gripper": float(log[k].state[6])}
    return {"closest_approach": out}




def first_shut(log: list[StepLog], target_states: np.ndarray, frame_map: np.ndarray, delta: int) -> dict:
    """When the gripper first shut (fraction >= SHUT after a step), against the paired recording:
    the step, the recording frame of the goal it planned toward then (as in `tracking`), and the
    recording's own first shut frame; `early` when the goal's frame was still before it -- the
    gripper closed while the goal showed it open. {} when the gripper never shut, or the recording
    never does (nothing to time)."""
    target_states = np.asarray(target_states, dtype=np.float64)
    shut_rec = np.flatnonzero(target_states[:, 6] >= SHUT) if len(target_states) else []
    if not log or len(shut_rec) == 0:
        return {}
    i_before = 0
    for k, step in enumerate(log):
        if len(step.state) >= 7 and step.state[6] >= SHUT:
            j = matched_target_frame(frame_map, i_before + delta)
            return {"first_shut": {"step": k, "goal_frame": j, "recording_frame": int(shut_rec[0]),
                                   "early": bool(j < shut_rec[0])}}
        i_before = step.i
    return {}
