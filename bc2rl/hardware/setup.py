"""The real setup in one file: the arm's port and servos, the valve's place and size, its sensor.

A setup file is YAML or JSON (``cli.py robot init SETUP`` writes a commented one). The real env
reads the valve's geometry from it instead of sampling it; every value is checked on load, and a
bad one is refused in one line that names the key and the fix (:class:`SetupError`).

Geometry is in the robot base's frame, metres, in the arm's plane (X forward, Z up), as the
simulated tasks use it; angles are degrees in the file (0 = handle upright, + away from the arm).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from bc2rl.envs.actuator import RESET_MAX_STEP
from bc2rl.envs.markers import CameraModel, MarkerError, MarkerLayout
from bc2rl.envs.tasks import VALVE_CENTRE

#: The OpenManipulator-X's servo IDs as ROBOTIS ships the arm: joint1..joint4 then the gripper.
DEFAULT_IDS: dict[str, int] = {"joint1": 11, "joint2": 12, "joint3": 13, "joint4": 14, "gripper": 15}
#: Baud rates an X-series servo can run at (its Baud_Rate register's values).
BAUD_RATES: tuple[int, ...] = (9_600, 57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000)
SENSORS: tuple[str, ...] = ("none", "dynamixel", "serial", "camera")


class SetupError(ValueError):
    """A setup file that cannot be used; the message names the key and the fix."""


@dataclass(frozen=True)
class ArmSetup:
    """The arm: where its bus is and how it is driven."""

    port: str = "/dev/ttyUSB0"  # U2D2: /dev/ttyUSB0; OpenCR: /dev/ttyACM0
    id: str = "omx"  # the calibration file's name (LeRobot's robot id)
    baudrate: int = 1_000_000
    ids: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_IDS))
    max_step: float = RESET_MAX_STEP  # rad: the largest move one command may ask of a joint
    settle_timeout: float = 2.0  # s: a step waits this long at most for every joint to stop
    gripper_current: int = 200  # Goal_Current of the gripper (ROBOTIS's; about 0.54 A)
    grip_current: int = 120  # |Present_Current| above which a stalled close counts as holding
    release_on_disconnect: bool = False  # torque off on disconnect, only where the arm rests (docs/REAL.md)
    calibration_dir: str | None = None  # where the calibration is kept (None: LeRobot's own folder)
    latency_timer_ms: int = 16  # the adapter's latency dynamixel-sdk allows for in each answer's timeout


@dataclass(frozen=True)
class SensorSetup:
    """The valve's angle sensor: none (the pose is measured by hand), a Dynamixel with torque off
    on the axle, or a serial line sensor (a microcontroller printing one reading per line)."""

    type: str = "none"
    id: int = 21  # dynamixel: its ID
    port: str | None = None  # dynamixel: None = on the arm's bus; serial: the sensor's port
    baudrate: int = 1_000_000  # dynamixel on its own bus, or the serial line's
    zero_ticks: int = 2048  # dynamixel: the reading with the handle upright
    direction: int = 1  # dynamixel: +1 if its angle grows as the handle turns away from the arm
    #: serial: two reference points [raw reading, handle angle in degrees] for a linear calibration.
    calibration: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (1.0, 1.0))
    timeout: float = 0.5  # s: no reading for this long is a fault
    #: camera: LeRobot's OpenCVCamera index or device path, or a frame server's zmq://HOST:PORT[/NAME] (LeRobot's
    #: ZMQCamera: the emulator's), its frame size (px) and rate
    camera: int | str = 0
    width: int = 640
    height: int = 480
    fps: int = 30
    #: camera: fx, fy, cx, cy (px) and OpenCV's distortion (k1, k2, p1, p2, k3), from `robot calibrate-camera`
    intrinsics: tuple[float, float, float, float] | None = None
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    #: camera: the fiducial markers (bc2rl.envs.markers.MarkerLayout); None: the defaults
    markers: MarkerLayout | None = None
    max_turn_rate: float = 360.0  # camera, serial: deg/s; a reading that jumps faster than the valve can turn is refused

    @property
    def layout(self) -> MarkerLayout:
        """The camera's marker layout (the defaults where the file gives none)."""
        return self.markers or MarkerLayout()

    def camera_model(self) -> CameraModel:
        """The camera's pinhole model (needs the intrinsics ``robot calibrate-camera`` measures)."""
        if self.intrinsics is None:
            raise SetupError("setup valve.sensor.intrinsics: is missing: calibrate the camera with "
                             "`python cli.py robot calibrate-camera SETUP`")
        fx, fy, cx, cy = self.intrinsics
        return CameraModel(self.width, self.height, fx, fy, cx, cy, tuple(self.distortion))


