"""An emulated bus of Dynamixel X-series servos (Protocol 2.0) behind a pseudo-terminal.

The controller side (dynamixel-sdk, LeRobot's ``DynamixelMotorsBus``) opens :attr:`ServoBusEmulator.port`
as if it were a U2D2; a daemon thread reads its instruction packets from the pty's master end and writes
the servos' status packets back. A *plant* (see :class:`Plant`) can drive the servos' present registers
from a physics simulation; without one, a servo with torque on is at its goal position at once.
"""

from __future__ import annotations

import functools
import importlib.util
import logging
import os
import pty
import select
import sys
import termios
import threading
import time
import tty
from collections.abc import Iterable, Sequence
from pathlib import Path
from types import ModuleType
from typing import Protocol

from bc2rl.hardware.protocol import (
    BROADCAST_ID,
    HARDWARE_ALERT,
    MAX_ID,
    Instruction,
    InstructionPacket,
    PacketParser,
    StatusError,
    status_packet,
)

logger = logging.getLogger(__name__)


def _lerobot_tables() -> ModuleType:
    """LeRobot's Dynamixel tables module.

    Importing ``lerobot.motors.dynamixel.tables`` runs ``lerobot.motors``'s package imports (torch among
    them, ~3 s); the tables file itself imports nothing, so it is loaded on its own unless LeRobot's
    package is already imported.
    """
    name = "lerobot.motors.dynamixel.tables"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.find_spec("lerobot")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("lerobot is not installed: its Dynamixel control table is needed")
    path = Path(next(iter(spec.submodule_search_locations))) / "motors" / "dynamixel" / "tables.py"
    file_spec = importlib.util.spec_from_file_location("_bc2rl_lerobot_dynamixel_tables", path)
    module = importlib.util.module_from_spec(file_spec)
    file_spec.loader.exec_module(module)
    return module


_tables = _lerobot_tables()

#: {name: (address, size)} of the X-series control table, as LeRobot has it.
REGISTERS: dict[str, tuple[int, int]] = dict(_tables.X_SERIES_CONTROL_TABLE)
#: Registers holding two's-complement values.
SIGNED = frozenset(_tables.X_SERIES_ENCODINGS_TABLE) | {"Velocity_Trajectory", "Position_Trajectory"}
READ_ONLY = frozenset(
    {
        "Model_Number",
        "Model_Information",
        "Firmware_Version",
        "Registered_Instruction",
        "Hardware_Error_Status",
        "Realtime_Tick",
        "Moving",
        "Moving_Status",
        "Present_PWM",
        "Present_Current",
        "Present_Velocity",
        "Present_Position",
        "Velocity_Trajectory",
        "Position_Trajectory",
        "Present_Input_Voltage",
        "Present_Temperature",
    }
)
#: Addresses below this are EEPROM: writable only with torque off.
EEPROM_END = REGISTERS["Torque_Enable"][0]
#: Baud-rate register value -> bits per second (LeRobot's table stops at 4 Mbps).
BAUDRATES: dict[int, int] = {v: k for k, v in _tables.X_SERIES_BAUDRATE_TABLE.items()} | {7: 4_500_000}
OPERATING_MODES = frozenset({0, 1, 3, 4, 5, 16})
EXTENDED_POSITION_RANGE = 1_048_575

#: Power-on values (registers not listed start at 0).
DEFAULTS: dict[str, int] = {
    "Return_Delay_Time": 250,
    "Operating_Mode": 3,
    "Secondary_ID": 255,
    "Protocol_Type": 2,
    "Moving_Threshold": 10,
    "Temperature_Limit": 80,
    "Max_Voltage_Limit": 160,
    "Min_Voltage_Limit": 95,
    "PWM_Limit": 885,
    "Current_Limit": 1193,
    "Acceleration_Limit": 32767,
    "Velocity_Limit": 210,
    "Max_Position_Limit": 4095,
    "Min_Position_Limit": 0,
    "Shutdown": 52,
    "Status_Return_Level": 2,
    "Velocity_I_Gain": 1920,
    "Velocity_P_Gain": 100,
    "Position_D_Gain": 0,
    "Position_I_Gain": 0,
    "Position_P_Gain": 800,
    "Goal_PWM": 885,
    "Goal_Current": 1193,
    "Present_Input_Voltage": 120,
    "Present_Temperature": 35,
}

