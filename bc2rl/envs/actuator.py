"""The arm's servos as a real XM430-W350 behaves, from the registers a driver writes.

One implementation below the world seam, for the simulated env (the ``actuator`` env option) and the
emulated arm (``robot emulate --reality``): :class:`ServoChain` turns Goal Position into joint motion
through the firmware's chain and the gearbox, and reports what the servo's registers read.

- **profile generator** (Drive Mode bit 2: time-based, Profile Velocity = move time in ms, Profile
  Acceleration = ramp time in ms, capped at half of it; else velocity-based in 0.229 rpm and
  214.577 rev/min² units; Profile Velocity 0 = a step). A profile starts at the present position;
- **PID on position** in encoder ticks, with ROBOTIS's scaling K_P = P/128, K_I = I/65536 per
  sample, K_D = D/16 per sample, its output a PWM in Goal PWM units (885 = 100 %) and clipped by
  Goal PWM;
- **the motor**: torque = stall torque × duty − (stall torque / no-load speed) × velocity, the DC
  motor's torque-speed line at 12 V, driving the gearbox's reflected inertia (armature);
- **the gearbox**: Coulomb (with sticking) and viscous friction, and backlash as a play between the
  motor's output and the joint;
- **sensing**: the joint seen through a per-joint zero offset (a calibration error) and quantised to
  4096 ticks a turn; Moving (profile running or |velocity| above Moving Threshold) and Moving Status.

The world couples it to the physics: each physics step it hands the chain the joint's angle and the
torque the transmission had to apply to the link (gravity, inertia, contacts), and drives the link
to the angle the chain returns. Every parameter, its source, or that it is an assumption, is in
docs/REAL.md ("The actuator model"). This module knows neither PyBullet nor Dynamixel's bus.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

TICKS_PER_TURN = 4096
TICKS_PER_RAD = TICKS_PER_TURN / (2 * math.pi)
#: 100 % PWM in Goal PWM / PWM Limit units (the X-series' 885).
PWM_FULL = 885.0
#: Present Velocity's and velocity-based Profile Velocity's unit (0.229 rpm), rad/s.
VELOCITY_UNIT = 0.229 * 2 * math.pi / 60
#: Velocity-based Profile Acceleration's unit (214.577 rev/min²), rad/s².
ACCELERATION_UNIT = 214.577 * 2 * math.pi / 3600
#: Present Current's unit is 2.69 mA; the motor gives its stall torque at its stall current (2.3 A at 12 V).
CURRENT_UNIT, STALL_CURRENT = 2.69e-3, 2.3
#: Present Current units per N·m of the motor's torque at the output (the nominal motor's).
CURRENT_PER_NM = STALL_CURRENT / 4.1 / CURRENT_UNIT
#: Finger travel (m) per radian of the gripper servo that the driver assumes (from ROBOTIS's
#: OpenManipulator-X libraries; docs/REAL.md says how to check it on an arm).
GRIPPER_M_PER_RAD = 0.015
#: Drive Mode bit 2: the time-based profile.
TIME_BASED = 4
#: Moving Status bits (e-Manual): in position, profile ongoing; profile type in bits 4-5.
IN_POSITION, PROFILE_ONGOING = 0x01, 0x02
PROFILE_RECTANGULAR, PROFILE_TRIANGULAR, PROFILE_TRAPEZOIDAL = 0x10, 0x20, 0x30
#: How close (ticks) to its goal a servo whose profile has ended counts as in position (an assumption:
#: the e-Manual names the bit, not its threshold).
IN_POSITION_TICKS = 2

#: The longest step (s) the chain integrates in one go: the physics' 1/240 s (stable with the armature;
#: the firmware's own sample time enters only through the I and D gains' scaling).
INTEGRATION_STEP = 1 / 200
#: A world's step waits for every joint to stop: polled this often (s), for at most this long (s),
#: as the real arm's world does (bc2rl.hardware.world).
SETTLE_POLL, SETTLE_TIMEOUT = 0.005, 2.0
#: What one poll of the real arm costs besides its sleep, and what passes between a step's last reading
#: and the next command (the observation, the policy, the write): a sync read of five servos at 1 Mbps
#: through a USB adapter whose latency timer is set to 1 ms takes a few ms: 3 ms here, an assumption
#: (docs/REAL.md; the real world's poll makes three such reads, which the emulated bus showed to matter).
BUS_READ = 0.003

#: The real arm's reset (bc2rl.hardware.world): up and back to this waypoint (rad; joint1 kept), clear of
#: the plate and the valve, then to the task's start in moves of at most RESET_MAX_STEP (rad, the setup's
#: default step cap), each settled. The simulated world with the servo model resets the same way.
RESET_WAYPOINT = (0.0, -0.9, 0.3, 0.6)
RESET_MAX_STEP = 0.1
#: The reset's moves to its goal itself after its path, at most: each move is capped at the step from where
#: the arm reads (the driver's max_relative_target), and a loaded arm settles short of the last move's goal.
RESET_FINISH_MOVES = 3
#: At a start that holds the handle (turn-valve), the reset closes the gripper there and waits this long
#: (s) before it polls Moving (the servo raises it once it starts to move).
GRIP_CLOSE_WAIT = 0.05


def reset_path(start: np.ndarray, goal: np.ndarray, max_step: float) -> list[np.ndarray]:
    """The real arm's reset moves from ``start`` to ``goal`` (rad): steps of at most ``max_step``, then
    ``goal`` itself up to RESET_FINISH_MOVES more times (the caller stops once a move sends it uncapped)."""
    n = max(1, int(math.ceil(float(np.max(np.abs(goal - start))) / max_step)))
    return [start + (goal - start) * k / n for k in range(1, n)] + [goal] * (1 + RESET_FINISH_MOVES)


def capped(goal: np.ndarray, present: np.ndarray, max_step: float) -> np.ndarray:
    """``goal`` at most ``max_step`` from ``present`` per joint, as the driver sends it (max_relative_target)."""
    return np.clip(goal, present - max_step, present + max_step)


#: The rules that end a step's wait: ``moving`` once no joint is Moving (the servos' own flag), or
#: ``still`` once, besides, no joint's reading has changed by more than STILL_TICKS over the last
#: STILL_WINDOW seconds (a slow servo clears Moving at the end of a short profile, still on its way).
SETTLE_RULES = ("moving", "still")
STILL_WINDOW, STILL_TICKS = 0.02, 1


class Settler:
    """When a world's step has waited long enough, by one of :data:`SETTLE_RULES` (the simulated
    world with the servo model and the real arm's world share it)."""

    def __init__(self, rule: str = "moving") -> None:
        if rule not in SETTLE_RULES:
            raise ValueError(f"settle must be one of {', '.join(SETTLE_RULES)}, not {rule!r}")
        self.rule = rule
        #: whether :meth:`done` reads the joints' readings (a caller may pass None otherwise)
        self.wants_readings = rule == "still"
        self._history: list[tuple[float, np.ndarray]] = []

    def start(self) -> None:
        self._history = []

    def done(self, t: float, moving: bool, readings) -> bool:
        """Whether the wait ends at time ``t`` (s since the step began), with any joint ``moving`` and
        the joints' ``readings`` (rad) now."""
        if self.rule == "moving":
            return not moving
        readings = np.asarray(readings, dtype=float)
        self._history.append((t, readings))
        while len(self._history) > 1 and self._history[1][0] <= t - STILL_WINDOW:
            self._history.pop(0)
        first_t, first = self._history[0]
        if moving or t - first_t < STILL_WINDOW - 1e-9:
            return False
        return float(np.max(np.abs(readings - first))) * TICKS_PER_RAD <= STILL_TICKS + 1e-6


