"""The joint-increment keyboard as a LeRobot ``Teleoperator``.

LeRobot's scripts hand a teleoperator's action to ``robot.send_action`` unchanged, so the keys'
increments become absolute targets here: they start from the connected arm's present pose (its
last observation, which LeRobot's loops read before each action) and then accumulate, so that a
key press moves a joint by ``delta`` from where it was last told to be and no key holds the pose.
"""

from __future__ import annotations

import numpy as np
from lerobot.teleoperators.teleoperator import Teleoperator

from bc2rl.envs.robot import GRIPPER_CLOSED, GRIPPER_OPEN
from bc2rl.hardware.openmanipulator_x import ARM, connected_robot
from bc2rl.teleop.config_joint_keyboard import JointKeyboardConfig
from bc2rl.teleop.keys import FileKeySource, KeyMap, open_key_source


class JointKeyboard(Teleoperator):
    """Absolute joint targets (rad; gripper m) from one-increment key presses."""

    config_class = JointKeyboardConfig
    name = "joint_keyboard"

    def __init__(self, config: JointKeyboardConfig) -> None:
        super().__init__(config)
        self.config = config
        try:
            joints = tuple(int(j) for j in config.joints.split(","))
        except ValueError:
            raise ValueError(f"--teleop.joints={config.joints!r}: give joint numbers such as 2,3") from None
        if not set(joints) <= {1, 2, 3, 4} or not joints:
            raise ValueError(f"--teleop.joints={config.joints!r}: joints are 1 to 4")
        self.keymap = KeyMap.parse(joints, config.keymap, gripper=config.gripper)
        self.keys = None
        self.target: dict[str, float] | None = None

    @property
    def action_features(self) -> dict:
        return {f"{m}.pos": float for m in (*ARM, "gripper")}

    @property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_connected(self) -> bool:
        return self.keys is not None

    def connect(self, calibrate: bool = True) -> None:
        if self.config.source == "file":
            if not self.config.keys_file:
                raise ValueError("--teleop.source=file needs --teleop.keys_file=F")
            self.keys = FileKeySource(self.config.keys_file)
        else:
            self.keys = open_key_source(self.config.source)

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def _start(self) -> dict[str, float]:
        robot = connected_robot(self.config.robot_id)
        if robot is None or not robot.last_observation:
            raise RuntimeError("joint_keyboard needs a connected openmanipulator_x in this process, observed once "
                               "(LeRobot's teleoperate and record loops do both)")
        return {m: float(robot.last_observation[f"{m}.pos"]) for m in (*ARM, "gripper")}

    def get_action(self) -> dict[str, float]:
        """The targets after at most one key press (none waiting: the same targets)."""
        if self.target is None:
            self.target = self._start()
        key = self.keys.read(0)
        hit = None if key is None else self.keymap.lookup(key)
        if hit is not None and hit[0] == "move":
            joint = f"joint{self.keymap.active_joints[hit[1]]}"
            self.target[joint] += hit[2] * self.config.delta
        elif hit is not None and hit[0] == "gripper":
            self.target["gripper"] = GRIPPER_OPEN if hit[1] > 0 else GRIPPER_CLOSED
        elif hit is not None and hit[0] == "estop":
            raise KeyboardInterrupt  # LeRobot's loops stop on it and disconnect the arm, which holds
        return {f"{m}.pos": float(np.float64(v)) for m, v in self.target.items()}

    def send_feedback(self, feedback: dict) -> None:
        pass

    def disconnect(self) -> None:
        if self.keys is not None:
            self.keys.close()
            self.keys = None