#: Value ranges (Data Range Error outside) and goal limits (Data Limit Error above the limit register).
_RANGES: dict[str, tuple[int, int]] = {
    "ID": (0, MAX_ID),
    "Baud_Rate": (0, max(BAUDRATES)),
    "Return_Delay_Time": (0, 254),
    "Torque_Enable": (0, 1),
    "LED": (0, 1),
    "Status_Return_Level": (0, 2),
    "Homing_Offset": (-1_044_479, 1_044_479),
    "Max_Position_Limit": (0, 4095),
    "Min_Position_Limit": (0, 4095),
    "PWM_Limit": (0, 885),
    "Current_Limit": (0, 2047),
    "Velocity_Limit": (0, 1023),
}
_GOAL_LIMITS = {"Goal_Velocity": "Velocity_Limit", "Goal_Current": "Current_Limit", "Goal_PWM": "PWM_Limit"}
_NAME_AT: dict[int, str] = {address: name for name, (address, _) in REGISTERS.items()}


def _encode(value: int, size: int, signed: bool) -> bytes:
    if signed:
        value &= (1 << (8 * size)) - 1
    return int(value).to_bytes(size, "little")


def _decode(data: bytes | bytearray, signed: bool) -> int:
    return int.from_bytes(data, "little", signed=signed)


