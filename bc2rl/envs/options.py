"""The env options' checks: every option of :class:`~bc2rl.envs.valve_env.ValveEnv`, its type and its limits.

:func:`check_env_options` refuses a bad option value with a one-line ValueError that names the
option and the fix, before an env is built: a value of the wrong type otherwise surfaces as a NumPy
or PyBullet traceback from inside ``reset`` or ``step``, long after a run folder was written. It
builds nothing (the valve's and the arm's sizes come from their cached URDF readings), so the
command line checks ``--env-kwargs`` with it before writing anything, and the env can check its own
arguments with it. docs/guide/tasks.md's option table describes what each option does.
"""

from __future__ import annotations

import difflib
import json
import math
import numbers
from dataclasses import dataclass

import numpy as np

#: The joint sets a policy can drive (joint1 locked by default, as in the thesis).
ACTIVE_JOINT_SETS: tuple[tuple[int, ...], ...] = ((2, 3), (2, 3, 4), (1, 2, 3, 4))
#: Turn directions: away from the robot (+) or toward it (-). Toward is the default: the arm cannot
#: hold the handle's grip point past about 45 degrees away (it lies beyond the axle, out of reach).
TURN_DIRECTIONS = {"away": 1, "toward": -1}
#: The env's render modes: TinyRenderer images (headless) or the PyBullet GUI window.
RENDER_MODES: tuple[str, ...] = ("rgb_array", "human")

#: The largest target-lag deadband (rad): beyond it a joint pressed against the handle would hide too.
TARGET_LAG_DEADBAND_MAX = 0.1
#: The largest joint increment per step (rad) an env accepts: the tool then moves about 10 cm a
#: step, ten times the reach goal's tolerance; beyond it a policy can only jump past its goals.
MAX_DELTA = 0.5


@dataclass(frozen=True)
class Option:
    """What one env option accepts."""

    # bool | number | int | range (a [lo, hi] pair) | choice | joints | joint_angles | actuator | actuator_ranges |
    # valve_camera | world
    kind: str
    unit: str = ""  # shown with the value's description, e.g. "m"
    low: float | None = None  # the least value (of a range: of each end)
    low_open: bool = False  # the least value itself is refused
    high: float | None = None  # the largest value
    nullable: bool = False  # null (None) is accepted: the option's default
    example: str = ""  # a valid value, as JSON, for the fix


_RANGE_M = Option("range", "m", nullable=True, example="[-0.02, 0.02]")

