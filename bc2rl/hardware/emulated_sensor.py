"""The serial valve sensor, emulated: the microcontroller of :mod:`bc2rl.hardware.valve_sensor` (a
potentiometer on the axle, one ASCII reading per line) on a pseudo-terminal, reading the simulated
valve, with the faults such a line shows (:mod:`bc2rl.hardware.faults`): it stops, sends garbage (a
loose ground or a baud-rate mismatch), or its readings jump (a worn potentiometer's wiper).

The readings are the raw values the setup's two-point ``calibration`` maps to the valve's angle,
printed as ``A <raw>`` (the tagged form the sensor's parser takes) at ``rate`` lines a second.
"""

from __future__ import annotations

import math
import os
import random
import threading
import time
from collections.abc import Callable

from bc2rl.hardware.emulator import Periodic, make_link, open_pty, remove_link, termios_speed
from bc2rl.hardware.setup import SensorSetup

#: Lines a second: the thesis's valve was read through an ADC at 100 Hz.
LINE_RATE = 100.0


class SerialSensorEmulator(Periodic):
    """The setup's serial valve sensor on a pty (``link``: a symlink to it, e.g. the setup's
    ``valve.sensor.port``), printing the raw reading of ``angle()`` (rad) ``rate`` times a second."""

    def __init__(self, angle: Callable[[], float], sensor: SensorSetup, link: str | None = None,
                 rate: float = LINE_RATE, seed: int = 0) -> None:
        (r0, a0), (r1, a1) = sensor.calibration
        self._raw_per_degree, self._r0, self._a0 = (r1 - r0) / (a1 - a0), r0, a0
        self.angle, self.period, self.thread_name = angle, 1.0 / rate, "emulated-valve-sensor"
        self.rng = random.Random(seed)
        self._stopped_until = self._garbled_until = self._jumped_until = 0.0
        self._jump = 0.0  # degrees added to the readings while they jump
        self._lock = threading.Lock()
        self._master, self._slave, self.slave_name = open_pty(termios_speed(sensor.baudrate))
        self._link = None
        try:
            if link is not None:
                self._link = make_link(self.slave_name, link)
        except BaseException:
            os.close(self._master)
            os.close(self._slave)
            raise

    @property
    def port(self) -> str:
        """The path to open: the symlink if there is one, else the pty's slave name."""
        return self._link or self.slave_name

    def raw(self, degrees: float) -> float:
        """The raw reading the calibration maps to ``degrees``."""
        return self._r0 + (degrees - self._a0) * self._raw_per_degree

    # ------------------------------------------------------------------ faults
    def stop_for(self, seconds: float) -> None:
        """Print nothing for ``seconds`` (a sensor that hangs, or a cable pulled and put back)."""
        with self._lock:
            self._stopped_until = time.monotonic() + seconds

    def garble_for(self, seconds: float) -> None:
        """Print lines of random bytes for ``seconds`` (some may parse as a number, as real noise does)."""
        with self._lock:
            self._garbled_until = time.monotonic() + seconds

    def jump_for(self, seconds: float, degrees: float) -> None:
        """Add ``degrees`` to the readings for ``seconds`` (a wiper lifting off its track)."""
        with self._lock:
            self._jumped_until, self._jump = time.monotonic() + seconds, degrees

    # ------------------------------------------------------------------ serving
    def _line(self, now: float) -> bytes | None:
        with self._lock:
            if now < self._stopped_until:
                return None
            if now < self._garbled_until:
                noise = bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 24)))
                return noise.replace(b"\n", b"") + b"\n"
            jump = self._jump if now < self._jumped_until else 0.0
        return f"A {self.raw(math.degrees(self.angle()) + jump):.2f}\n".encode()

    def tick(self) -> bool:
        line = self._line(time.monotonic())
        if line is not None:
            try:
                os.write(self._master, line)
            except BlockingIOError:  # nobody reads and the pty's buffer is full: the line is lost, as on a wire
                pass
            except OSError:  # the pty is gone (closed under us)
                return False
        return True

    def close(self) -> None:
        self.stop_ticking()
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        remove_link(self._link, self.slave_name)

    def __enter__(self) -> SerialSensorEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
