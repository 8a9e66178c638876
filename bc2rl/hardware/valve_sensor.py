"""The valve's angle on the real setup: a Dynamixel encoder, a serial line sensor, or none.

Every sensor returns the handle's angle in radians, 0 upright and positive away from the arm (the
simulated valve's convention).

The camera sensor reads fiducial markers on the valve with a webcam (:mod:`bc2rl.envs.markers`: the
layout, the reader), through LeRobot's camera; it also gives the axle's place (``robot locate``).

The serial line sensor is a microcontroller reading a potentiometer on the axle (the thesis's
valve, read through an ADC at 100 Hz) that prints one reading per line, as ASCII, at any rate:

    512\\n          a raw reading (ADC counts, or anything linear in the angle)
    A 512\\n        the same with a leading tag (any one word before the number is ignored)

Two reference points in the setup file, ``calibration: [[raw_a, deg_a], [raw_b, deg_b]]``, map
raw readings to degrees linearly: set the handle upright, note the reading, turn it to a second
known angle (60° with a protractor), note that one.
"""

from __future__ import annotations

import math
import threading
import time

from bc2rl.hardware.setup import SensorSetup, Setup
from bc2rl.messages import first_line


class SensorFault(RuntimeError):
    """The valve sensor stopped answering or sends what cannot be read; one line."""


class ValveSensor:
    """Interface: ``angle()`` in radians, or None where the setup has no sensor."""

    kind = "none"

    def angle(self) -> float | None:
        return None

    def close(self) -> None:
        pass


class RobotBusEncoder(ValveSensor):
    """A Dynamixel on the axle, torque off, on the arm's own bus: the arm reads it with its joints."""

    kind = "dynamixel"

    def __init__(self, robot) -> None:
        self.robot = robot

    def angle(self) -> float | None:
        return self.robot.present_positions()["valve"]


class DynamixelEncoder(ValveSensor):
    """A Dynamixel on the axle, torque off, on a bus of its own (through dynamixel-sdk)."""

    kind = "dynamixel"

    def __init__(self, sensor: SensorSetup) -> None:
        import dynamixel_sdk as dxl

        from lerobot.motors.dynamixel.tables import X_SERIES_CONTROL_TABLE

        self.setup, self._dxl = sensor, dxl
        self.port = dxl.PortHandler(sensor.port)
        self.packets = dxl.PacketHandler(2.0)
        self._address = X_SERIES_CONTROL_TABLE["Present_Position"][0]
        torque = X_SERIES_CONTROL_TABLE["Torque_Enable"][0]
        self.port.baudrate = sensor.baudrate
        if not self.port.openPort():
            raise SensorFault(f"cannot open the valve encoder's port {sensor.port}: check the port")
        model, comm, _ = self.packets.ping(self.port, sensor.id)
        if comm != dxl.COMM_SUCCESS:
            self.port.closePort()
            raise SensorFault(f"the valve encoder (ID {sensor.id}) does not answer on {sensor.port} at "
                              f"{sensor.baudrate} baud: check its ID, baud rate and power")
        self.packets.write1ByteTxRx(self.port, sensor.id, torque, 0)  # an encoder, never a motor

    def angle(self) -> float | None:
        value, comm, error = self.packets.read4ByteTxRx(self.port, self.setup.id, self._address)
        if comm != self._dxl.COMM_SUCCESS:
            raise SensorFault(f"the valve encoder (ID {self.setup.id}) stopped answering on {self.setup.port}")
        if value >= 2**31:  # Present_Position is signed
            value -= 2**32
        return self.setup.direction * (value - self.setup.zero_ticks) * 2 * math.pi / 4096

    def close(self) -> None:
        self.port.closePort()


def parse_line(line: str) -> float | None:
    """The number on one line of the serial sensor (None for a line without a finite one: a "nan" or an
    "inf" from a sensor that lost its magnet is no angle)."""
    parts = line.strip().split()
    if not parts:
        return None
    try:
        value = float(parts[-1])
    except ValueError:
        return None
    return value if math.isfinite(value) else None