@dataclass(frozen=True)
class ValveSetup:
    """The valve as it stands on the desk."""

    axle: tuple[float, float] = (float(VALVE_CENTRE[0]), float(VALVE_CENTRE[1]))  # (X, Z) m from the base
    handle_length: float = 0.04  # from the axle's centre line to the handle's tip, m
    handle_radius: float = 0.007
    axle_radius: float = 0.012
    angle_tolerance_deg: float = 5.0  # reset: the reading must be this close to the start asked for
    sensor: SensorSetup = field(default_factory=SensorSetup)


@dataclass(frozen=True)
class Setup:
    """A whole real setup (see the module's docstring); ``path`` is the file it came from."""

    arm: ArmSetup = field(default_factory=ArmSetup)
    valve: ValveSetup = field(default_factory=ValveSetup)
    path: str | None = None

    def env_kwargs(self) -> dict[str, Any]:
        """The env options this setup fixes: the valve's size and the grip point's place on it."""
        return {"handle_length": self.valve.handle_length, "handle_radius": self.valve.handle_radius,
                "axle_radius": self.valve.axle_radius}

    def to_dict(self) -> dict:
        out = asdict(self)
        out.pop("path")
        return out


def _fail(key: str, problem: str, fix: str) -> SetupError:
    return SetupError(f"setup {key}: {problem}: {fix}")