#: Every env option (ValveEnv's keyword arguments but ``task``, which the env class or --task sets).
OPTIONS: dict[str, Option] = {
    "active_joints": Option("joints", example="[2, 3]"),
    "continuous": Option("bool"),
    "delta": Option("number", "rad", low=0.0, low_open=True, high=MAX_DELTA, example="0.03"),
    "substeps": Option("int", low=1, example="8"),
    "initial_joints": Option("joint_angles", "rad", nullable=True, example="[0, -0.5, 0.62, 0]"),
    "joint_noise": Option("number", "rad", low=0.0, example="0.05"),
    "valve_x_range": _RANGE_M,
    "valve_z_range": _RANGE_M,
    # a whole turn either way is the most that means anything (and catches degrees)
    "handle_angle_range": Option("range", "rad, not degrees", low=-2 * math.pi, high=2 * math.pi, nullable=True,
                                 example="[-0.15, 0.15]"),
    "obs_noise": Option("number", "scaled units", low=0.0, example="0.01"),
    "valve_friction": Option("number", "N·m", low=0.0, example="0.002"),
    "valve_damping": Option("number", "N·m·s/rad", low=0.0, example="0.001"),
    "valve_friction_range": Option("range", "N·m", low=0.0, nullable=True, example="[0.001, 0.004]"),
    "valve_damping_range": Option("range", "N·m·s/rad", low=0.0, nullable=True, example="[0.0005, 0.002]"),
    "valve_locked": Option("bool", nullable=True),
    "goal_tolerance": Option("number", "m", low=0.0, low_open=True, example="0.01"),
    "goal_angle_deg": Option("number", "degrees", low=0.0, low_open=True, high=180.0, nullable=True, example="90"),
    "turn_direction": Option("choice", example='"toward"'),
    "reward_mode": Option("choice", example='"sparse"'),
    "grip_offset_range": Option("range", "m", nullable=True, example="[-0.004, 0.004]"),
    "grip_steps": Option("int", low=1, example="3"),
    "handle_length": Option("number", "m", low=0.0, low_open=True, nullable=True, example="0.04"),
    "handle_radius": Option("number", "m", low=0.0, low_open=True, nullable=True, example="0.007"),
    "axle_radius": Option("number", "m", low=0.0, low_open=True, nullable=True, example="0.012"),
    "valve_scale": Option("number", low=0.0, low_open=True, example="1.0"),
    "push_min_improvement": Option("number", "share of the turn", low=0.0, high=1.0, example="0.05"),
    "reach_min_improvement": Option("number", "m", low=0.0, example="0.002"),
    "observe_valve": Option("bool"),
    "observe_targets": Option("bool"),
    "render_mode": Option("choice", nullable=True, example='"rgb_array"'),
    "render_width": Option("int", "pixels", low=1, example="320"),
    "render_height": Option("int", "pixels", low=1, example="240"),
    # the servo model instead of PyBullet's ideal motors (bc2rl.envs.actuator; docs/REAL.md, "The actuator model")
    "actuator": Option("actuator", nullable=True, example='"omx"'),
    "actuator_ranges": Option("actuator_ranges", nullable=True, example='{"zero_offset": [-0.017, 0.017]}'),
    # when a step's wait for the servos ends: with the actuator and on the real arm (SETTLE_RULES)
    "settle": Option("choice", example='"still"'),
    "target_lag_deadband": Option("number", "rad", low=0.0, high=TARGET_LAG_DEADBAND_MAX, example="0.04"),
    # the valve's angle read by a simulated camera from rendered markers (bc2rl.envs.markers.SimCamera)
    "valve_camera": Option("valve_camera", nullable=True, example='{"distance": 0.28}'),
    # where the arm and the valve are: an object only code can pass (bc2rl.hardware's real arm), never JSON
    "world": Option("world", nullable=True),
}


def _choices() -> dict[str, tuple]:
    """The accepted values of the enumerated options."""
    from bc2rl.envs.actuator import SETTLE_RULES
    from bc2rl.envs.tasks import REWARD_MODES

    return {"active_joints": ACTIVE_JOINT_SETS, "turn_direction": tuple(TURN_DIRECTIONS),
            "reward_mode": REWARD_MODES, "render_mode": RENDER_MODES, "settle": SETTLE_RULES}