class SerialLineSensor(ValveSensor):
    """A microcontroller printing readings line by line (see the module's docstring); a thread keeps
    the latest good one, and a good reading older than the setup's ``timeout`` is a fault. A line
    without a number is skipped, and a reading that jumps from the last good one faster than the
    valve can turn (``max_turn_rate``) is refused, as the camera's are: noise that parses as a number,
    or a wiper lifting off its track."""

    kind = "serial"

    def __init__(self, sensor: SensorSetup) -> None:
        import serial

        (r0, a0), (r1, a1) = sensor.calibration
        self.scale = (a1 - a0) / (r1 - r0)
        self.offset = a0 - self.scale * r0
        self.setup = sensor
        try:
            self.serial = serial.Serial(sensor.port, sensor.baudrate, timeout=0.05)
        except (serial.SerialException, OSError) as e:
            raise SensorFault(f"cannot open the valve sensor's port {sensor.port} ({e.strerror or e}): check the port") from None
        self._latest: tuple[float, float] | None = None  # (degrees, monotonic time) of the last good reading
        self._bad = self.refused = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True, name="valve-sensor")
        self._thread.start()

    def _read(self) -> None:
        buf = b""
        while not self._stop.is_set():
            try:  # what has arrived (at least a byte, or nothing within the read timeout): each line gets its own time
                chunk = self.serial.read(max(1, self.serial.in_waiting))
            except Exception:  # the port went away: readings stop, and angle() reports it
                return
            buf += chunk
            *lines, buf = buf.split(b"\n")
            for line in lines:
                self.take(parse_line(line.decode(errors="replace")), time.monotonic())

    def take(self, raw: float | None, now: float) -> None:
        """One line's reading (None: no number on it) at time ``now``: kept where it is no faster than the
        valve turns from the last good one."""
        if raw is None:
            self._bad += 1
            return
        degrees = self.degrees(raw)
        if self._latest is not None:
            last, then = self._latest
            if faster_than_the_valve(self.setup, abs(degrees - last), now - then):
                self.refused += 1
                return
        self._latest = (degrees, now)

    def degrees(self, raw: float) -> float:
        return self.scale * raw + self.offset

    def angle(self) -> float | None:
        deadline = time.monotonic() + self.setup.timeout
        while self._latest is None and time.monotonic() < deadline:
            time.sleep(0.005)
        latest = self._latest
        if latest is None or time.monotonic() - latest[1] > self.setup.timeout:
            why = [f"{self._bad} unreadable lines"] if self._bad else []
            why += [f"{self.refused} readings refused as jumps faster than max_turn_rate "
                    f"{self.setup.max_turn_rate:g}°/s"] if self.refused else []
            gone = "" if self._thread.is_alive() else ", and its port is gone"
            raise SensorFault(f"the valve sensor on {self.setup.port} sent no good reading for {self.setup.timeout:g} s"
                              + (f" ({'; '.join(why)})" if why else "") + gone
                              + ": check its cable and that it prints one number per line (docs/REAL.md)")
        return math.radians(latest[0])

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1)
        self.serial.close()


class CameraSensor(ValveSensor):
    """The valve's markers read by a camera (LeRobot's ``OpenCVCamera``, or ``camera``: any connected
    LeRobot camera). A thread measures each new frame, so a step never waits on one; :meth:`angle` gives
    the last good reading while it is younger than the setup's ``timeout`` (a missed frame holds it),
    and a reading that jumps faster than ``max_turn_rate`` from the last good one is refused."""

    kind = "camera"

    def __init__(self, sensor: SensorSetup, camera=None) -> None:
        from bc2rl.envs.markers import MarkerReader

        self.setup = sensor
        self.reader = MarkerReader(sensor.layout, sensor.camera_model())
        if camera is None:
            camera = open_camera(sensor)
        self.camera = camera
        self.last = None  # the last frame's MarkerReading
        self.frame = None  # the last frame (RGB)
        self.frames = self.refused = 0
        self._good: tuple[float, float] | None = None  # (angle, monotonic time)
        self._problem = "no frame yet"
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="valve-camera")
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.camera.async_read(timeout_ms=1000 * self.setup.timeout)
            except TimeoutError:
                self._problem = f"no frame from the camera for {self.setup.timeout:g} s"
                continue
            except Exception as e:  # the camera went away: readings stop, and angle() reports it
                self._problem = f"the camera stopped ({first_line(e)})"
                return
            self.frame = frame  # what a recording stores beside the state (bc2rl.hardware.world.RealWorld.camera_image)
            self.take(self.reader.read(frame), time.monotonic())

    def take(self, reading, now: float) -> None:
        """One frame's reading at time ``now``: kept where valid and no faster than the valve can turn."""
        with self._lock:
            self.frames += 1
            self.last = reading
            if not reading.valid:
                self._problem = reading.problem
                return
            angle = float(reading.angle)
            if self._good is not None:
                # the marker's angle wraps at ±180°, the valve does not: the turn nearest the last good reading
                angle = self._good[0] + math.remainder(angle - self._good[0], 2 * math.pi)
                jump, dt = abs(math.degrees(angle - self._good[0])), now - self._good[1]
                if faster_than_the_valve(self.setup, jump, dt):
                    self.refused += 1
                    self._problem = (f"a jump of {jump:.0f}° in {1000 * dt:.0f} ms, faster than the valve turns "
                                     f"(max_turn_rate {self.setup.max_turn_rate:g}°/s): a marker misread")
                    return
            self._good = (angle, now)

    def angle(self) -> float | None:
        deadline = time.monotonic() + self.setup.timeout
        while self._good is None and time.monotonic() < deadline:
            time.sleep(0.005)
        with self._lock:
            good, problem = self._good, self._problem
        if good is None or time.monotonic() - good[1] > self.setup.timeout:
            raise SensorFault(f"the camera read no valve angle for {self.setup.timeout:g} s ({problem}): check "
                              "the markers are in view and lit (`python cli.py robot locate SETUP` shows what it sees)")
        return good[0]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        try:
            self.camera.disconnect()
        except Exception:  # already gone: nothing to release
            pass


