"""The joint-increment keyboard's LeRobot config: ``--teleop.type=joint_keyboard`` in LeRobot's scripts."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.teleoperators.config import TeleoperatorConfig


@TeleoperatorConfig.register_subclass("joint_keyboard")
@dataclass
class JointKeyboardConfig(TeleoperatorConfig):
    """ROBOTIS's keyboard layout, one joint increment per key press (bc2rl's ``record`` keys).

    ``source``: auto | pynput | terminal | file (with ``keys_file``); ``joints``: the joints the keys
    move (e.g. "2,3"); ``robot_id``: the connected arm whose present pose the targets start from
    (default: the only one connected in this process).
    """

    source: str = "auto"
    keys_file: str | None = None
    joints: str = "1,2,3,4"
    delta: float = 0.03
    gripper: bool = True
    keymap: str | None = None
    robot_id: str | None = None
