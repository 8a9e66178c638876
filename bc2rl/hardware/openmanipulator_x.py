"""The real OpenManipulator-X as a LeRobot ``Robot`` on LeRobot's own Dynamixel bus.

Radians in and out, as the simulated arm: a joint's angle is (ticks - 2048) · 2π / 4096, the
OpenManipulator-X's zero (LeRobot's degree mode centres on 2047.5, so positions are read and
written raw and converted here). The gripper is in metres of finger travel, as in the URDF.

Safety, in the order a command meets it (docs/REAL.md):
- every command is checked before it is written: finite, inside the URDF's joint limits (clamped
  to them) and at most ``max_relative_target`` (rad) from the present position (capped);
- the servos' own position limits are set to the URDF's at calibration, so a joint refuses to
  leave them even if a bad goal got through;
- torque: on connect the goals are set to the present positions before torque comes on, so the
  arm does not jump; on disconnect, Ctrl-C or any fault the arm **holds** (goals = present
  positions, torque on): released, joint2 and joint3 fall under gravity. Torque comes off only on
  :meth:`OpenManipulatorX.release`, or on disconnect with ``release_on_disconnect`` where the arm
  rests in its rest pose (:data:`REST_POSE`);
- a servo's hardware error (overload, overheating, voltage, ...) is read every observation and
  raised as :class:`RobotFault` naming the servo; X-series servos switch their own torque off on
  such an error, so the others are held and the faulty one is reported.
"""

from __future__ import annotations

import logging
import math
import time
from contextlib import contextmanager
from functools import cached_property

import numpy as np
from lerobot.motors import Motor, MotorCalibration, MotorNormMode
from lerobot.motors.dynamixel import DynamixelMotorsBus, OperatingMode
from lerobot.robots.robot import Robot

from bc2rl.envs.actuator import GRIPPER_M_PER_RAD, OMX_JOINT_SETTINGS, TIME_BASED, capped
from bc2rl.envs.kinematics import arm_geometry
from bc2rl.envs.robot import GRIPPER_CLOSED, GRIPPER_OPEN
from bc2rl.hardware.config_openmanipulator_x import OpenManipulatorXConfig
from bc2rl.messages import first_line

logger = logging.getLogger(__name__)

MODEL = "xm430-w350"
TICKS_PER_TURN = 4096
ZERO_TICKS = 2048
ARM = ("joint1", "joint2", "joint3", "joint4")
#: The folded pose the arm rests in, unloaded (ROBOTIS's "home" pose), rad.
REST_POSE = np.array([0.0, -1.05, 0.35, 0.70])
#: How close to REST_POSE (rad, every joint) the arm must be for torque to come off on disconnect.
REST_TOLERANCE = 0.1
#: ROBOTIS's joint settings: position mode with a time-based profile, its PID and profile values.
JOINT_SETTINGS = dict(OMX_JOINT_SETTINGS)
TIME_BASED_PROFILE = TIME_BASED  # Drive_Mode bit 2
#: The settings in EEPROM (written only by calibrate, torque off): joints in position mode, the
#: gripper in current-based position mode, all with a time-based profile and no return delay.
EEPROM_SETTINGS = {m: {"Operating_Mode": (OperatingMode.CURRENT_POSITION if m == "gripper" else OperatingMode.POSITION).value,
                       "Drive_Mode": TIME_BASED_PROFILE, "Return_Delay_Time": 0} for m in (*ARM, "gripper")}
#: Sync reads tried before the bus counts as lost (a missed answer is retried once its stale bytes are dropped).
READ_TRIES = 3
#: After a missed answer the line is drained until it has been quiet this long (s), at most DRAIN_MOST: an
#: answer that comes after dynamixel-sdk gave up on it would otherwise be read as the next exchange's.
DRAIN_QUIET, DRAIN_MOST = 0.01, 0.2
#: Hardware_Error_Status bits (X-series e-manual).
HARDWARE_ERRORS = {0x01: "input voltage", 0x04: "overheating", 0x08: "motor encoder", 0x10: "electrical shock",
                   0x20: "overload"}


class RobotFault(RuntimeError):
    """The arm cannot go on (a servo's error, a lost bus, an unverified calibration); one line."""


try:  # a port that vanished (the adapter unplugged): the OS's EIO, or termios's from dynamixel-sdk's clearPort
    import termios

    PORT_ERRORS: tuple[type[BaseException], ...] = (OSError, termios.error)
except ImportError:  # not on POSIX
    PORT_ERRORS = (OSError,)


