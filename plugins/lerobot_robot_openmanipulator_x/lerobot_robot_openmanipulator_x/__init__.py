"""Registers bc2rl's OpenManipulator-X robot and joint keyboard with LeRobot (see bc2rl.hardware)."""

from bc2rl.hardware.config_openmanipulator_x import OpenManipulatorXConfig  # noqa: F401  (registers the robot)
from bc2rl.teleop.config_joint_keyboard import JointKeyboardConfig  # noqa: F401  (registers the teleoperator)