#: ROBOTIS's OpenManipulator-X joint settings (ROS 2 driver): the PID, the time-based profile, and
#: the Moving Threshold the servo ships with. bc2rl's driver writes the first five.
OMX_JOINT_SETTINGS: dict[str, int] = {"Position_P_Gain": 800, "Position_I_Gain": 100, "Position_D_Gain": 100,
                                      "Profile_Velocity": 20, "Profile_Acceleration": 10}


@dataclass(frozen=True)
class ServoSettings:
    """The registers of one joint's servo that shape its motion (what a driver writes)."""

    p_gain: int = OMX_JOINT_SETTINGS["Position_P_Gain"]
    i_gain: int = OMX_JOINT_SETTINGS["Position_I_Gain"]
    d_gain: int = OMX_JOINT_SETTINGS["Position_D_Gain"]
    profile_velocity: int = OMX_JOINT_SETTINGS["Profile_Velocity"]
    profile_acceleration: int = OMX_JOINT_SETTINGS["Profile_Acceleration"]
    drive_mode: int = TIME_BASED
    goal_pwm: int = 885
    moving_threshold: int = 10


#: Register name -> ServoSettings field, for the emulator's writes.
SETTING_REGISTERS: dict[str, str] = {
    "Position_P_Gain": "p_gain", "Position_I_Gain": "i_gain", "Position_D_Gain": "d_gain",
    "Profile_Velocity": "profile_velocity", "Profile_Acceleration": "profile_acceleration",
    "Drive_Mode": "drive_mode", "Goal_PWM": "goal_pwm", "Moving_Threshold": "moving_threshold",
}