class EmulatedServo:
    """One X-series servo: a control table and the firmware's rules for reading and writing it.

    ``get``/``set`` are the plant's and the tests' side door (no access rules); ``read``/``write`` are what
    an instruction packet does and return a :class:`StatusError` code.
    """

    def __init__(
        self,
        id: int,
        model_number: int = 1020,
        firmware: int = 52,
        *,
        baudrate: int = 1_000_000,
        position: int = 2048,
        table_size: int = 700,
    ) -> None:
        if not 0 <= id <= MAX_ID:
            raise ValueError(f"servo ID must be 0..{MAX_ID}, got {id}")
        baud_values = {bps: value for value, bps in BAUDRATES.items()}
        if baudrate not in baud_values:
            raise ValueError(f"baudrate must be one of {sorted(baud_values)}, got {baudrate}")
        last = max(address + size for address, size in REGISTERS.values())
        if table_size < last:
            raise ValueError(f"table_size must be at least {last}")
        self.table = bytearray(table_size)
        self.model_number = model_number
        self.firmware = firmware
        #: True: the servo hears nothing and answers nothing (dropped off the bus).
        self.silent = False
        self._registered: tuple[int, bytes] | None = None
        self._load_defaults(eeprom=True)
        self.set("ID", id)
        self.set("Baud_Rate", baud_values[baudrate])
        self.set("Present_Position", position)
        self.set("Goal_Position", position)

    def __repr__(self) -> str:
        return f"EmulatedServo(id={self.id}, model_number={self.model_number}, baudrate={self.baudrate})"

    # --- side door -----------------------------------------------------------------------------------------
    @staticmethod
    def locate(key: str | int, size: int | None = None) -> tuple[int, int, bool]:
        """(address, size, signed) of a register name, or of an address (its register's size by default)."""
        if isinstance(key, str):
            if key not in REGISTERS:
                raise KeyError(f"no register {key!r} in the X-series control table")
            address, reg_size = REGISTERS[key]
            return address, size or reg_size, key in SIGNED
        name = _NAME_AT.get(key)
        if size is None:
            if name is None:
                raise ValueError(f"address {key} starts no register: give its size")
            size = REGISTERS[name][1]
        return key, size, name in SIGNED

    def get(self, key: str | int, size: int | None = None) -> int:
        """A register's value (signed registers decoded as two's complement)."""
        address, size, signed = self.locate(key, size)
        return _decode(self.table[address : address + size], signed)

    def set(self, key: str | int, value: int, size: int | None = None) -> None:
        """Store a value, bypassing every access rule (for plants and tests)."""
        address, size, signed = self.locate(key, size)
        self.table[address : address + size] = _encode(value, size, signed or value < 0)

    @property
    def id(self) -> int:
        return self.table[REGISTERS["ID"][0]]

    @property
    def baudrate(self) -> int | None:
        """The bits per second this servo listens at (None for an invalid register value)."""
        return BAUDRATES.get(self.get("Baud_Rate"))

    @property
    def torque_enabled(self) -> bool:
        return bool(self.get("Torque_Enable"))

    @property
    def hardware_error(self) -> int:
        return self.get("Hardware_Error_Status")

    @property
    def return_delay(self) -> float:
        """Seconds between an instruction and this servo's status (Return Delay Time, 2 µs units)."""
        return self.get("Return_Delay_Time") * 2e-6

    @property
    def status_return_level(self) -> int:
        return self.get("Status_Return_Level")

    def set_hardware_error(self, bits: int) -> None:
        """Raise hardware-error bits (e.g. 0x04 overheating, 0x20 overload; 0 clears): torque goes off."""
        self.set("Hardware_Error_Status", bits & 0xFF)
        if bits:
            self.set("Torque_Enable", 0)

    def reboot(self) -> None:
        """As the REBOOT instruction: hardware error cleared, RAM back to power-on values, position kept."""
        position = self.get("Present_Position")
        self._load_defaults(eeprom=False)
        self.set("Present_Position", position)
        self.set("Goal_Position", position)
        self._registered = None

    def factory_reset(self, option: int = 0xFF) -> None:
        """As FACTORY_RESET: 0xFF everything (ID 1, 57600 bps), 0x01 all but the ID, 0x02 all but ID and baud."""
        keep_id, keep_baud = self.id, self.get("Baud_Rate")
        position = self.get("Present_Position")
        self._load_defaults(eeprom=True)
        self.set("ID", keep_id if option in (0x01, 0x02) else 1)
        self.set("Baud_Rate", keep_baud if option == 0x02 else 1)
        self.set("Present_Position", position)
        self.set("Goal_Position", position)
        self._registered = None

    def _load_defaults(self, eeprom: bool) -> None:
        start = 0 if eeprom else EEPROM_END
        self.table[start:] = bytes(len(self.table) - start)
        for name, value in DEFAULTS.items():
            if REGISTERS[name][0] >= start:
                self.set(name, value)
        if eeprom:
            self.set("Model_Number", self.model_number)
            self.set("Firmware_Version", self.firmware)

    # --- the firmware's rules ------------------------------------------------------------------------------
    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """(error, data) of a READ; unnamed bytes inside the table read as they are (zeros)."""
        if length == 0:
            return StatusError.DATA_LENGTH, b""
        if address + length > len(self.table):
            return StatusError.DATA_RANGE, b""
        return StatusError.NONE, bytes(self.table[address : address + length])

    def check_write(self, address: int, data: bytes) -> int:
        """The error a WRITE of ``data`` at ``address`` would get (0 if it would be accepted)."""
        end = address + len(data)
        if not data:
            return StatusError.DATA_LENGTH
        if end > len(self.table):
            return StatusError.DATA_RANGE
        names = []
        position = address
        while position < end:
            name = _NAME_AT.get(position)
            if name is None:
                covering = [n for n, (a, s) in REGISTERS.items() if a < position < a + s]
                return StatusError.DATA_LENGTH if covering else StatusError.ACCESS
            size = REGISTERS[name][1]
            if position + size > end:
                return StatusError.DATA_LENGTH
            names.append(name)
            position += size
        if any(name in READ_ONLY for name in names):
            return StatusError.ACCESS
        if address < EEPROM_END and self.torque_enabled:
            return StatusError.ACCESS
        new = bytearray(self.table)
        new[address:end] = data
        return next((e for e in (self._check_value(name, new) for name in names) if e), StatusError.NONE)

    def _check_value(self, name: str, new: bytearray) -> int:
        def value(register: str) -> int:
            a, s = REGISTERS[register]
            return _decode(new[a : a + s], register in SIGNED)

        v = value(name)
        if name in _RANGES and not _RANGES[name][0] <= v <= _RANGES[name][1]:
            return StatusError.DATA_RANGE
        if name == "Operating_Mode" and v not in OPERATING_MODES:
            return StatusError.DATA_RANGE
        if name == "Torque_Enable" and v and self.hardware_error:
            return StatusError.RESULT_FAIL
        if name == "Goal_Position":
            if value("Operating_Mode") == 3:
                if not value("Min_Position_Limit") <= v <= value("Max_Position_Limit"):
                    return StatusError.DATA_LIMIT
            elif abs(v) > EXTENDED_POSITION_RANGE:
                return StatusError.DATA_RANGE
        if name in _GOAL_LIMITS and abs(v) > value(_GOAL_LIMITS[name]):
            return StatusError.DATA_LIMIT
        return StatusError.NONE

    def write(self, address: int, data: bytes) -> int:
        """A WRITE: stores ``data`` if :meth:`check_write` accepts it; returns the error code."""
        error = self.check_write(address, data)
        if error == StatusError.NONE:
            self.table[address : address + len(data)] = data
        return error

    def reg_write(self, address: int, data: bytes) -> int:
        """A REG_WRITE: checked now, stored until ACTION."""
        error = self.check_write(address, data)
        if error == StatusError.NONE:
            self._registered = (address, bytes(data))
            self.set("Registered_Instruction", 1)
        return error

    def take_registered(self) -> tuple[int, bytes] | None:
        """The pending REG_WRITE (cleared), or None."""
        registered, self._registered = self._registered, None
        self.set("Registered_Instruction", 0)
        return registered