def _number(key: str, value: Any, lo: float | None = None, hi: float | None = None, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or (
            integer and int(value) != value):
        raise _fail(key, f"{value!r} is not {'an integer' if integer else 'a number'}", "write a number")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise _fail(key, f"{value} is out of range", f"give a value in [{lo}, {hi}]")
    return int(value) if integer else float(value)


def _section(key: str, data: Any, cls) -> dict:
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise _fail(key, f"is a {type(data).__name__}", "write a mapping of keys to values")
    known = {f.name for f in fields(cls)} - {"path"}
    unknown = sorted(set(data) - known, key=str)
    if unknown:
        name = unknown[0] if isinstance(unknown[0], str) and unknown[0].isprintable() else repr(unknown[0])
        raise _fail(f"{key}.{name}", "is not a setup key", f"use one of {', '.join(sorted(known))}")
    return dict(data)


def _arm(data: Any) -> ArmSetup:
    d = _section("arm", data, ArmSetup)
    arm = ArmSetup(**{k: v for k, v in d.items() if k != "ids"})
    if not isinstance(arm.port, str) or not arm.port:
        raise _fail("arm.port", f"{arm.port!r} is not a port", "give the bus's device, e.g. /dev/ttyUSB0")
    if not isinstance(arm.id, str) or not arm.id or "/" in arm.id:
        raise _fail("arm.id", f"{arm.id!r} is not a name", "give a plain name such as omx")
    if arm.baudrate not in BAUD_RATES:
        raise _fail("arm.baudrate", f"{arm.baudrate!r} is not an X-series baud rate", f"use one of {BAUD_RATES}")
    ids = d.get("ids", DEFAULT_IDS)
    if not isinstance(ids, dict) or set(ids) != set(DEFAULT_IDS):
        raise _fail("arm.ids", f"{ids!r} does not name every servo", f"map each of {', '.join(DEFAULT_IDS)} to an ID")
    ids = {name: int(_number(f"arm.ids.{name}", ids[name], 0, 252, integer=True)) for name in DEFAULT_IDS}
    if len(set(ids.values())) < len(ids):
        raise _fail("arm.ids", f"{ids} gives two servos one ID", "give each servo its own ID")
    _number("arm.max_step", arm.max_step, 0.001, 0.5)
    _number("arm.settle_timeout", arm.settle_timeout, 0.05, 30)
    _number("arm.gripper_current", arm.gripper_current, 1, 1193, integer=True)
    _number("arm.grip_current", arm.grip_current, 1, 1193, integer=True)
    _number("arm.latency_timer_ms", arm.latency_timer_ms, 1, 100, integer=True)
    if arm.calibration_dir is not None and (not isinstance(arm.calibration_dir, str) or not arm.calibration_dir):
        raise _fail("arm.calibration_dir", f"{arm.calibration_dir!r} is not a folder", "give a path or leave it out")
    if not isinstance(arm.release_on_disconnect, bool):
        raise _fail("arm.release_on_disconnect", f"{arm.release_on_disconnect!r} is not true/false", "write true or false")
    return ArmSetup(**{**asdict(arm), "ids": ids, "max_step": float(arm.max_step),
                       "settle_timeout": float(arm.settle_timeout)})


def _sensor(data: Any, arm: ArmSetup) -> SensorSetup:
    d = _section("valve.sensor", data, SensorSetup)
    kind = d.get("type", "none")
    if kind not in SENSORS:
        raise _fail("valve.sensor.type", f"{kind!r} is not a sensor", f"choose {', '.join(SENSORS)}")
    cal = d.get("calibration", SensorSetup.calibration)
    if kind == "serial":
        if "calibration" not in d:
            raise _fail("valve.sensor.calibration", "is missing", "give two points [[raw, degrees], [raw, degrees]]")
        if not d.get("port"):
            raise _fail("valve.sensor.port", "is missing", "give the serial sensor's port, e.g. /dev/ttyACM0")
    try:
        (r0, a0), (r1, a1) = cal
        cal = ((_number("valve.sensor.calibration", r0), _number("valve.sensor.calibration", a0)),
               (_number("valve.sensor.calibration", r1), _number("valve.sensor.calibration", a1)))
    except (TypeError, ValueError) as e:
        if isinstance(e, SetupError):
            raise
        raise _fail("valve.sensor.calibration", f"{cal!r} is not two points", "write [[raw, degrees], [raw, degrees]]") from None
    if cal[0][0] == cal[1][0] or cal[0][1] == cal[1][1]:
        raise _fail("valve.sensor.calibration", f"both points have the same {'raw reading' if cal[0][0] == cal[1][0] else 'angle'}",
                    "measure the readings at two different handle angles")
    if "max_turn_rate" in d:
        d["max_turn_rate"] = _number("valve.sensor.max_turn_rate", d["max_turn_rate"], 1, 10_000)
    if kind == "camera":
        d.update(_camera(d))
    sensor = SensorSetup(**{**d, "calibration": cal})
    if kind == "dynamixel":
        _number("valve.sensor.id", sensor.id, 0, 252, integer=True)
        if sensor.port in (None, arm.port) and sensor.id in arm.ids.values():
            raise _fail("valve.sensor.id", f"{sensor.id} is an arm servo's ID", "give the valve's servo its own ID")
        _number("valve.sensor.zero_ticks", sensor.zero_ticks, 0, 4095, integer=True)
        if sensor.direction not in (1, -1):
            raise _fail("valve.sensor.direction", f"{sensor.direction!r} is not +1 or -1", "write 1 or -1")
    if sensor.port is not None and (not isinstance(sensor.port, str) or not sensor.port):
        raise _fail("valve.sensor.port", f"{sensor.port!r} is not a port", "give a device path or leave it out")
    _number("valve.sensor.timeout", sensor.timeout, 0.01, 10)
    return sensor


def zmq_address(camera: str) -> tuple[str, int, str]:
    """(host, port, camera name) of a ``zmq://HOST:PORT[/NAME]`` camera (LeRobot's ZMQ camera; the emulator's)."""
    rest = camera.removeprefix("zmq://")
    address, _, name = rest.partition("/")
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise _fail("valve.sensor.camera", f"{camera!r} is not a frame server's address", "write zmq://HOST:PORT, "
                    "e.g. zmq://127.0.0.1:5555 (what `python cli.py robot emulate` prints)")
    return host, int(port), name or "valve"


def _camera(d: dict) -> dict:
    """The camera sensor's keys, checked (the intrinsics may still be missing: `robot calibrate-camera` adds them)."""
    out = {}
    camera = d.get("camera", SensorSetup.camera)
    if isinstance(camera, bool) or not isinstance(camera, (int, str)) or camera == "":
        raise _fail("valve.sensor.camera", f"{camera!r} is not a camera", "give its index (0), its device path "
                    "(/dev/video0) or a frame server's zmq://HOST:PORT")
    if isinstance(camera, str) and camera.startswith("zmq://"):
        zmq_address(camera)  # a SetupError naming the fix
    for key, lo, hi in (("width", 64, 4096), ("height", 48, 4096), ("fps", 1, 240)):
        if key in d:
            out[key] = _number(f"valve.sensor.{key}", d[key], lo, hi, integer=True)
    if d.get("intrinsics") is not None:
        k = d["intrinsics"]
        if not isinstance(k, (list, tuple)) or len(k) != 4:
            raise _fail("valve.sensor.intrinsics", f"{k!r} is not [fx, fy, cx, cy]", "write four numbers in px "
                        "(`python cli.py robot calibrate-camera SETUP` measures them)")
        out["intrinsics"] = tuple(_number("valve.sensor.intrinsics", v, 1e-3) for v in k)
    if "distortion" in d:
        dist = d["distortion"]
        if not isinstance(dist, (list, tuple)) or len(dist) not in (4, 5, 8):
            raise _fail("valve.sensor.distortion", f"{dist!r} is not OpenCV's coefficients", "write [k1, k2, p1, p2, k3]")
        out["distortion"] = tuple(_number("valve.sensor.distortion", v) for v in dist)
    if d.get("markers") is not None:
        m = d["markers"]
        if not isinstance(m, dict):
            raise _fail("valve.sensor.markers", f"is a {type(m).__name__}", "write a mapping of the layout's keys")
        known = {f.name for f in fields(MarkerLayout)}
        if set(m) - known:
            raise _fail(f"valve.sensor.markers.{sorted(set(m) - known)[0]}", "is not a marker layout key",
                        f"use one of {', '.join(sorted(known))}")
        try:
            out["markers"] = MarkerLayout(**{k: tuple(v) if isinstance(v, list) else v for k, v in m.items()})
        except (MarkerError, TypeError) as e:
            raise _fail("valve.sensor.markers", str(e), "see docs/REAL.md, \"A camera for the valve\"") from None
    return out


def _valve(data: Any, arm: ArmSetup) -> ValveSetup:
    d = _section("valve", data, ValveSetup)
    axle = d.get("axle", ValveSetup.axle)
    if not isinstance(axle, (list, tuple)) or len(axle) != 2:
        raise _fail("valve.axle", f"{axle!r} is not a point", "write [X, Z] in metres from the robot base")
    x, z = (_number("valve.axle", v) for v in axle)
    if math.hypot(x, z - 0.077) > 0.38 or z <= 0 or x <= 0:
        raise _fail("valve.axle", f"[{x}, {z}] is out of the arm's reach", "measure the axle from the base again (m)")
    for key, lo, hi in (("handle_length", 0.01, 0.2), ("handle_radius", 0.001, 0.05), ("axle_radius", 0.001, 0.1),
                        ("angle_tolerance_deg", 0.5, 45)):
        if key in d:
            d[key] = _number(f"valve.{key}", d[key], lo, hi)
    valve = ValveSetup(**{**d, "axle": (x, z), "sensor": _sensor(d.get("sensor"), arm)})
    if valve.handle_length <= valve.axle_radius:
        raise _fail("valve.handle_length", f"{valve.handle_length} m ends inside the axle",
                    f"give a length above axle_radius ({valve.axle_radius} m)")
    return valve


def parse_setup(data: Any, path: str | None = None) -> Setup:
    """A :class:`Setup` from a mapping (a loaded file), checked."""
    d = _section("file", data, Setup)
    arm = _arm(d.get("arm"))
    return Setup(arm=arm, valve=_valve(d.get("valve"), arm), path=path)


def load_setup(spec: str | Path) -> Setup:
    """The setup in file ``spec`` (YAML or JSON), or, for a device path such as /dev/ttyUSB0 or a
    port that is not a file of settings, the defaults on that port."""
    path = Path(spec)
    if path.suffix.lower() not in (".yaml", ".yml", ".json"):
        if path.is_dir():
            raise SetupError(f"--robot {spec}: is a folder: give a setup file (.yaml or .json) or a port")
        return parse_setup({"arm": {"port": str(spec)}})
    if not path.is_file():
        raise SetupError(f"--robot {spec}: no such setup file: write one with `python cli.py robot init {spec}`")
    text = path.read_text()
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text)
    except Exception as e:  # yaml's and json's errors both say where
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise SetupError(f"setup file {spec} does not parse ({first}): fix its syntax") from None
    return parse_setup(data or {}, str(path))