def _show(value) -> str:
    """``value`` as the user wrote it in JSON where it has a JSON form (true, null, [1, 2]), else its repr."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    try:
        return json.dumps(value)
    except (TypeError, ValueError):
        return repr(value)


def _is_bool(v) -> bool:
    return isinstance(v, (bool, np.bool_))


def _is_number(v) -> bool:
    if not isinstance(v, numbers.Real) or _is_bool(v):  # bool is an int to Python, but true is no friction
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer too large for a float
        return False


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not _is_bool(v)


def _is_sequence(v) -> bool:
    return isinstance(v, (list, tuple)) or (isinstance(v, np.ndarray) and v.ndim == 1)


def _bounds(opt: Option) -> str:
    """The limits in words: "positive", "at least 0", "in (0, 180]", ..."""
    low = None if opt.low is None else f"{opt.low:g}"
    if opt.low is not None and opt.high is not None:
        if opt.low == -opt.high and not opt.low_open:
            return f"within ±{opt.high:.4g}"
        if opt.low == 0 and opt.low_open:
            return f"positive and at most {opt.high:g}"
        return f"in {'(' if opt.low_open else '['}{low}, {opt.high:g}]"
    if opt.low is not None:
        return ("positive" if opt.low == 0 else f"above {low}") if opt.low_open else f"at least {low}"
    return f"at most {opt.high:g}"


def _within(opt: Option, v: float) -> bool:
    if opt.low is not None and (v < opt.low or (opt.low_open and v == opt.low)):
        return False
    return opt.high is None or v <= opt.high


def _unit(opt: Option) -> str:
    return f" ({opt.unit})" if opt.unit else ""


def _refuse_unknown(name) -> None:
    if name == "task":
        raise ValueError("task is not an env option: choose the task with --task (or the env's id)")
    close = difflib.get_close_matches(str(name), OPTIONS, n=3, cutoff=0.6)
    said = ", ".join(close[:-1]) + " or " + close[-1] if len(close) > 1 else "".join(close)
    hint = f"did you mean {said}?" if close else f"the options are {', '.join(OPTIONS)}"
    raise ValueError(f"unknown env option {_show(name)}: {hint} (docs/guide/tasks.md, 'Env options', says what each does)")


def _check_one(name: str, value, opt: Option, choices: dict[str, tuple]) -> None:
    """Refuse a bad ``value`` of option ``name`` (ValueError, one line naming the option and the fix)."""
    if value is None and opt.nullable:
        return
    null = " or null" if opt.nullable else ""
    fix = f": e.g. {opt.example}" if opt.example else ""
    if opt.kind == "bool":
        if not _is_bool(value):
            raise ValueError(f"{name} must be true or false{null}, not {_show(value)}{fix}")
    elif opt.kind in ("number", "int"):
        if opt.kind == "int" and not _is_int(value):
            raise ValueError(f"{name} must be a whole number{_unit(opt)}{null}, not {_show(value)}{fix}")
        if not _is_number(value):
            raise ValueError(f"{name} must be a finite number{_unit(opt)}{null}, not {_show(value)}{fix}")
        if not _within(opt, value):
            raise ValueError(f"{name} must be {_bounds(opt)}{_unit(opt)}, not {_show(value)}{fix}")
    elif opt.kind == "range":
        if not _is_sequence(value) or len(value) != 2 or not all(_is_number(v) for v in value):
            raise ValueError(f"{name} must be a [lo, hi] pair of finite numbers{_unit(opt)}{null}, "
                             f"not {_show(value)}{fix}")
        lo, hi = (float(v) for v in value)
        if lo > hi:
            raise ValueError(f"{name} {_show(value)} has lo above hi: give {_show([hi, lo])}")
        if not (_within(opt, lo) and _within(opt, hi)):
            raise ValueError(f"{name}'s ends must be {_bounds(opt)}{_unit(opt)}, not {_show(value)}{fix}")
    elif opt.kind == "choice":
        allowed = choices[name]
        if not isinstance(value, str) or value not in allowed:
            said = ", ".join(_show(c) for c in allowed) + (", null" if opt.nullable else "")
            raise ValueError(f"{name} must be one of {said}, not {_show(value)}")
    elif opt.kind == "joints":
        allowed = choices[name]
        ok = _is_sequence(value) and all(_is_int(j) for j in value) and tuple(int(j) for j in value) in allowed
        if not ok:
            said = ", ".join(_show(list(s)) for s in allowed)
            raise ValueError(f"{name} must be one of {said} (joint numbers), not {_show(value)}")
    elif opt.kind == "joint_angles":
        from bc2rl.envs.kinematics import ARM_JOINTS, arm_geometry

        if not _is_sequence(value) or len(value) != len(ARM_JOINTS) or not all(_is_number(v) for v in value):
            raise ValueError(f"{name} must be {len(ARM_JOINTS)} joint angles in {opt.unit} "
                             f"({', '.join(ARM_JOINTS)}){null}, not {_show(value)}{fix}")
        geometry = arm_geometry()
        for joint, q, lo, hi in zip(ARM_JOINTS, value, geometry.lower, geometry.upper):
            if not lo <= q <= hi:
                raise ValueError(f"{name}: {joint} at {q:g} rad is outside its limits [{lo:.3g}, {hi:.3g}] rad: "
                                 "give an angle within them")
    elif opt.kind == "actuator":
        from bc2rl.envs.actuator import REALITIES, ActuatorParams

        if not (isinstance(value, dict) or (isinstance(value, str) and value in REALITIES)):
            raise ValueError(f"{name} must be one of {', '.join(_show(r) for r in REALITIES)}, an object of actuator "
                             f"parameters{null}, not {_show(value)}{fix}")
        if isinstance(value, dict):
            try:
                ActuatorParams.from_dict(value)
            except ValueError as e:
                raise ValueError(f"{name} {_show(value)}: {e}") from None
    elif opt.kind == "actuator_ranges":
        from bc2rl.envs.actuator import ActuatorParams

        known = set(ActuatorParams().as_dict())
        if not isinstance(value, dict) or not value:
            raise ValueError(f"{name} must be an object of actuator parameters and [lo, hi] ranges{null}, "
                             f"not {_show(value)}{fix}")
        for key, pair in value.items():
            if key not in known:
                raise ValueError(f"{name}: unknown actuator parameter {_show(key)}: the parameters are "
                                 f"{', '.join(sorted(known))}")
            if (not _is_sequence(pair) or len(pair) != 2 or not all(_is_number(v) for v in pair)
                    or pair[0] > pair[1]):
                raise ValueError(f"{name} {_show(value)}: {key} must be a [lo, hi] pair of finite numbers, lo ≤ hi, "
                                 f"not {_show(pair)}")
            for end in pair:  # every draw must be a valid actuator
                try:
                    ActuatorParams.from_dict({key: end})
                except ValueError as e:
                    raise ValueError(f"{name} {_show(value)}: {e}") from None
    elif opt.kind == "valve_camera":
        from bc2rl.envs.markers import MarkerError, SimCamera

        try:
            SimCamera.of(value)
        except MarkerError as e:
            raise ValueError(f"{name} {_show(value)}: {e}: e.g. {opt.example}, or true for the defaults") from None
    elif opt.kind == "world":
        from bc2rl.envs.world import World

        if not isinstance(value, World):
            raise ValueError(f"{name} must be a bc2rl.envs.world.World (code passes one, e.g. "
                             f"bc2rl.hardware's real arm){null}, not {_show(value)}: leave it out for the simulation")
    else:  # a kind this module forgot: its own bug, not the user's
        raise AssertionError(f"env option {name} has an unknown kind {opt.kind!r}")


def _check_valve_size(kwargs: dict) -> None:
    """The options that only make sense together: the handle's size, and the grip on the handle."""
    from bc2rl.envs.robot import sized_valve, valve_shape
    from bc2rl.envs.tasks import GRIP_RADIUS

    shape = sized_valve(kwargs.get("handle_length"), kwargs.get("handle_radius"), kwargs.get("axle_radius"),
                        kwargs.get("valve_scale", 1.0))  # its ValueErrors name the options and the fix
    offsets = kwargs.get("grip_offset_range")
    if offsets is not None:
        # the grip point moves with the handle's length (ValveEnv.grip_radius_nominal); offsets do not scale
        radius = GRIP_RADIUS * shape.stem_length / valve_shape().stem_length
        lo, hi = shape.axle_radius - radius, shape.stem_length - radius
        if not (lo <= offsets[0] and offsets[1] <= hi):
            raise ValueError(f"grip_offset_range {_show(offsets)} moves the grip off the handle (its grip point is "
                             f"{radius:.4f} m from the axle, the handle spans {shape.axle_radius:.4f}–"
                             f"{shape.stem_length:.4f} m): keep both offsets within [{lo:.4f}, {hi:.4f}] m")