class Plant(Protocol):
    """What drives the servos' physics. Both hooks are called with the bus's lock held."""

    def on_write(self, servo: EmulatedServo, address: int, data: bytes) -> None:
        """After every accepted write (WRITE, SYNC_WRITE, BULK_WRITE, ACTION) to ``servo``'s table."""

    def before_read(self, servos: Sequence[EmulatedServo]) -> None:
        """Before every READ / SYNC_READ / BULK_READ, with the servos about to answer, in answer order."""


class InstantPlant:
    """The plant used when none is set: a servo with torque on is at its goal, still."""

    def on_write(self, servo: EmulatedServo, address: int, data: bytes) -> None:
        pass

    def before_read(self, servos: Sequence[EmulatedServo]) -> None:
        for servo in servos:
            if servo.torque_enabled:
                servo.set("Present_Position", servo.get("Goal_Position"))
                servo.set("Present_Velocity", 0)
                servo.set("Present_Current", 0)
                servo.set("Moving", 0)


_INSTANT = InstantPlant()
_SPEEDS: dict[int, int] = {
    getattr(termios, name): int(name[1:]) for name in dir(termios) if name[:1] == "B" and name[1:].isdigit()
}
_ANSWERED_AT_LEVEL = {0: {Instruction.PING}, 1: {Instruction.PING, Instruction.READ}}