def update_setup_file(path: str | Path, section: tuple[str, ...], values: dict[str, Any]) -> Setup:
    """Set ``values`` (keys of the mapping at ``section``, e.g. ("valve", "sensor")) in the setup file at
    ``path``, keeping the rest of it as written (a YAML file's comments too), and return the setup it now
    holds. The new file is checked before it replaces the old one, which stays beside it as ``.bak``."""
    import os

    path = Path(path)
    old = path.read_text()
    if path.suffix.lower() == ".json":
        data = json.loads(old)
        node = data
        for key in section:
            node = node.setdefault(key, {})
        node.update(values)
        new = json.dumps(data, indent=2) + "\n"
    else:
        new = _yaml_set(old, section, values)
    import yaml

    setup = parse_setup((json.loads(new) if path.suffix.lower() == ".json" else yaml.safe_load(new)) or {}, str(path))
    node = asdict(setup)
    for key in section:
        node = node[key]
    if any(_plain(node[k]) != _plain(v) for k, v in values.items()):
        raise SetupError(f"setup file {path}: could not place {', '.join(values)} under {'.'.join(section)}: add "
                         + "; ".join(f"{k}: {_flow(v)}" for k, v in values.items()) + " there by hand")
    path.with_name(path.name + ".bak").write_text(old)
    part = path.with_name(f"{path.name}.{os.getpid()}.part")
    part.write_text(new)
    os.replace(part, path)
    return setup