#: A reading (the camera's, the serial sensor's) may move this much (degrees) beyond what max_turn_rate allows:
#: its own noise.
JUMP_SLACK_DEG = 2.0


def faster_than_the_valve(sensor: SensorSetup, moved_deg: float, seconds: float) -> bool:
    """Whether a reading ``moved_deg`` from the last good one ``seconds`` before is faster than the valve turns
    (the setup's ``max_turn_rate``, with the reading's own noise): a misread, refused."""
    return moved_deg > sensor.max_turn_rate * seconds + JUMP_SLACK_DEG


def open_camera(sensor: SensorSetup):
    """LeRobot's camera the setup names, connected (its frames in RGB): an OpenCV camera, or the ZMQ camera of
    a frame server (``zmq://HOST:PORT``: the emulator's)."""
    from pathlib import Path

    if isinstance(sensor.camera, str) and sensor.camera.startswith("zmq://"):
        from lerobot.cameras.zmq import ZMQCamera, ZMQCameraConfig

        from bc2rl.hardware.setup import zmq_address

        host, port, name = zmq_address(sensor.camera)
        camera = ZMQCamera(ZMQCameraConfig(server_address=host, port=port, camera_name=name,
                                           timeout_ms=max(1, int(1000 * sensor.timeout))))
    else:
        from lerobot.cameras.opencv import OpenCVCamera, OpenCVCameraConfig

        source = Path(sensor.camera) if isinstance(sensor.camera, str) else sensor.camera  # /dev/video0 or an index
        camera = OpenCVCamera(OpenCVCameraConfig(index_or_path=source, fps=sensor.fps, width=sensor.width,
                                                 height=sensor.height))
    try:
        camera.connect()
    except (ConnectionError, RuntimeError, TimeoutError) as e:
        raise SensorFault(f"cannot open the valve camera {sensor.camera!r} at {sensor.width}×{sensor.height}, "
                          f"{sensor.fps} fps ({first_line(e)}): check `lerobot-find-cameras opencv`") from None
    if (camera.width, camera.height) != (sensor.width, sensor.height):
        camera.disconnect()
        raise SensorFault(f"the valve camera {sensor.camera!r} gives {camera.width}×{camera.height} frames, the setup "
                          f"says {sensor.width}×{sensor.height}: set valve.sensor.width and height to its frames")
    return camera


def open_sensor(setup: Setup, robot=None) -> ValveSensor:
    """The valve sensor the setup selects (``robot``: the connected arm, for an encoder on its bus)."""
    s = setup.valve.sensor
    if s.type == "none":
        return ValveSensor()
    if s.type == "serial":
        return SerialLineSensor(s)
    if s.type == "camera":
        return CameraSensor(s)
    if s.port in (None, setup.arm.port):
        if robot is None or robot.config.valve_id is None:
            raise SensorFault("the valve encoder on the arm's bus needs the arm's robot (valve_id) to read it")
        return RobotBusEncoder(robot)
    return DynamixelEncoder(s)
