"""Faults for the emulated servo bus, as real hardware shows them, on a seeded and reproducible schedule.

A :class:`FaultInjector` works on a running :class:`~bc2rl.hardware.emulator.ServoBusEmulator`:

- on the status packets it sends, while a fault of that kind is active: ``corrupt`` (a flipped byte, so
  its CRC fails), ``truncate`` (the packet cut short), ``stray`` (bytes of noise before it), ``late``
  (it leaves ``delay`` seconds late, as a latency spike);
- on the servos, at a time: ``silent`` (one servo neither hears nor answers for ``duration``, a loose
  daisy-chain connector), ``overload`` (the servo's Overload bit, and its torque off, as an XM430 does
  after seconds near its current limit), ``brownout`` (every servo reboots: torque off, RAM settings
  back to their power-on values, as on a sagging 12 V supply);
- on the port: ``vanish`` (the adapter unplugged: the pty closes, the host's reads and writes fail);
- on a serial valve sensor (:class:`~bc2rl.hardware.emulated_sensor.SerialSensorEmulator`), for
  ``duration``: ``sensor_stop`` (no lines), ``sensor_garbage`` (lines of random bytes), ``sensor_jump``
  (its readings offset by ``delay`` × 360°, a wiper lifting off its track). A valve encoder going silent
  is ``silent`` on its servo.

A schedule is a list of :class:`Fault` (``at`` seconds after :meth:`FaultInjector.start`), written out
or drawn by :func:`random_schedule` from a seed. :attr:`FaultInjector.injected` counts what happened.
"""

from __future__ import annotations

import json
import random
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

#: The fault kinds, in the order the docstring gives them.
PACKET_FAULTS = ("corrupt", "truncate", "stray", "late")
SERVO_FAULTS = ("silent", "overload", "brownout")
FAULT_KINDS = (*PACKET_FAULTS, *SERVO_FAULTS, "vanish")
#: The serial valve sensor's faults, apart: a schedule drawn without ``kinds`` stays the arm's (seeded as before).
SENSOR_FAULTS = ("sensor_stop", "sensor_garbage", "sensor_jump")
ALL_KINDS = (*FAULT_KINDS, *SENSOR_FAULTS)
#: The XM430's Hardware Error Status bit for an overload (e-Manual, address 70: bit 5).
OVERLOAD_BIT = 0x20


class FaultError(ValueError):
    """A schedule that cannot be run: one line naming the fault and the fix."""


@dataclass(frozen=True)
class Fault:
    """One fault: ``kind`` at ``at`` s for ``duration`` s (packet faults: on each status packet sent
    meanwhile with probability ``rate``; ``late``: ``delay`` s late), on servo ``servo`` (None: the first
    arm servo for the servo faults that take one)."""

    kind: str
    at: float
    duration: float = 0.0
    rate: float = 1.0
    delay: float = 0.1
    servo: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in ALL_KINDS:
            raise FaultError(f"unknown fault {self.kind!r}: choose from {', '.join(ALL_KINDS)}")
        if self.at < 0 or self.duration < 0 or not 0 <= self.rate <= 1 or self.delay < 0:
            raise FaultError(f"fault {self.kind} at {self.at} s: at, duration and delay must be >= 0 and rate in [0, 1]")


def random_schedule(seed: int, seconds: float, kinds: tuple[str, ...] = FAULT_KINDS, every: float = 10.0,
                    servos: tuple[int, ...] = (11, 12, 13, 14, 15)) -> list[Fault]:
    """Faults of ``kinds`` about every ``every`` s over ``seconds`` (exponential gaps), seeded: the same
    seed gives the same schedule. ``vanish`` ends a session, so at most one, in the second half of the
    schedule; the injector stops there, so nothing after it is injected."""
    rng = random.Random(seed)
    out, t = [], 0.0
    others = [k for k in kinds if k != "vanish"]
    while others:
        t += rng.expovariate(1.0 / every)
        if t >= seconds:
            break
        kind = rng.choice(others)
        out.append(Fault(kind, round(t, 3), duration=round(rng.uniform(0.05, 1.0), 3), rate=round(rng.uniform(0.05, 0.5), 3),
                         delay=round(rng.uniform(0.005, 0.5), 3), servo=rng.choice(servos)))
    if "vanish" in kinds:
        out.append(Fault("vanish", round(rng.uniform(0.5, 1.0) * seconds, 3)))
    return sorted(out, key=lambda f: f.at)


def load_schedule(spec: str, kinds: tuple[str, ...] = FAULT_KINDS) -> list[Fault]:
    """A schedule from a JSON file (a list of faults' fields), or ``random:SEED:SECONDS[:EVERY]`` drawing
    faults of ``kinds``."""
    if spec.startswith("random:"):
        parts = spec.split(":")[1:]
        try:
            seed, seconds, *rest = int(parts[0]), float(parts[1]), *map(float, parts[2:3])
        except (ValueError, IndexError):
            raise FaultError(f"--faults {spec}: write random:SEED:SECONDS[:EVERY], e.g. random:0:1800:10") from None
        return random_schedule(seed, seconds, kinds, every=rest[0] if rest else 10.0)
    path = Path(spec)
    try:
        data = json.loads(path.read_text())
    except OSError as e:
        raise FaultError(f"--faults {spec}: cannot read it ({e.strerror}); give a JSON list of faults or "
                         "random:SEED:SECONDS") from None
    except json.JSONDecodeError as e:
        raise FaultError(f"--faults {spec} is not JSON (line {e.lineno}): give a list of faults") from None
    if not isinstance(data, list) or not all(isinstance(f, dict) for f in data):
        raise FaultError(f"--faults {spec}: give a JSON list of faults, e.g. [{{\"kind\": \"corrupt\", \"at\": 5}}]")
    try:
        return sorted((Fault(**f) for f in data), key=lambda f: f.at)
    except TypeError as e:
        raise FaultError(f"--faults {spec}: {e}; a fault takes {', '.join(Fault.__dataclass_fields__)}") from None