def _four(value) -> tuple[float, float, float, float]:
    values = tuple(float(v) for v in np.broadcast_to(np.asarray(value, dtype=float), (4,)))
    return values  # type: ignore[return-value]


@dataclass(frozen=True)
class ActuatorParams:
    """The physical servo and transmission, per joint where joints differ (joint1..joint4).

    Defaults are the documented best estimate (docs/REAL.md, "The actuator model", gives each
    source); :data:`REALITIES` gives their ranges.
    """

    stall_torque: float = 4.1  # N·m at 12 V (XM430-W350 datasheet)
    no_load_speed: float = 46 * 2 * math.pi / 60  # rad/s at 12 V (datasheet: 46 rpm)
    armature: float = 0.045  # kg·m², the gearbox's reflected inertia (MuJoCo Menagerie's OP3 joints, XM430s)
    coulomb: tuple[float, ...] = (0.015, 0.083, 0.114, 0.041)  # N·m (measured on an OM-X, smorales2405)
    viscous: tuple[float, ...] = (0.037, 0.0, 0.0, 0.005)  # N·m·s/rad (same source)
    backlash: float = math.radians(0.25)  # rad, the whole play (XM430 datasheet)
    zero_offset: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)  # rad: measured − true (a calibration error)
    #: rad: where each servo settles, reading minus goal: a probe for any constant holding error (a
    #: deadband, a load the integral never works off), not a datasheet figure; 0 on every reality
    hold_offset: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    #: m/rad: the gripper's true finger travel per servo radian (the driver assumes GRIPPER_M_PER_RAD)
    gripper_m_per_rad: float = GRIPPER_M_PER_RAD
    gain_scale: float = 1.0  # the firmware's true gain per register unit, relative to the e-Manual's scaling
    control_period: float = 0.001  # s: the firmware's sample time, which its I and D scalings include (assumption)

    def __post_init__(self) -> None:
        for name in ("coulomb", "viscous", "zero_offset", "hold_offset"):
            object.__setattr__(self, name, _four(getattr(self, name)))
        for name in ("stall_torque", "no_load_speed", "armature", "control_period", "gripper_m_per_rad"):
            if not getattr(self, name) > 0:
                raise ValueError(f"actuator {name} must be positive, not {getattr(self, name)}")
        for name in ("backlash", "gain_scale"):
            if getattr(self, name) < 0:
                raise ValueError(f"actuator {name} must be at least 0, not {getattr(self, name)}")
        if min(self.coulomb) < 0 or min(self.viscous) < 0:
            raise ValueError("actuator coulomb and viscous friction must be at least 0")

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict) -> ActuatorParams:
        """From a dict of any of its fields (the rest at their defaults); a bad name or value is a one-line ValueError."""
        per_joint = {"coulomb", "viscous", "zero_offset", "hold_offset"}
        known = {f.name for f in fields(cls)}
        for name, value in values.items():
            if name not in known:
                raise ValueError(f"unknown actuator parameter {name!r}: the parameters are {', '.join(sorted(known))}")
            number = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)  # noqa: E731
            if name in per_joint:
                ok = number(value) or (isinstance(value, (list, tuple)) and len(value) == 4 and all(map(number, value)))
                if not ok:
                    raise ValueError(f"actuator {name} must be a number or 4 numbers (joint1..joint4), not {value!r}")
            elif not number(value):
                raise ValueError(f"actuator {name} must be a finite number, not {value!r}")
        return cls(**values)