def rad_to_ticks(q: float) -> int:
    return int(round(ZERO_TICKS + q * TICKS_PER_TURN / (2 * math.pi)))


def ticks_to_rad(ticks: float) -> float:
    return (float(ticks) - ZERO_TICKS) * 2 * math.pi / TICKS_PER_TURN


def gripper_to_ticks(metres: float) -> int:
    return rad_to_ticks(metres / GRIPPER_M_PER_RAD)


def ticks_to_gripper(ticks: float) -> float:
    return ticks_to_rad(ticks) * GRIPPER_M_PER_RAD


def port_handler(port: str, latency_ms: int):
    """dynamixel-sdk's PortHandler for ``port``, its answers' timeouts allowing for ``latency_ms`` of
    USB adapter latency instead of the SDK's global 16 (34 ms at 1 Mbps)."""
    import dynamixel_sdk as dxl

    class PortHandler(dxl.PortHandler):
        def setPacketTimeout(self, packet_length):  # noqa: N802 (the SDK's name)
            self.packet_start_time = self.getCurrentTime()
            self.packet_timeout = self.tx_time_per_byte * packet_length + 2.0 * latency_ms + 2.0

    return PortHandler(port)


def describe_hardware_error(bits: int) -> str:
    names = [name for bit, name in HARDWARE_ERRORS.items() if bits & bit]
    return f"{', '.join(names) or 'unknown'} (Hardware_Error_Status 0x{bits:02x})"


def limits() -> dict[str, tuple[float, float]]:
    """Each motor's limits in the units it is commanded in: the URDF's joint limits (rad), the gripper's stroke (m)."""
    g = arm_geometry()
    out = {name: (float(lo), float(hi)) for name, lo, hi in zip(ARM, g.lower, g.upper)}
    out["gripper"] = (GRIPPER_CLOSED, GRIPPER_OPEN)
    return out


def to_ticks(name: str, value: float) -> int:
    return gripper_to_ticks(value) if name == "gripper" else rad_to_ticks(value)


def from_ticks(name: str, ticks: float) -> float:
    return ticks_to_gripper(ticks) if name == "gripper" else ticks_to_rad(ticks)


