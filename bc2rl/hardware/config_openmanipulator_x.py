"""The OpenManipulator-X's LeRobot config: ``--robot.type=openmanipulator_x`` in LeRobot's scripts."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from lerobot.cameras import CameraConfig
from lerobot.robots.config import RobotConfig

from bc2rl.hardware.setup import DEFAULT_IDS, ArmSetup


@RobotConfig.register_subclass("openmanipulator_x")
@dataclass
class OpenManipulatorXConfig(RobotConfig):
    """ROBOTIS OpenManipulator-X (five XM430-W350-T) on a U2D2 or OpenCR.

    ``max_relative_target`` caps each command's move per joint (rad) relative to the present
    position; joint limits (the URDF's) are enforced on every command whatever it is.
    """

    port: str = "/dev/ttyUSB0"
    baudrate: int = 1_000_000
    ids: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_IDS))
    max_relative_target: float | None = 0.1
    gripper_current: int = 200
    release_on_disconnect: bool = False
    #: The latency (ms) dynamixel-sdk allows for in each answer's timeout (its own default: 16).
    latency_timer_ms: int = 16
    #: A Dynamixel on the valve's axle, torque off, on the arm's bus (its ID), read as ``valve.pos`` (rad).
    valve_id: int | None = None
    valve_zero_ticks: int = 2048
    valve_direction: int = 1
    cameras: dict[str, CameraConfig] = field(default_factory=dict)

    @classmethod
    def from_setup(cls, arm: ArmSetup, calibration_dir=None, **overrides) -> "OpenManipulatorXConfig":
        """The config a setup file's ``arm`` section gives."""
        calibration_dir = calibration_dir or arm.calibration_dir
        return cls(id=arm.id, calibration_dir=None if calibration_dir is None else Path(calibration_dir), port=arm.port, baudrate=arm.baudrate,
                   ids=dict(arm.ids), max_relative_target=arm.max_step, gripper_current=arm.gripper_current,
                   release_on_disconnect=arm.release_on_disconnect, latency_timer_ms=arm.latency_timer_ms, **overrides)
