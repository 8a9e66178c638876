"""The action encoding: the one place that maps actions to joint increments and back.

Discrete actions follow the thesis: with n active joints there are 2n actions, and index 2i raises
active joint i by ``delta`` while 2i + 1 lowers it. The continuous variant is a Box [-1, 1]^n whose
components are scaled by ``delta``. Datasets store actions as joint increments in radians (one per
active joint), so a recording made with either action space can train either policy.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

#: Joint increment per step, rad (thesis: 0.03 rad).
DEFAULT_DELTA = 0.03


def action_space(n_joints: int, continuous: bool) -> spaces.Space:
    """The action space for ``n_joints`` active joints."""
    if continuous:
        return spaces.Box(-1.0, 1.0, shape=(n_joints,), dtype=np.float32)
    return spaces.Discrete(2 * n_joints)


def index_to_increments(index: int, n_joints: int, delta: float = DEFAULT_DELTA) -> np.ndarray:
    """Joint increments (rad, float32) for discrete action ``index``."""
    index = int(index)
    if not 0 <= index < 2 * n_joints:
        raise ValueError(f"action index {index} is outside 0..{2 * n_joints - 1} for {n_joints} joints")
    inc = np.zeros(n_joints, dtype=np.float32)
    inc[index // 2] = delta if index % 2 == 0 else -delta
    return inc


def increments_to_index(increments: np.ndarray, delta: float = DEFAULT_DELTA) -> int:
    """The discrete action whose increment is nearest to ``increments`` (the largest component wins)."""
    inc = np.asarray(increments, dtype=np.float64).reshape(-1)
    i = int(np.argmax(np.abs(inc)))
    if abs(inc[i]) < 0.5 * delta:
        raise ValueError(f"increments {inc.tolist()} move no joint by at least delta/2 = {delta / 2:g} rad")
    return 2 * i + (0 if inc[i] > 0 else 1)


def to_increments(action, n_joints: int, continuous: bool, delta: float = DEFAULT_DELTA) -> np.ndarray:
    """Joint increments (rad, float32) for an action of either space."""
    if continuous:
        a = np.clip(np.asarray(action, dtype=np.float32).reshape(n_joints), -1.0, 1.0)
        return (a * delta).astype(np.float32)
    return index_to_increments(int(np.asarray(action).reshape(-1)[0]), n_joints, delta)


def from_increments(increments: np.ndarray, continuous: bool, delta: float = DEFAULT_DELTA):
    """The action of the given space that produces ``increments`` (inverse of :func:`to_increments`)."""
    inc = np.asarray(increments, dtype=np.float32).reshape(-1)
    if continuous:
        return np.clip(inc / delta, -1.0, 1.0).astype(np.float32)
    return increments_to_index(inc, delta)