class OpenManipulatorX(Robot):
    """ROBOTIS OpenManipulator-X: joint1..joint4 and the gripper, radians (gripper: metres)."""

    config_class = OpenManipulatorXConfig
    name = "openmanipulator_x"

    def __init__(self, config: OpenManipulatorXConfig) -> None:
        super().__init__(config)
        self.config = config
        motors = {name: Motor(config.ids[name], MODEL, MotorNormMode.DEGREES) for name in (*ARM, "gripper")}
        if config.valve_id is not None:
            motors["valve"] = Motor(config.valve_id, MODEL, MotorNormMode.DEGREES)
        self.bus = DynamixelMotorsBus(port=config.port, motors=motors, calibration=self._arm_calibration())
        if config.latency_timer_ms != 16:  # the bus's port, and the group readers and writers built on it
            import dynamixel_sdk as dxl

            bus = self.bus
            bus.port_handler = port_handler(config.port, config.latency_timer_ms)
            bus.sync_reader = dxl.GroupSyncRead(bus.port_handler, bus.packet_handler, 0, 0)
            bus.sync_writer = dxl.GroupSyncWrite(bus.port_handler, bus.packet_handler, 0, 0)
        self.limits = limits()
        self.last_observation: dict[str, float] = {}
        self.unverified: str | None = None  # why commands are refused until calibrate() (None: verified)
        from lerobot.cameras.utils import make_cameras_from_configs

        self.cameras = make_cameras_from_configs(config.cameras)

    def _arm_calibration(self) -> dict[str, MotorCalibration]:
        return {k: v for k, v in self.calibration.items() if k != "valve"}

    @property
    def motors(self) -> tuple[str, ...]:
        return (*ARM, "gripper")

    @cached_property
    def observation_features(self) -> dict:
        feats = {f"{m}.pos": float for m in self.motors}
        if self.config.valve_id is not None:
            feats["valve.pos"] = float
        return {**feats, **{cam: (c.height, c.width, 3) for cam, c in self.config.cameras.items()}}

    @cached_property
    def action_features(self) -> dict:
        return {f"{m}.pos": float for m in self.motors}

    @property
    def is_connected(self) -> bool:
        return self.bus.is_connected and all(cam.is_connected for cam in self.cameras.values())

    # --------------------------------------------------------------------------- connection
    def connect(self, calibrate: bool = True) -> None:
        """Open the bus (LeRobot's handshake pings every ID and checks its model number), check the
        calibration, configure the servos and hold the present pose with torque on.

        A calibration that is missing or does not match the servos is run where ``calibrate``;
        otherwise the arm stays as it is, torque untouched, and refuses every command until
        :meth:`calibrate` (what ``lerobot-calibrate`` calls next) has verified it."""
        from lerobot.utils.errors import DeviceAlreadyConnectedError

        if self.is_connected:
            raise DeviceAlreadyConnectedError(f"{self} already connected")
        self.bus.port_handler.baudrate = self.config.baudrate
        for attempt in range(READ_TRIES):  # a ping missed once (a busy USB adapter) is not a missing servo
            try:
                self.bus.connect()
                break
            except (ConnectionError, RuntimeError) as e:
                alarmed = self._alarmed_servo() if "Missing motor IDs" in str(e) else None
                if self.bus.port_handler.is_open:
                    self.bus.port_handler.closePort()
                if alarmed is not None:
                    raise RobotFault(alarmed) from None
                if attempt == READ_TRIES - 1 or "Missing motor IDs" not in str(e):
                    raise RobotFault(_first_problem(str(e) or repr(e.__cause__), self.config.port)) from None
            except PORT_ERRORS as e:  # the adapter unplugged mid-handshake: termios's EIO (a wrong port is above)
                self._close_port()
                raise RobotFault(_port_gone(self.config.port, e)) from None
        try:
            with self._port():
                self.bus.set_baudrate(self.config.baudrate)
            self.unverified = None if self.is_calibrated else (
                f"the calibration of '{self.id}' ({self.calibration_fpath}) "
                f"{'does not match the servos' if self.calibration else 'is missing'}: run "
                f"`lerobot-calibrate --robot.type={self.name} --robot.port={self.config.port} --robot.id={self.id}`"
                " (or `python cli.py robot calibrate SETUP`)")
            if self.unverified and calibrate:
                self.calibrate()
            elif not self.unverified:
                self.configure()
        except BaseException:
            if self.bus.is_connected:
                self._close_port()
            raise
        for cam in self.cameras.values():
            cam.connect()
        _CONNECTED[self.id] = self
        logger.info("%s connected", self)

    def _alarmed_servo(self) -> str | None:
        """Why the handshake missed a servo that does answer, its status's alert bit up (LeRobot counts such a
        servo as missing): its hardware error, in one line; None if every missing servo is silent."""
        if not self.bus.port_handler.is_open:
            return None
        from lerobot.motors.dynamixel.tables import X_SERIES_CONTROL_TABLE

        address = X_SERIES_CONTROL_TABLE["Hardware_Error_Status"][0]
        for m, motor in self.bus.motors.items():
            _, comm, error = self.bus.packet_handler.ping(self.bus.port_handler, motor.id)
            if comm == 0 and error & 0x80:  # COMM_SUCCESS, the alert bit
                bits, comm, _ = self.bus.packet_handler.read1ByteTxRx(self.bus.port_handler, motor.id, address)
                what = describe_hardware_error(bits) if comm == 0 else "a hardware error"
                return (f"servo {motor.id} ({m}) reports {what}: it keeps its torque off until the arm is power-cycled; "
                        "find the cause, power-cycle it, then `python cli.py robot check SETUP`")
        return None

    @property
    def is_calibrated(self) -> bool:
        arm = self._arm_calibration()
        if set(arm) != set(self.motors):
            return False
        with self._port():
            found = self.bus.read_calibration()
        return arm == {k: v for k, v in found.items() if k in self.motors}

    def calibrate(self) -> None:
        """Write the servos' settings that live in EEPROM (operating modes, the time-based profile,
        the shortest return delay, the URDF's joint limits and the gripper's stroke as position
        limits), keep their homing offsets, and save the calibration where LeRobot keeps them.

        EEPROM is written with torque off, so the operator supports the arm first (it is asked). The
        OpenManipulator-X leaves ROBOTIS calibrated (2048 ticks is 0 rad); the present angles are
        shown for the operator to confirm before anything is saved. Then the arm holds its pose.
        """
        print(f"Calibrating {self}: torque goes off while the servos' settings are written; support the arm.")
        self._exchange(self.bus.disable_torque, list(self.motors), num_retry=2)
        offsets = self._sync_read("Homing_Offset", list(self.motors))
        present = self.present_positions()
        print("The arm reads (rad; gripper m) " + ", ".join(f"{m} {present[m]:+.3f}" for m in self.motors))
        print("With every joint at 0 rad the arm stands straight up (docs/REAL.md, \"Calibration\").")
        answer = input("Do these angles match the arm? [y/N] ").strip().lower()
        if answer not in ("y", "yes"):
            raise RobotFault("calibration not confirmed: set the servos' zero with ROBOTIS's DYNAMIXEL Wizard "
                             "(2048 ticks at 0 rad) or fix the assembly, then calibrate again")
        calibration = {}
        for m in self.motors:
            lo, hi = (int(np.clip(to_ticks(m, v), 0, TICKS_PER_TURN - 1)) for v in self.limits[m])
            calibration[m] = MotorCalibration(id=self.bus.motors[m].id, drive_mode=TIME_BASED_PROFILE,
                                              homing_offset=int(offsets[m]), range_min=min(lo, hi), range_max=max(lo, hi))
        for m, settings in EEPROM_SETTINGS.items():
            for reg, value in settings.items():
                self._write(reg, m, value)
        for m, cal in calibration.items():  # as the bus's write_calibration, each exchange retried
            for reg, value in (("Homing_Offset", cal.homing_offset), ("Min_Position_Limit", cal.range_min),
                               ("Max_Position_Limit", cal.range_max)):
                self._write(reg, m, value)
        self.bus.calibration = calibration
        self.calibration = {**self.calibration, **calibration}
        self._save_calibration()
        print(f"Calibration saved to {self.calibration_fpath}")
        self.unverified = None
        self.configure()

    def configure(self) -> None:
        """Check the EEPROM settings calibration wrote (never switching torque off: the arm would drop),
        write ROBOTIS's RAM settings (PID, profile, the gripper's goal current), then hold the pose."""
        for m, settings in EEPROM_SETTINGS.items():
            for reg, value in settings.items():
                found = self._exchange(self.bus.read, reg, m, normalize=False)
                if found != value:
                    raise RobotFault(f"servo {self.bus.motors[m].id} ({m}) has {reg} {found}, not {value}: run "
                                     f"`lerobot-calibrate --robot.type={self.name} --robot.port={self.config.port} "
                                     f"--robot.id={self.id}`, which writes it (torque off: support the arm)")
        for m in ARM:
            for reg, value in JOINT_SETTINGS.items():
                self._write(reg, m, value)
        self._write("Goal_Current", "gripper", int(self.config.gripper_current))
        if self.config.valve_id is not None:  # the valve's servo is an encoder: never under torque
            with self._port():
                self.bus.disable_torque("valve")
        self.hold()

    @contextmanager
    def _port(self):
        """Bus traffic whose port may vanish (the USB adapter unplugged): one RobotFault, naming the port."""
        try:
            yield
        except PORT_ERRORS as e:
            raise RobotFault(_port_gone(self.config.port, e)) from None

    def _close_port(self) -> None:
        try:
            self.bus.port_handler.closePort()
        except PORT_ERRORS:  # already gone with its adapter
            pass

    def _exchange(self, fn, *args, **kwargs):
        """One answered exchange (a read, or a write that waits for its status), tried again where an
        answer is missed, after dropping its stale bytes (the next exchange would take them for its own)."""
        with self._port():
            for attempt in range(READ_TRIES):
                try:
                    return fn(*args, **kwargs)
                except ConnectionError as e:
                    self._drain()
                    if attempt == READ_TRIES - 1:
                        raise RobotFault(f"the servos on {self.config.port} stopped answering ({_sdk_reason(e)}): "
                                         "check the cable and the 12 V supply") from None

    def _drain(self) -> None:
        """Drop what the line holds until it has been quiet DRAIN_QUIET s (at most DRAIN_MOST s)."""
        ser = self.bus.port_handler.ser
        ser.reset_input_buffer()
        quiet_since, end = time.monotonic(), time.monotonic() + DRAIN_MOST
        while time.monotonic() < end and time.monotonic() - quiet_since < DRAIN_QUIET:
            time.sleep(DRAIN_QUIET / 4)
            if ser.in_waiting:
                ser.reset_input_buffer()
                quiet_since = time.monotonic()

    def _write(self, register: str, motor: str, value: int) -> None:
        self._exchange(self.bus.write, register, motor, value, normalize=False)

    def hold(self) -> None:
        """Stop where the arm is: every goal set to the present position, then torque on."""
        present = self._sync_read("Present_Position", list(self.motors))
        with self._port():
            self.bus.sync_write("Goal_Position", present, normalize=False)
        self._exchange(self.bus.enable_torque, list(self.motors), num_retry=2)

    def release(self) -> None:
        """Torque off on every servo: the arm falls unless it rests or is held by hand."""
        with self._port():
            self.bus.disable_torque(list(self.motors), num_retry=2)

    def disconnect(self) -> None:
        """Hold and close the bus; torque comes off only with ``release_on_disconnect`` in the rest pose."""
        from lerobot.utils.errors import DeviceNotConnectedError

        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self} is not connected")
        _CONNECTED.pop(self.id, None)
        try:
            if self.unverified:  # never configured: torque stays as it was found
                pass
            elif self.config.release_on_disconnect and self.at_rest():
                self.release()
                logger.info("%s rests: torque off", self)
            else:
                self.hold()
        except (ConnectionError, RuntimeError) as e:  # the bus is gone: the servos keep their last goals
            logger.warning("%s: could not hold on disconnect (%s)", self, str(e).splitlines()[0])
        finally:
            self._close_port()
            for cam in self.cameras.values():
                cam.disconnect()

    def require_calibration(self) -> None:
        """Refuse (RobotFault) an arm whose calibration has not been verified."""
        if self.unverified:
            raise RobotFault(self.unverified)

    def at_rest(self) -> bool:
        present = self.present_positions()
        return bool(np.all(np.abs(np.array([present[m] for m in ARM]) - REST_POSE) <= REST_TOLERANCE))

    # --------------------------------------------------------------------------- reading
    def _sync_read(self, register: str, motors: list[str]) -> dict[str, int]:
        with self._port():
            for attempt in range(READ_TRIES):
                try:
                    return self.bus.sync_read(register, motors, normalize=False)
                except (ConnectionError, IndexError) as e:
                    # A late answer stays in the input buffer, where the next exchange would take it for its own:
                    # a shorter one (another register's) even reads past its end in dynamixel-sdk's getData.
                    self._drain()
                    if attempt == READ_TRIES - 1:
                        reason = _sdk_reason(e) if isinstance(e, ConnectionError) else "an answer of the wrong length"
                        raise RobotFault(f"the servos on {self.config.port} stopped answering ({reason}): the arm "
                                         "holds its last goals; check the cable and the 12 V supply") from None
        raise AssertionError("unreachable")

    def present_positions(self) -> dict[str, float]:
        """Present positions: joints in rad, the gripper in m (and the valve's encoder, rad)."""
        motors = list(self.bus.motors)
        raw = self._sync_read("Present_Position", motors)
        out = {m: from_ticks(m, raw[m]) for m in self.motors}
        if "valve" in raw:
            out["valve"] = (raw["valve"] - self.config.valve_zero_ticks) * 2 * math.pi / TICKS_PER_TURN * self.config.valve_direction
        return out

    def check_errors(self) -> None:
        """Raise :class:`RobotFault` if a servo reports a hardware error."""
        errors = {m: bits for m, bits in self._sync_read("Hardware_Error_Status", list(self.bus.motors)).items() if bits}
        if errors:  # read again on a quiet line: a servo's error stays set, a stale answer's bytes do not
            self._drain()
            errors = self._sync_read("Hardware_Error_Status", list(errors))
        for m, bits in errors.items():
            if bits:
                raise RobotFault(f"servo {self.bus.motors[m].id} ({m}) reports {describe_hardware_error(bits)}: it has "
                                 "switched its torque off; the others hold. Power-cycle the arm after finding the cause")

    def check_torque(self) -> None:
        """Raise :class:`RobotFault` if a servo's torque is off where this session switched it on: a dip of the
        12 V supply reboots the servos with torque off and their RAM settings lost, and the arm may have
        dropped. Nothing more is sent (nor is torque switched back on, not even on disconnect) until a new
        session has checked the arm."""
        if self.unverified:
            raise RobotFault(self.unverified)
        off = [m for m, on in self._sync_read("Torque_Enable", list(self.motors)).items() if not on]
        if off:
            ids = ", ".join(f"{self.bus.motors[m].id} ({m})" for m in off)
            self.unverified = (f"servo {ids} {'has' if len(off) == 1 else 'have'} torque off, which bc2rl did not "
                               "switch off: a power dip rebooted them, or they shut down; the arm may have dropped and "
                               "nothing more is sent. Check the 12 V supply, then `python cli.py robot check SETUP` "
                               "before a new session")
            raise RobotFault(self.unverified)

    def read_state(self) -> dict[str, dict[str, float]]:
        """Positions, whether each motor moves (its Moving flag) and the gripper's current (raw units)."""
        self.check_errors()
        motors = list(self.motors)
        positions = self.present_positions()
        moving = self._sync_read("Moving", motors)
        current = self._sync_read("Present_Current", ["gripper"])["gripper"]
        self.last_observation = {f"{m}.pos": v for m, v in positions.items()}
        return {"position": positions, "moving": {m: bool(v) for m, v in moving.items()},
                "gripper_current": float(current)}

    def get_observation(self) -> dict:
        self.check_errors()
        obs = {f"{m}.pos": v for m, v in self.present_positions().items()}
        self.last_observation = dict(obs)
        for cam_key, cam in self.cameras.items():
            obs[cam_key] = cam.async_read()
        return obs

    # --------------------------------------------------------------------------- commanding
    def safe_goal(self, action: dict[str, float], present: dict[str, float] | None = None) -> dict[str, float]:
        """The goal :meth:`send_action` writes for ``action``: each value inside its limits and at most
        ``max_relative_target`` from the present position (ValueError for a missing or non-finite value)."""
        goal = {}
        for key, value in action.items():
            m = key.removesuffix(".pos")
            if m not in self.motors:
                raise ValueError(f"action {key!r} is not one of {', '.join(self.action_features)}")
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"action {key} = {value}: not a finite position, nothing sent")
            lo, hi = self.limits[m]
            goal[m] = min(max(value, lo), hi)
        cap = self.config.max_relative_target
        if cap is not None:
            present = present or self.present_positions()
            for m in goal:
                if m != "gripper":
                    goal[m] = float(capped(goal[m], present[m], cap))
        return goal

    def send_action(self, action: dict[str, float]) -> dict[str, float]:
        """Write goal positions (rad; gripper m), checked by :meth:`safe_goal`; returns what was sent."""
        from lerobot.utils.errors import DeviceNotConnectedError

        if not self.is_connected:
            raise DeviceNotConnectedError(f"{self} is not connected")
        self.require_calibration()
        goal = self.safe_goal(action)
        try:
            with self._port():
                self.bus.sync_write("Goal_Position", {m: to_ticks(m, v) for m, v in goal.items()}, normalize=False)
        except ConnectionError as e:
            raise RobotFault(f"the goal could not be written on {self.config.port} ({_sdk_reason(e)})") from None
        return {f"{m}.pos": v for m, v in goal.items()}