class Periodic:
    """A daemon thread calling :meth:`tick` every ``period`` s on a fixed schedule (a late tick does not
    shift the next ones) from :meth:`start` until :meth:`stop_ticking`, or until a tick returns False."""

    period = 0.1
    thread_name = "emulated-device"

    def tick(self) -> bool | None:
        raise NotImplementedError

    def _ticks(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            if self.tick() is False:
                return
            next_t += self.period
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def start(self):
        if getattr(self, "_thread", None) is None:
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._ticks, daemon=True, name=self.thread_name)
            self._thread.start()
        return self

    def stop_ticking(self, timeout: float = 2.0) -> None:
        if getattr(self, "_thread", None) is not None:
            self._stop.set()
            self._thread.join(timeout=timeout)


def open_pty(speed: int) -> tuple[int, int, str]:
    """A raw pseudo-terminal at termios ``speed``: (its master end, non-blocking; its slave end; the slave's name)."""
    master, slave = pty.openpty()
    try:
        tty.setraw(master)
        tty.setraw(slave)
        attrs = termios.tcgetattr(slave)
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        return master, slave, os.ttyname(slave)
    except BaseException:
        os.close(master)
        os.close(slave)
        raise


def termios_speed(baudrate: int) -> int:
    """termios's constant for ``baudrate`` bps (ValueError where it has none)."""
    speed = {bps: const for const, bps in _SPEEDS.items()}.get(baudrate)
    if speed is None:
        raise ValueError(f"no termios speed for {baudrate} bps")
    return speed


def make_link(target: str, link: str) -> str:
    """Point the symlink ``link`` at the pty ``target`` (returned: ``link``); a stale link to a pty is
    replaced, anything else refused (ValueError): a live link elsewhere is someone's real device."""
    if os.path.lexists(link):
        if not os.path.islink(link):
            raise ValueError(f"{link} exists and is not a symlink: refusing to replace it")
        current = os.readlink(link)
        if os.path.exists(link) and not current.startswith("/dev/pts/"):
            raise ValueError(f"{link} is a symlink to {current}, not to an emulator's pty: refusing to replace it")
    # Made aside and renamed over: replacing a stale link is atomic for whoever opens it meanwhile.
    tmp = f"{link}.{os.getpid()}.{threading.get_ident()}.tmp"
    try:
        os.symlink(target, tmp)
        os.replace(tmp, link)
    except OSError as e:
        if os.path.islink(tmp):
            os.unlink(tmp)
        if isinstance(e, PermissionError):
            raise ValueError(f"cannot create the symlink {link}: {e}") from e
        raise
    return link


def remove_link(link: str | None, target: str) -> None:
    """Remove the symlink ``link`` if it still points at ``target`` (another emulator may have taken it over)."""
    if link and os.path.islink(link) and os.readlink(link) == target:
        os.unlink(link)