@dataclass(frozen=True)
class Reality:
    """A documented arm: the actuator's nominal parameters and the valve's, and the range of each
    that a seed draws from (``(lo, hi)``; per-joint parameters draw each joint on its own)."""

    name: str
    actuator: ActuatorParams
    valve_friction: float
    valve_damping: float
    ranges: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: per-joint parameters whose ranges are factors of the nominal value, not values
    relative: frozenset[str] = frozenset()

    def draw(self, seed: int | None) -> dict:
        """The env options of this arm: the nominal one for ``seed`` None, else each ranged parameter
        drawn uniformly from its range by ``seed`` (the same seed, the same arm)."""
        actuator, valve = self.actuator.as_dict(), {"valve_friction": self.valve_friction,
                                                    "valve_damping": self.valve_damping}
        if seed is not None:
            drawn = _draw({**actuator, **valve}, self.ranges, np.random.default_rng(seed), self.relative)
            actuator, valve = {k: drawn[k] for k in actuator}, {k: drawn[k] for k in valve}
        return {"actuator": actuator, **valve}


def _draw(values: dict, ranges: dict, rng: np.random.Generator, relative=frozenset()) -> dict:
    """``values`` with each name in ``ranges`` drawn uniformly from its ``(lo, hi)`` (a per-joint list draws
    each joint; a ``relative`` name's draw is a factor of its value), the names in sorted order, so a
    seed fixes the draw."""
    values = dict(values)
    for name in sorted(ranges):
        lo, hi = (float(v) for v in ranges[name])
        nominal = values[name]
        if isinstance(nominal, list):
            draws = rng.uniform(lo, hi, size=len(nominal))
            values[name] = [float(v * d) if name in relative else float(d) for v, d in zip(nominal, draws)]
        else:
            d = float(rng.uniform(lo, hi))
            values[name] = nominal * d if name in relative else d
    return values


_DEG = math.pi / 180
#: The emulator's and the sim's arms: ``omx`` is the documented best estimate and its ranges, ``worn`` a
#: stress profile (more play and friction, weaker gains, a heavier valve). docs/REAL.md gives the sources.
REALITIES: dict[str, Reality] = {
    "omx": Reality(
        "omx", ActuatorParams(), valve_friction=0.002, valve_damping=0.001,
        ranges={"stall_torque": (3.7, 4.5), "no_load_speed": (4.33, 5.30), "armature": (0.03, 0.06),
                "coulomb": (0.7, 1.3), "viscous": (0.7, 1.3), "backlash": (0.15 * _DEG, 0.35 * _DEG),
                "zero_offset": (-1.0 * _DEG, 1.0 * _DEG), "gain_scale": (0.9, 1.1),
                "valve_friction": (0.001, 0.004), "valve_damping": (0.0005, 0.002)},
        relative=frozenset({"coulomb", "viscous"})),
    "worn": Reality(
        "worn", ActuatorParams(stall_torque=3.5, backlash=1.0 * _DEG, coulomb=(0.03, 0.166, 0.228, 0.082),
                               viscous=(0.074, 0.01, 0.01, 0.01), gain_scale=0.7),
        valve_friction=0.008, valve_damping=0.003,
        ranges={"zero_offset": (-1.0 * _DEG, 1.0 * _DEG), "backlash": (0.8 * _DEG, 1.2 * _DEG)}),
}


#: Randomisation over the omx arm's documented ranges (the env option ``actuator_ranges`` over
#: ``"actuator": "omx"``): every scalar range and the zero offsets; friction stays nominal (its ranges
#: are per-joint factors, which ``actuator_ranges`` does not take).
OMX_RANDOMISATION: dict[str, tuple[float, float]] = {
    name: r for name, r in REALITIES["omx"].ranges.items()
    if name not in REALITIES["omx"].relative and name not in ("valve_friction", "valve_damping")}