def check_env_options(task: str, kwargs: dict) -> None:
    """Refuse bad env options for ``task`` (a task name such as "reach-valve" or an env kind such as
    "reach"): a ValueError whose one line names the option, what it must be and the fix. Checks names,
    types and limits, without building an env; ``kwargs`` are the env's keyword arguments but ``task``."""
    from bc2rl.envs.tasks import TASKS, get_task

    if task not in {spec.kind for spec in TASKS.values()}:
        get_task(task)  # a ValueError naming the tasks, unless ``task`` is one's name
    if not isinstance(kwargs, dict):
        raise ValueError(f"env options must be an object of option names and values, not {_show(kwargs)}")
    choices = _choices()
    for name, value in kwargs.items():
        if name not in OPTIONS:
            _refuse_unknown(name)
        _check_one(name, value, OPTIONS[name], choices)
    _check_valve_size(kwargs)
    if kwargs.get("actuator_ranges") and kwargs.get("actuator") is None:
        raise ValueError('actuator_ranges draws the servo model\'s parameters: set actuator too (e.g. "actuator": "omx")')


def with_defaults(kwargs: dict) -> dict:
    """``kwargs`` with every env option it leaves out at the env's default (ValveEnv's signature), so
    that two sets of options can be compared by what they build, not by how they were written."""
    import inspect

    from bc2rl.envs.valve_env import ValveEnv

    params = inspect.signature(ValveEnv.__init__).parameters
    return {**{k: p.default for k, p in params.items() if k not in ("self", "task")}, **kwargs}