class ServoBusEmulator:
    """Servos on a pseudo-terminal; ``with ServoBusEmulator([EmulatedServo(11), ...]) as bus:`` serves them.

    ``servos`` may mix :class:`EmulatedServo` objects and IDs. ``link`` (e.g. ``/tmp/omx``) becomes a
    symlink to the pty, removed on close. ``baudrate`` is the line speed the pty starts at (the SDK sets its
    own when it opens the port); a servo answers only when its Baud Rate register matches the pty's current
    speed. ``response_delay`` (s, settable while serving) delays each instruction's first status packet,
    counted from when the instruction was heard. ``plant`` (settable too) drives the present registers;
    None means :class:`InstantPlant`.
    """

    def __init__(
        self,
        servos: Iterable[EmulatedServo | int] = (),
        *,
        link: str | os.PathLike[str] | None = None,
        baudrate: int = 1_000_000,
        response_delay: float = 0.0,
        plant: Plant | None = None,
    ) -> None:
        speed = termios_speed(baudrate)
        self.lock = threading.RLock()
        self.response_delay = response_delay
        self.plant = plant
        #: Called on each status packet before it is sent: ``(delay, packet) -> (delay, packet)``; a fault
        #: injector's (bc2rl.hardware.faults), None for none.
        self.tamper = None
        self._servos: list[EmulatedServo] = []
        for servo in servos:
            self.add(servo if isinstance(servo, EmulatedServo) else EmulatedServo(servo))
        self._parser = PacketParser()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._closed = False
        self._link: str | None = None

        self._master, self._slave, self.slave_name = open_pty(speed)
        # Written to by close() to wake the serving thread's select().
        self._wake_r, self._wake_w = os.pipe()
        try:
            if link is not None:
                self._link = make_link(self.slave_name, os.fspath(link))
        except BaseException:
            for fd in (self._master, self._slave, self._wake_r, self._wake_w):
                os.close(fd)
            raise

    # --- servos ------------------------------------------------------------------------------------------
    @property
    def port(self) -> str:
        """The path to open: the symlink if there is one, else the pty's slave name."""
        return self._link or self.slave_name

    @property
    def servos(self) -> dict[int, EmulatedServo]:
        """The servos on the bus by their current ID."""
        with self.lock:
            return {servo.id: servo for servo in sorted(self._servos, key=lambda s: s.id)}

    def __getitem__(self, dxl_id: int) -> EmulatedServo:
        return self.servos[dxl_id]

    def add(self, servo: EmulatedServo) -> EmulatedServo:
        """Plug a servo in (its ID must be free)."""
        with self.lock:
            if any(s.id == servo.id for s in self._servos):
                raise ValueError(f"ID {servo.id} is already on the bus")
            self._servos.append(servo)
        return servo

    def remove(self, dxl_id: int) -> EmulatedServo:
        """Unplug the servo with this ID."""
        with self.lock:
            for servo in self._servos:
                if servo.id == dxl_id:
                    self._servos.remove(servo)
                    return servo
        raise KeyError(f"no servo with ID {dxl_id} on the bus")

    @property
    def line_baudrate(self) -> int | None:
        """The speed currently set on the pty (by whoever opened it last), in bits per second."""
        try:
            return _SPEEDS.get(termios.tcgetattr(self._slave)[5])
        except termios.error:
            return None

    # --- life cycle ----------------------------------------------------------------------------------------
    def start(self) -> ServoBusEmulator:
        if self._closed:
            raise RuntimeError("the emulator is closed")
        if self._thread is None:
            self._thread = threading.Thread(target=self._serve, name=f"servo-bus {self.port}", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Stop serving, close the pty, remove the symlink; re-raises an error the serving thread hit."""
        if self._closed:
            return
        self._closed = True
        os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(timeout=5)
        for fd in (self._master, self._slave, self._wake_r, self._wake_w):
            os.close(fd)
        remove_link(self._link, self.slave_name)
        if self._error is not None:
            raise RuntimeError("the servo-bus emulator's thread failed") from self._error

    def __enter__(self) -> ServoBusEmulator:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # --- serving -------------------------------------------------------------------------------------------
    def _serve(self) -> None:
        try:
            while True:
                ready, _, _ = select.select([self._master, self._wake_r], [], [])
                if self._wake_r in ready:
                    return
                try:
                    data = os.read(self._master, 4096)
                except BlockingIOError:
                    continue
                heard = time.monotonic()
                speed = self.line_baudrate
                with self.lock:
                    replies = [reply for packet in self._parser.feed(data) for reply in self.handle(packet, speed)]
                # Delays count from when the instruction was heard, so handling time is part of them.
                due = heard
                for delay, reply in replies:
                    if self.tamper is not None:
                        delay, reply = self.tamper(delay, reply)
                    due += delay
                    wait = due - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                    self._send(reply)
        except BaseException as e:  # noqa: BLE001 - kept for close() to re-raise in the caller's thread
            logger.exception("servo-bus emulator thread failed")
            self._error = e

    def _send(self, data: bytes) -> None:
        while data:
            try:
                written = os.write(self._master, data)
            except BlockingIOError:
                # The host is not reading and the pty buffer is full: a real bus loses those bytes too.
                logger.debug("pty buffer full: dropped %d bytes", len(data))
                return
            data = data[written:]

    def handle(self, packet: InstructionPacket, speed: int | None) -> list[tuple[float, bytes]]:
        """Execute one instruction as heard at line speed ``speed``: the (delay, status packet) to send.

        Call with :attr:`lock` held. Servos at another speed, or silent, neither act nor answer.
        """
        listening = [s for s in self._servos if not s.silent and s.baudrate == speed]
        statuses: list[tuple[EmulatedServo, bytes]] = []
        if packet.id == BROADCAST_ID:
            statuses = self._broadcast(packet, listening)
        else:
            servo = next((s for s in listening if s.id == packet.id), None)
            if servo is not None:
                statuses = self._unicast(packet, servo)
        replies = []
        for i, (servo, status) in enumerate(statuses):
            delay = servo.return_delay + (self.response_delay if i == 0 else 0.0)
            replies.append((delay, status))
        return replies

    def _status(
        self, servo: EmulatedServo, error: int, params: bytes = b"", dxl_id: int | None = None
    ) -> tuple[EmulatedServo, bytes]:
        alert = HARDWARE_ALERT if servo.hardware_error else 0
        return servo, status_packet(servo.id if dxl_id is None else dxl_id, error | alert, params)

    def _plant(self) -> Plant:
        return self.plant if self.plant is not None else _INSTANT

    def torque_lost(self, servo: EmulatedServo) -> None:
        """Tell the plant that ``servo``'s torque went off without a write (a fault: an overload, a reboot)."""
        address, size, _ = EmulatedServo.locate("Torque_Enable")
        with self.lock:
            self._plant().on_write(servo, address, bytes(size))

    def _before_read(self, servos: Sequence[EmulatedServo]) -> None:
        tick = int(time.monotonic() * 1000) % 32768
        for servo in servos:
            servo.set("Realtime_Tick", tick)
        if servos:
            self._plant().before_read(servos)

    def _write(self, servo: EmulatedServo, address: int, data: bytes) -> int:
        error = servo.write(address, data)
        if error == StatusError.NONE:
            self._plant().on_write(servo, address, data)
        return error

    def _action(self, servo: EmulatedServo) -> int:
        registered = servo.take_registered()
        if registered is None:
            return StatusError.INSTRUCTION
        return self._write(servo, *registered)

    def _unicast(self, packet: InstructionPacket, servo: EmulatedServo) -> list[tuple[EmulatedServo, bytes]]:
        level = servo.status_return_level
        if not packet.crc_ok:
            return [self._status(servo, StatusError.CRC)] if level > 0 else []
        inst, params = packet.instruction, packet.params
        result: tuple[EmulatedServo, bytes]
        # The answer to a write of the ID register still comes from the old ID (LeRobot's setup_motor
        # relies on it), and a reboot's or factory reset's answer predates it.
        answer = functools.partial(self._status, dxl_id=packet.id)
        if inst == Instruction.PING:
            info = servo.model_number.to_bytes(2, "little") + bytes([servo.firmware])
            result = answer(servo, StatusError.NONE, info)
        elif inst == Instruction.READ:
            if len(params) != 4:
                result = answer(servo, StatusError.DATA_LENGTH)
            else:
                self._before_read([servo])
                error, data = servo.read(_u16(params, 0), _u16(params, 2))
                result = answer(servo, error, data)
        elif inst in (Instruction.WRITE, Instruction.REG_WRITE):
            if len(params) < 2:
                result = answer(servo, StatusError.DATA_LENGTH)
            elif inst == Instruction.WRITE:
                result = answer(servo, self._write(servo, _u16(params, 0), params[2:]))
            else:
                result = answer(servo, servo.reg_write(_u16(params, 0), params[2:]))
        elif inst == Instruction.ACTION:
            result = answer(servo, self._action(servo))
        elif inst == Instruction.REBOOT:
            result = answer(servo, StatusError.NONE)
            servo.reboot()
        elif inst == Instruction.FACTORY_RESET:
            option = params[0] if params else 0xFF
            if option not in (0x01, 0x02, 0xFF):
                result = answer(servo, StatusError.DATA_RANGE)
            elif servo.torque_enabled:
                result = answer(servo, StatusError.ACCESS)
            else:
                result = answer(servo, StatusError.NONE)
                servo.factory_reset(option)
        else:
            # SYNC_* / BULK_* need the broadcast ID; CLEAR and the fast reads are not emulated.
            result = answer(servo, StatusError.INSTRUCTION)
        if level < 2 and inst not in _ANSWERED_AT_LEVEL[level]:
            return []
        return [result]

    def _broadcast(
        self, packet: InstructionPacket, listening: list[EmulatedServo]
    ) -> list[tuple[EmulatedServo, bytes]]:
        if not packet.crc_ok:
            return []
        inst, params = packet.instruction, packet.params
        by_id = {s.id: s for s in listening}
        if inst == Instruction.PING:
            return [
                self._status(s, StatusError.NONE, s.model_number.to_bytes(2, "little") + bytes([s.firmware]))
                for s in sorted(listening, key=lambda s: s.id)
            ]
        if inst in (Instruction.WRITE, Instruction.REG_WRITE) and len(params) >= 2:
            for servo in listening:
                if inst == Instruction.WRITE:
                    self._write(servo, _u16(params, 0), params[2:])
                else:
                    servo.reg_write(_u16(params, 0), params[2:])
        elif inst == Instruction.ACTION:
            for servo in listening:
                self._action(servo)
        elif inst == Instruction.REBOOT:
            for servo in listening:
                servo.reboot()
        elif inst == Instruction.FACTORY_RESET and params[:1] in (b"\x01", b"\x02"):
            # A broadcast "reset all" (0xFF) is ignored by X-series firmware 42 and later.
            for servo in listening:
                if not servo.torque_enabled:
                    servo.factory_reset(params[0])
        elif inst == Instruction.SYNC_WRITE and len(params) >= 4:
            address, length = _u16(params, 0), _u16(params, 2)
            for offset in range(4, len(params) - length, length + 1):
                servo = by_id.get(params[offset])
                if servo is not None:
                    self._write(servo, address, params[offset + 1 : offset + 1 + length])
        elif inst == Instruction.BULK_WRITE:
            offset = 0
            while offset + 5 <= len(params):
                address, length = _u16(params, offset + 1), _u16(params, offset + 3)
                servo = by_id.get(params[offset])
                if servo is not None and offset + 5 + length <= len(params):
                    self._write(servo, address, params[offset + 5 : offset + 5 + length])
                offset += 5 + length
        elif inst == Instruction.SYNC_READ and len(params) >= 4:
            address, length = _u16(params, 0), _u16(params, 2)
            reads = [(by_id[i], address, length) for i in params[4:] if i in by_id]
            return self._answer_reads(reads)
        elif inst == Instruction.BULK_READ:
            reads = [
                (by_id[params[o]], _u16(params, o + 1), _u16(params, o + 3))
                for o in range(0, len(params) - 4, 5)
                if params[o] in by_id
            ]
            return self._answer_reads(reads)
        return []

    def _answer_reads(self, reads: list[tuple[EmulatedServo, int, int]]) -> list[tuple[EmulatedServo, bytes]]:
        reads = [r for r in reads if r[0].status_return_level > 0]
        self._before_read([servo for servo, _, _ in reads])
        return [self._status(servo, *servo.read(address, length)) for servo, address, length in reads]


def _u16(data: bytes, offset: int) -> int:
    return data[offset] | (data[offset + 1] << 8)