def reality_options(name: str, seed: int | None = None) -> dict | None:
    """The env options (``actuator``, ``valve_friction``, ``valve_damping``) of a named reality; None for
    ``ideal`` (PyBullet's ideal position motors)."""
    if name == "ideal":
        return None
    if name not in REALITIES:
        raise ValueError(f"unknown reality {name!r}: choose ideal, {', '.join(REALITIES)} or a file")
    return REALITIES[name].draw(seed)


def profile_timing(distance: float, settings: ServoSettings) -> tuple[float, float, int]:
    """(total time s, ramp time s, profile-type bits) of a move of ``distance`` rad; total 0: a step."""
    pv, pa = settings.profile_velocity, settings.profile_acceleration
    if pv == 0 or distance == 0.0:
        return 0.0, 0.0, 0
    if settings.drive_mode & TIME_BASED:
        total = pv / 1000.0
        ramp = min(pa, pv / 2) / 1000.0
        kind = PROFILE_RECTANGULAR if ramp == 0 else (PROFILE_TRIANGULAR if 2 * ramp >= total else PROFILE_TRAPEZOIDAL)
        return total, ramp, kind
    v = pv * VELOCITY_UNIT
    d = abs(distance)
    if pa == 0:
        return d / v, 0.0, PROFILE_RECTANGULAR
    a = pa * ACCELERATION_UNIT
    if d <= v * v / a:  # the top speed is never reached: a triangle
        ramp = math.sqrt(d / a)
        return 2 * ramp, ramp, PROFILE_TRIANGULAR
    return d / v + v / a, v / a, PROFILE_TRAPEZOIDAL