#: The connected arms of this process by robot id: the keyboard teleoperator starts from one's pose.
_CONNECTED: dict[str | None, OpenManipulatorX] = {}


def connected_robot(robot_id: str | None = None) -> OpenManipulatorX | None:
    """The connected arm called ``robot_id`` in this process (or the only one), if any."""
    if robot_id is not None:
        return _CONNECTED.get(robot_id)
    return next(iter(_CONNECTED.values())) if len(_CONNECTED) == 1 else None


def _port_gone(port: str, e: BaseException) -> str:
    """The one line of a port that went away (its reason's first line: LeRobot's run over several)."""
    reason = (first_line(str(e.args[-1])) if e.args else "") or type(e).__name__
    return (f"the port {port} is gone ({reason}): the USB adapter was unplugged or lost power; the servos keep "
            "their last goals. Plug it back in, then run `python cli.py robot check` on the setup")


def _sdk_reason(e: Exception) -> str:
    text = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
    return text.split("tries. ")[-1].strip()


def _first_problem(text: str, port: str) -> str:
    """One line from LeRobot's multi-line handshake error."""
    lines = [ln.strip(" -") for ln in text.splitlines() if ln.strip()]
    if any("Missing motor IDs" in ln for ln in lines):
        i = next(i for i, ln in enumerate(lines) if "Missing motor IDs" in ln)
        missing = lines[i + 1].split(" (")[0]
        return f"servo ID {missing} does not answer on {port}: check its cable, its ID and the baud rate (`python cli.py robot check SETUP`)"
    if any("incorrect model" in ln for ln in lines):
        i = next(i for i, ln in enumerate(lines) if "incorrect model" in ln)
        return f"servo {lines[i + 1]} on {port}: an OpenManipulator-X has XM430-W350 servos (model 1020)"
    if "Could not connect" in text or "Failed to open" in text:
        return f"cannot open {port}: check the port (`lerobot-find-port`) and that no other program uses it"
    return f"the arm on {port} failed its handshake: {lines[0] if lines else text}"
