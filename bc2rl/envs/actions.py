"""The action encoding: the one place that maps actions to commands and back.

Discrete actions follow the thesis: with n active joints there are 2n actions, and index 2i raises
active joint i by ``delta`` while 2i + 1 lowers it. The continuous variant is a Box [-1, 1]^n whose
components are scaled by ``delta``.

Tasks that drive the gripper (``gripper=True``) gain two discrete actions, 2n opens the gripper and
2n + 1 closes it (ROBOTIS's keys ``g`` and ``f``), or one continuous component: above +0.5 opens,
below -0.5 closes, between leaves the gripper as it is.

Datasets store an action as its *command*: the joint increments in radians (one per active joint),
then, with a gripper, the gripper command (+1 open, -1 close, 0 none). So a recording made with
either action space can train either policy.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

#: Joint increment per step, rad (thesis: 0.03 rad).
DEFAULT_DELTA = 0.03
#: Gripper commands in the command vector.
GRIPPER_OPEN_COMMAND, GRIPPER_CLOSE_COMMAND = 1.0, -1.0
#: A continuous gripper component beyond this magnitude opens (+) or closes (-) the gripper.
GRIPPER_THRESHOLD = 0.5


def action_space(n_joints: int, continuous: bool, gripper: bool = False) -> spaces.Space:
    """The action space for ``n_joints`` active joints (and the gripper)."""
    if continuous:
        return spaces.Box(-1.0, 1.0, shape=(n_joints + gripper,), dtype=np.float32)
    return spaces.Discrete(2 * n_joints + 2 * gripper)


def command_size(n_joints: int, gripper: bool = False) -> int:
    """Length of the command vector (the datasets' action)."""
    return n_joints + int(gripper)


def command_names(active_joints: tuple[int, ...], gripper: bool = False) -> list[str]:
    """Names of the command vector's components (the datasets' action feature names)."""
    return [f"joint{j}.delta" for j in active_joints] + (["gripper.command"] if gripper else [])


def index_to_increments(index: int, n_joints: int, delta: float = DEFAULT_DELTA, gripper: bool = False) -> np.ndarray:
    """The command (float32) of discrete action ``index``."""
    index = int(index)
    n_actions = 2 * n_joints + 2 * gripper
    if not 0 <= index < n_actions:
        raise ValueError(f"action index {index} is outside 0..{n_actions - 1} for {n_joints} joints"
                         + (" and the gripper" if gripper else ""))
    cmd = np.zeros(command_size(n_joints, gripper), dtype=np.float32)
    if index >= 2 * n_joints:
        cmd[n_joints] = GRIPPER_OPEN_COMMAND if index == 2 * n_joints else GRIPPER_CLOSE_COMMAND
    else:
        cmd[index // 2] = delta if index % 2 == 0 else -delta
    return cmd


def gripper_command(value: float) -> float:
    """+1 (open), -1 (close) or 0 for a continuous gripper component or a recorded command."""
    if value > GRIPPER_THRESHOLD:
        return GRIPPER_OPEN_COMMAND
    if value < -GRIPPER_THRESHOLD:
        return GRIPPER_CLOSE_COMMAND
    return 0.0


def increments_to_index(increments: np.ndarray, delta: float = DEFAULT_DELTA, gripper: bool = False) -> int:
    """The discrete action nearest to a command: a gripper command wins, else the largest increment."""
    cmd = np.asarray(increments, dtype=np.float64).reshape(-1)
    if gripper:
        g = gripper_command(cmd[-1])
        n = len(cmd) - 1
        if g:
            return 2 * n + (0 if g > 0 else 1)
        cmd = cmd[:-1]
    i = int(np.argmax(np.abs(cmd)))
    if abs(cmd[i]) < 0.5 * delta:
        raise ValueError(f"command {cmd.tolist()} moves no joint by at least delta/2 = {delta / 2:g} rad"
                         + (" and leaves the gripper" if gripper else ""))
    return 2 * i + (0 if cmd[i] > 0 else 1)


def nearest_index(command: np.ndarray, delta: float = DEFAULT_DELTA, gripper: bool = False) -> int:
    """The discrete action whose command lies nearest ``command`` once each component is measured in
    its own unit (joint increments in ``delta``, the gripper command in 1): the largest such component
    decides, with its sign. Unlike :func:`increments_to_index` it never refuses, so it maps any
    policy's output (a LeRobot policy's action vector, say) onto the discrete actions."""
    cmd = np.asarray(command, dtype=np.float64).reshape(-1)
    units = np.r_[np.full(len(cmd) - int(gripper), delta), np.ones(int(gripper))]
    i = int(np.argmax(np.abs(cmd / units)))
    return 2 * i + (0 if cmd[i] >= 0 else 1)


def to_increments(action, n_joints: int, continuous: bool, delta: float = DEFAULT_DELTA,
                  gripper: bool = False) -> np.ndarray:
    """The command (float32: joint increments in rad, then the gripper command) of an action of either space."""
    if continuous:
        a = np.clip(np.asarray(action, dtype=np.float32).reshape(n_joints + gripper), -1.0, 1.0)
        cmd = (a * delta).astype(np.float32)
        if gripper:
            cmd[n_joints] = gripper_command(float(a[n_joints]))
        return cmd
    return index_to_increments(int(np.asarray(action).reshape(-1)[0]), n_joints, delta, gripper)


def from_increments(increments: np.ndarray, continuous: bool, delta: float = DEFAULT_DELTA, gripper: bool = False):
    """The action of the given space that produces a command (inverse of :func:`to_increments`)."""
    cmd = np.asarray(increments, dtype=np.float32).reshape(-1)
    if continuous:
        a = np.clip(cmd / delta, -1.0, 1.0).astype(np.float32)
        if gripper:
            a[-1] = gripper_command(float(cmd[-1]))
        return a
    return increments_to_index(cmd, delta, gripper)