class ServoChain:
    """The four arm joints' servos and gearboxes, stepped beside the physics.

    State per joint: the motor's output angle and velocity (through the gearbox), the joint's angle on
    the far side of the backlash, the PID's integral, the running profile, and whether torque is on.
    It is kept in plain lists: four joints are too few for NumPy's per-call cost, and the chain is
    stepped every physics step. The arrays below are views for readers.
    """

    _STATE = ("goal", "theta", "omega", "x", "seen", "v", "integral", "e_prev", "torque")

    def __init__(self, params: ActuatorParams | None = None, settings: ServoSettings | None = None, n: int = 4) -> None:
        self.params = params or ActuatorParams()
        self.n = n
        self.settings = [settings or ServoSettings() for _ in range(n)]
        self.time = 0.0
        self._reset_state([0.0] * n)
        self._refresh()

    def _reset_state(self, x: list[float]) -> None:
        n = self.n
        # goal: rad in the servo's (measured) frame; theta, omega: the motor's output; x: the joint beyond
        # the play; seen: the physics' joint at the last step (what the encoders read); v: its velocity;
        # integral: the sum of error samples (ticks); torque: the motor's at the output (N·m)
        self._theta, self._x, self._seen = list(x), list(x), list(x)
        self._omega, self._v, self._integral, self._e_prev, self._torque = ([0.0] * n for _ in range(5))
        self._enabled = [True] * n
        self._goal = [0.0] * n
        # each joint's profile: start position, distance, start time, total and ramp time, type bits
        self._start, self._distance, self._total, self._ramp = ([0.0] * n for _ in range(4))
        self._t0 = [self.time] * n
        self._kind = [0] * n

    def __getattr__(self, name: str):
        if name in ServoChain._STATE:  # a reader's view of the state
            return np.array(self.__dict__["_" + name])
        raise AttributeError(name)

    @property
    def enabled(self) -> np.ndarray:
        return np.array(self._enabled)

    def torque_on(self) -> list[int]:
        """The joints whose torque is on."""
        return [i for i, on in enumerate(self._enabled) if on]

    def _refresh(self) -> None:
        p = self.params
        self._offset = list(p.zero_offset[: self.n])
        self._hold = list(p.hold_offset[: self.n])
        self._coulomb = list(p.coulomb[: self.n])
        self._viscous = list(p.viscous[: self.n])
        self._emf = p.stall_torque / p.no_load_speed
        ts = p.control_period
        scale = p.gain_scale * p.stall_torque / PWM_FULL  # N·m per PWM unit
        self._kp = [scale * x.p_gain / 128.0 for x in self.settings]
        self._ki = [scale * x.i_gain / 65536.0 / ts for x in self.settings]  # per tick·second
        self._kd = [scale * x.d_gain / 16.0 * ts for x in self.settings]  # per tick/second
        self._pwm_limit = [min(x.goal_pwm, PWM_FULL) * p.stall_torque / PWM_FULL for x in self.settings]
        self._threshold = [x.moving_threshold * VELOCITY_UNIT for x in self.settings]

    def set_params(self, params: ActuatorParams) -> None:
        self.params = params
        self._refresh()

    def set_setting(self, joint: int, **values: int) -> None:
        """Change registers of ``joint``'s servo (fields of :class:`ServoSettings`)."""
        self.settings[joint] = replace(self.settings[joint], **values)
        self._refresh()

    # ------------------------------------------------------------------ state
    def reset(self, x) -> None:
        """Joints at rest at ``x`` (true angles, rad), each servo holding where it reads."""
        self._reset_state([float(a) for a in x])
        self._goal = self._read_all()
        self._start = list(self._goal)

    def _read(self, i: int, x: float) -> float:
        return round((x + self._offset[i]) * TICKS_PER_RAD) / TICKS_PER_RAD

    def _read_all(self) -> list[float]:
        return [self._read(i, self._seen[i]) for i in range(self.n)]

    def measured(self, x=None) -> np.ndarray:
        """What the encoders read of joint angles ``x`` (default the joints' as last seen), rad: offset and quantised."""
        x = self._seen if x is None else x
        return np.array([self._read(i, float(x[i])) for i in range(self.n)])

    def command(self, joint: int, goal: float) -> None:
        """A Goal Position write (rad, the servo's frame): a new profile from the present position."""
        start = self._read(joint, self._seen[joint])
        self._goal[joint] = float(goal)
        self._start[joint] = start
        self._distance[joint] = float(goal) - start
        self._total[joint], self._ramp[joint], self._kind[joint] = profile_timing(self._distance[joint],
                                                                                  self.settings[joint])
        self._t0[joint] = self.time

    def enable(self, joint: int, on: bool) -> None:
        """Torque Enable: off, the joint is limp (the world moves it); on, it holds where it reads."""
        if on and not self._enabled[joint]:
            self._theta[joint] = self._x[joint] = self._seen[joint]
            self._omega[joint] = self._v[joint]
            self._integral[joint] = self._e_prev[joint] = 0.0
        self._enabled[joint] = bool(on)

    def desired(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, profile running) of each joint's trajectory now."""
        out = [self._desired(i) for i in range(self.n)]
        return (np.array([o[0] for o in out]), np.array([o[1] for o in out]), np.array([o[2] for o in out]))

    def _desired(self, i: int) -> tuple[float, float, bool]:
        t = self.time - self._t0[i]
        total, ramp, d, start = self._total[i], self._ramp[i], self._distance[i], self._start[i]
        if t >= total:
            return start + d, 0.0, False
        if t <= 0.0:
            return start, 0.0, True
        top = d / (total - ramp)
        if ramp <= 0.0:
            return start + top * t, top, True
        if t < ramp:
            return start + 0.5 * top / ramp * t * t, top * t / ramp, True
        if t <= total - ramp:
            return start + top * (t - 0.5 * ramp), top, True
        rest = total - t
        return start + d - 0.5 * top / ramp * rest * rest, top * rest / ramp, True

    def moving(self) -> np.ndarray:
        """Moving (122): a profile running, or |velocity| above Moving Threshold."""
        return np.array([self._moving(i) for i in range(self.n)])

    def _moving(self, i: int) -> bool:
        return self.time - self._t0[i] < self._total[i] or abs(self._v[i]) > self._threshold[i]

    def any_moving(self) -> bool:
        """Whether any joint is Moving (what a settle waits on)."""
        return any(self._moving(i) for i in range(self.n))

    def moving_status(self) -> np.ndarray:
        """Moving Status (123): in position, profile ongoing, and the profile's type."""
        bits = []
        for i in range(self.n):
            running = self.time - self._t0[i] < self._total[i]
            error = abs(self._goal[i] - self._read(i, self._seen[i])) * TICKS_PER_RAD
            bits.append(self._kind[i] | (PROFILE_ONGOING if running else 0)
                        | (IN_POSITION if not running and error <= IN_POSITION_TICKS else 0))
        return np.array(bits)

    # ------------------------------------------------------------------ dynamics
    def step(self, dt: float, x, v, load) -> tuple[list[float], list[float]]:
        """Advance ``dt`` seconds from joint angles ``x`` and velocities ``v`` (the physics'), with ``load``
        the torque the transmission applied to each link over the last physics step (N·m). Returns the
        joints' angles and velocities for the physics to follow. Limp joints return ``x``, ``v``."""
        p = self.params
        steps = max(1, int(math.ceil(dt / INTEGRATION_STEP - 1e-9)))
        h = dt / steps
        half = 0.5 * p.backlash
        ts, armature, emf = p.control_period, p.armature, self._emf
        theta, omega, integral, e_prev, torque = self._theta, self._omega, self._integral, self._e_prev, self._torque
        offset, hold, kp, ki, kd, limit = self._offset, self._hold, self._kp, self._ki, self._kd, self._pwm_limit
        coulomb, viscous, enabled = self._coulomb, self._viscous, self._enabled
        # the encoders read the physics' joints; the play between motor and joint is the chain's own state
        # (re-read from a limp joint, which the world moves)
        seen = [float(a) for a in x]
        xs = [c if on else a for c, a, on in zip(self._x, seen, enabled)]
        for _ in range(steps):
            self.time += h
            for i in range(self.n):
                if not enabled[i]:
                    theta[i], omega[i] = xs[i], float(v[i])
                    continue
                pos, _, _ = self._desired(i)
                e = (pos + hold[i]) * TICKS_PER_RAD - round((seen[i] + offset[i]) * TICKS_PER_RAD)
                integral[i] += e * h / ts
                if ki[i] > 0:  # anti-windup: the integral alone never asks for more than Goal PWM
                    cap = limit[i] / (ki[i] * ts)
                    integral[i] = min(max(integral[i], -cap), cap)
                drive = kp[i] * e + ki[i] * ts * integral[i] + kd[i] * (e - e_prev[i]) / h
                e_prev[i] = e
                drive = min(max(drive, -limit[i]), limit[i])
                torque[i] = drive - emf * omega[i]
                free = omega[i] + h * (torque[i] - float(load[i]) - viscous[i] * omega[i]) / armature
                stick = h * coulomb[i] / armature
                omega[i] = 0.0 if abs(free) <= stick else free - math.copysign(stick, free)
                theta[i] += h * omega[i]
                # backlash: the joint follows only once the motor's output reaches a side of the play
                xs[i] = min(max(xs[i], theta[i] - half), theta[i] + half)
        vs = [(omega[i] if abs(xs[i] - theta[i]) >= half - 1e-12 else 0.0) if enabled[i] else float(v[i])
              for i in range(self.n)]
        self._x, self._seen = xs, seen
        self._v = [float(a) for a in v]  # what Present Velocity reads
        return list(xs), vs


def actuator_params(value) -> ActuatorParams | None:
    """The parameters an ``actuator`` env option names: None (off), ``"omx"`` / ``"worn"`` (a reality's
    nominal actuator), or a dict of :class:`ActuatorParams` fields (checked by the env options' checks)."""
    if value is None or isinstance(value, ActuatorParams):
        return value
    if isinstance(value, str):
        return REALITIES[value].actuator
    return ActuatorParams.from_dict(value)


def draw_params(base: ActuatorParams, ranges: dict, rng: np.random.Generator) -> ActuatorParams:
    """``base`` with each parameter in ``ranges`` ({name: [lo, hi]}) drawn uniformly by ``rng``
    (per-joint parameters draw each joint; the names in sorted order, so a seed fixes the draw)."""
    values = base.as_dict()
    unknown = sorted(set(ranges) - set(values))
    if unknown:
        raise ValueError(f"actuator_ranges: unknown actuator parameter {unknown[0]!r}: the parameters are "
                         f"{', '.join(sorted(values))}")
    return ActuatorParams(**_draw(values, ranges, rng))