def _plain(value: Any) -> Any:
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return round(float(value), 6) if isinstance(value, (int, float)) and not isinstance(value, bool) else value


def _flow(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_flow(v) for v in value) + "]"
    return repr(value) if isinstance(value, float) else json.dumps(value)


def _yaml_set(text: str, section: tuple[str, ...], values: dict[str, Any]) -> str:
    """``text`` (block-style YAML) with each key of ``values`` set in the mapping at ``section``: its line
    replaced (its comment kept), or added as the mapping's first line; missing mappings are added."""
    import re

    lines = text.splitlines()
    start, indent = 0, ""  # the mapping's first line, and its keys' indentation
    end = len(lines)
    for depth, key in enumerate(section):
        found = None
        for i in range(start, end):
            m = re.match(rf"^({re.escape(indent)})({re.escape(key)}):\s*(#.*)?$", lines[i])
            if m and len(m.group(1)) == len(indent):
                found = i
                break
        if found is None:  # add the mapping at the end of its parent
            lines[end:end] = [f"{indent}{key}:"]
            found = end
            end += 1
        child = next((re.match(r"^(\s*)", lines[j]).group(1) for j in range(found + 1, len(lines))
                      if lines[j].strip() and not lines[j].lstrip().startswith("#")), "")
        if len(child) <= len(indent):
            child = indent + "  "
        block_end = found + 1
        while block_end < len(lines) and (not lines[block_end].strip() or lines[block_end].lstrip().startswith("#")
                                          or len(re.match(r"^(\s*)", lines[block_end]).group(1)) >= len(child)):
            block_end += 1
        start, end, indent = found + 1, block_end, child
    for key, value in values.items():
        for i in range(start, end):
            m = re.match(rf"^({re.escape(indent)}){re.escape(key)}:\s*[^#]*?(\s*#.*)?$", lines[i])
            if m and len(m.group(1)) == len(indent):
                lines[i] = f"{indent}{key}: {_flow(value)}{m.group(2) or ''}"
                break
        else:
            lines.insert(start, f"{indent}{key}: {_flow(value)}")
            end += 1
    return "\n".join(lines) + "\n"


