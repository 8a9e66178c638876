"""Observation scaling: the one place that turns physical quantities into policy inputs.

An observation is the active joint positions followed by the task's environment state (the
tool-to-goal vector for reach-valve, the normalised valve angle for push-valve), each mapped
linearly from fixed physical bounds to [-1, 1] and clipped. The env, the BC trainer (from dataset
frames) and evaluation all call :func:`scale_observation`, so they can never disagree.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from bc2rl.envs.kinematics import ARM_JOINTS, arm_geometry

#: Bounds of the environment-state quantities, per task (physical units).
ENV_STATE_BOUNDS: dict[str, tuple[float, float]] = {
    "reach": (-0.4, 0.4),  # each component of the tool-to-goal vector, m
    "push": (-1.0, 2.0),  # valve angle normalised: start 0, goal 1
}


@lru_cache(maxsize=64)
def observation_bounds(task: str, active_joints: tuple[int, ...], env_state_dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Physical (low, high) bounds of the observation vector for ``task``."""
    g = arm_geometry()
    idx = [ARM_JOINTS.index(f"joint{j}") for j in active_joints]
    lo_e, hi_e = ENV_STATE_BOUNDS[task]
    low = np.concatenate([g.lower[idx], np.full(env_state_dim, lo_e)])
    high = np.concatenate([g.upper[idx], np.full(env_state_dim, hi_e)])
    low.flags.writeable = high.flags.writeable = False  # shared by the cache
    return low, high


def scale_observation(
    task: str, joint_positions: np.ndarray, env_state: np.ndarray, active_joints: tuple[int, ...]
) -> np.ndarray:
    """Scaled float32 observation in [-1, 1] from raw joint positions (rad) and env state.

    Works on single frames ``(n,)`` and batches ``(N, n)``.
    """
    joint_positions = np.asarray(joint_positions, dtype=np.float64)
    env_state = np.asarray(env_state, dtype=np.float64)
    raw = np.concatenate([joint_positions, env_state], axis=-1)
    low, high = observation_bounds(task, tuple(active_joints), env_state.shape[-1])
    return np.clip(2.0 * (raw - low) / (high - low) - 1.0, -1.0, 1.0).astype(np.float32)