class FaultInjector:
    """Runs a schedule on ``bus`` (a started :class:`~bc2rl.hardware.emulator.ServoBusEmulator`) from
    :meth:`start` to :meth:`stop`, seeded by ``seed`` (which packets a rate hits and how); ``on_vanish`` is
    called once a ``vanish`` fault has closed the port."""

    def __init__(self, bus, schedule: list[Fault], seed: int = 0, on_vanish=None, sensor=None) -> None:
        self.bus, self.schedule, self.sensor = bus, sorted(schedule, key=lambda f: f.at), sensor
        wanted = sorted({f.kind for f in self.schedule if f.kind in SENSOR_FAULTS})
        if wanted and sensor is None:
            raise FaultError(f"{', '.join(wanted)} need{'s' if len(wanted) == 1 else ''} a serial valve sensor: set "
                             "valve.sensor.type: serial in the setup, or drop them from the schedule")
        self.on_vanish = on_vanish  # called once the port has vanished
        self.rng = random.Random(seed)
        self.injected: dict[str, int] = {k: 0 for k in ALL_KINDS}
        self.log: list[dict] = []
        self._t0: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ life cycle
    def start(self) -> FaultInjector:
        self._t0 = time.monotonic()
        self.bus.tamper = self._tamper
        self._thread = threading.Thread(target=self._run, name="fault injector", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self.bus.tamper = None

    def __enter__(self) -> FaultInjector:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _now(self) -> float:
        return time.monotonic() - (self._t0 or time.monotonic())

    def _note(self, fault: Fault, what: str) -> None:
        self.injected[fault.kind] += 1
        self.log.append({"t": round(self._now(), 3), **asdict(fault), "what": what})

    # ------------------------------------------------------------------ status packets
    def _active(self, kinds: tuple[str, ...]) -> list[Fault]:
        now = self._now()
        return [f for f in self.schedule if f.kind in kinds and f.at <= now < f.at + f.duration]

    def _tamper(self, delay: float, packet: bytes) -> tuple[float, bytes]:
        """The emulator's hook for each status packet it sends: (delay, bytes) as a fault leaves them."""
        for fault in self._active(PACKET_FAULTS):
            if self.rng.random() >= fault.rate:
                continue
            if fault.kind == "corrupt":
                i = self.rng.randrange(4, len(packet))  # past the header: a damaged byte, not a lost packet
                packet = packet[:i] + bytes([packet[i] ^ (1 << self.rng.randrange(8))]) + packet[i + 1:]
            elif fault.kind == "truncate":
                packet = packet[: self.rng.randrange(1, len(packet))]
            elif fault.kind == "stray":
                packet = bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(1, 8))) + packet
            else:
                delay += fault.delay
            self._note(fault, "packet")
        return delay, packet

    # ------------------------------------------------------------------ servos and the port
    def _run(self) -> None:
        pending = [f for f in self.schedule if f.kind not in PACKET_FAULTS]
        silenced: list[tuple[float, object]] = []
        while not self._stop.is_set() and (pending or silenced):
            now = self._now()
            for until, servo in [s for s in silenced if s[0] <= now]:
                servo.silent = False
                silenced.remove((until, servo))
            while pending and pending[0].at <= now:
                fault = pending.pop(0)
                if fault.kind == "vanish":
                    self._note(fault, "port closed")
                    self.bus.close()
                    if self.on_vanish is not None:
                        self.on_vanish()
                    return
                if fault.kind in SENSOR_FAULTS:
                    if fault.kind == "sensor_stop":
                        self.sensor.stop_for(fault.duration)
                    elif fault.kind == "sensor_garbage":
                        self.sensor.garble_for(fault.duration)
                    else:
                        self.sensor.jump_for(fault.duration, 360.0 * fault.delay * self.rng.choice((-1, 1)))
                    self._note(fault, "valve sensor")
                    continue
                servos = self.bus.servos
                servo = servos.get(fault.servo) or next(iter(servos.values()), None)
                if servo is None:
                    continue
                with self.bus.lock:
                    if fault.kind == "silent":
                        servo.silent = True
                        silenced.append((now + fault.duration, servo))
                    elif fault.kind == "overload":
                        servo.set_hardware_error(OVERLOAD_BIT)
                        self.bus.torque_lost(servo)
                    else:  # brownout: every servo reboots
                        for s in servos.values():
                            s.reboot()
                            self.bus.torque_lost(s)
                self._note(fault, f"servo {servo.id}")
            self._stop.wait(0.005)