SETUP_TEMPLATE = """\
# bc2rl: the real OpenManipulator-X and its valve (docs/REAL.md explains every key).
arm:
  port: {port}          # U2D2: /dev/ttyUSB0 (set its latency timer to 1 ms); OpenCR: /dev/ttyACM0
  id: omx                     # the calibration's name: ~/.cache/huggingface/lerobot/calibration/robots/openmanipulator_x/omx.json
  baudrate: 1000000
  ids: {{joint1: 11, joint2: 12, joint3: 13, joint4: 14, gripper: 15}}
  max_step: 0.1               # rad: the largest move one command may ask of a joint
  settle_timeout: 2.0         # s: a step waits this long at most for the joints to stop
  gripper_current: 200        # the gripper's Goal_Current (ROBOTIS's setting, about 0.54 A)
  grip_current: 120           # a stalled close above this |current| holds the handle
  release_on_disconnect: false  # true: torque off on disconnect, but only in the rest pose
  latency_timer_ms: 16        # the USB adapter's latency the bus's timeouts allow for (dynamixel-sdk's 16)
valve:
  axle: [{x:.3f}, {z:.3f}]         # X, Z of the axle's centre from the robot base, m (measure it)
  handle_length: 0.04         # axle centre line to the handle's tip, m
  handle_radius: 0.007
  axle_radius: 0.012
  angle_tolerance_deg: 5.0    # reset checks the sensor reads the start angle within this
  sensor:
    type: none                # none | dynamixel | serial | camera
    # dynamixel: id: 21, port: (leave out: on the arm's bus), zero_ticks: 2048, direction: 1
    # serial:    port: /dev/ttyACM0, baudrate: 115200, calibration: [[512, 0.0], [853, 60.0]]
    # camera:    camera: 0, width: 640, height: 480, fps: 30, markers: {{size: 0.03}} (`robot markers` prints
    #            them), intrinsics and distortion: `robot calibrate-camera` measures and writes them
"""


def setup_template(port: str = "/dev/ttyUSB0") -> str:
    """A commented setup file with the defaults (``cli.py robot init``)."""
    return SETUP_TEMPLATE.format(port=port, x=VALVE_CENTRE[0], z=VALVE_CENTRE[1])
