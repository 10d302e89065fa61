"""Actions as differences of consecutive recorded states (the V-JEPA 2-AC convention, DESIGN.md).

State `s_k = [x, y, z, roll, pitch, yaw, gripper]` (m, rad as extrinsic xyz Euler angles of the TCP
rotation, closing fraction). Action `a_k = [x_{k+1} - x_k, rpy(R_{k+1} R_k^T), g_{k+1} - g_k]`:
translation in the world frame, rotation as the Euler angles of the world-frame relative rotation.
The action of the last frame of an episode is zero (nothing follows it).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

SHUT = 0.25  # closing fraction s_k[6] from which a gripper counts as shut (a grasp of the cube stops at about 0.5)


def actions_from_states(states: np.ndarray) -> np.ndarray:
    """(N, 7) states -> (N, 7) actions; row k moves s_k to s_{k+1}, last row zero."""
    states = np.asarray(states, dtype=np.float64)
    actions = np.zeros_like(states)
    if len(states) < 2:
        return actions
    R = Rotation.from_euler("xyz", states[:, 3:6])
    actions[:-1, :3] = states[1:, :3] - states[:-1, :3]
    actions[:-1, 3:6] = (R[1:] * R[:-1].inv()).as_euler("xyz")
    actions[:-1, 6] = states[1:, 6] - states[:-1, 6]
    return actions


def apply_action(state: np.ndarray, action: np.ndarray) -> np.ndarray:
    """Inverse of `actions_from_states` for one step: s_{k+1} from s_k and a_k."""
    state = np.asarray(state, dtype=np.float64)
    out = state.copy()
    out[:3] += action[:3]
    out[3:6] = (Rotation.from_euler("xyz", action[3:6]) * Rotation.from_euler("xyz", state[3:6])).as_euler("xyz")
    out[6] = state[6] + action[6]
    return out
