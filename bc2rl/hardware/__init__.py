"""The real OpenManipulator-X and its valve: LeRobot devices on LeRobot's Dynamixel bus, the
valve's sensors, the setup file, the real world below the env, and an emulated servo bus.

Importing this package imports nothing heavy; :func:`make_real_env` builds the env on a real arm.
"""

from __future__ import annotations

from bc2rl.envs.options import with_defaults
from bc2rl.hardware.setup import Setup, SetupError, load_setup

#: Env options a setup fixes or the real arm is itself: the valve's place and friction, the servos, the valve's
#: sensor (a policy trained with the simulated camera reads the setup's sensor on the arm).
SETUP_FIXED_OPTIONS = ("valve_x_range", "valve_z_range", "valve_friction_range", "valve_damping_range", "actuator",
                       "actuator_ranges", "valve_camera")


#: What the env on the real arm observes and waits for unless told otherwise, on the tasks of
#: ARM_DEFAULT_KINDS: a joint target's lag within 0.04 rad reads as 0 (a servo rests off its goal, where a
#: sim-trained policy saw 0 at rest), and a step waits until no reading changes for 20 ms. Neither changes
#: the simulator's defaults; on the emulated omx arms they bring reach-valve's recipes most of the way back
#: and cost the grasp tasks' (docs/results/reality-gap.md, "The reality gap"), which run with the simulator's settings.
#: ``--env-kwargs '{"target_lag_deadband": 0, "settle": "moving"}'`` turns them off. A policy trained with the
#: servo model (its env options name an ``actuator``) observed a servo's lag already and gets none of them.
ARM_ENV_DEFAULTS = {"target_lag_deadband": 0.04, "settle": "still"}
ARM_DEFAULT_KINDS = ("reach", "push")
#: The same options at the simulator's defaults (what turns ARM_ENV_DEFAULTS off).
SIM_ENV_SETTINGS = {k: with_defaults({})[k] for k in ARM_ENV_DEFAULTS}


def make_real_env(task: str, setup: Setup, operator, variant: str = "thesis", env_kwargs: dict | None = None,
                  calibration_dir=None, calibrate: bool = False):
    """The task's env on the real arm of ``setup`` (connected, configured, holding its pose).

    The valve's place and size come from the setup instead of being sampled; the rest of the
    variant's options (the handle's start angle, the start pose's noise) are kept: the operator is
    asked to set the handle before each episode. :data:`ARM_ENV_DEFAULTS` apply on reach and push tasks
    unless ``env_kwargs`` says otherwise or names an ``actuator`` (a policy trained with the servo model). ``operator``: a :class:`bc2rl.hardware.world.Operator`.
    """
    from bc2rl.envs import get_task, make_env
    from bc2rl.hardware.config_openmanipulator_x import OpenManipulatorXConfig
    from bc2rl.hardware.openmanipulator_x import OpenManipulatorX
    from bc2rl.hardware.valve_sensor import open_sensor
    from bc2rl.hardware.world import RealWorld

    spec = get_task(task)
    sensor_setup = setup.valve.sensor
    if spec.kind != "reach" and sensor_setup.type == "none":
        raise SetupError(f"{task} observes the valve's angle, and setup {setup.path or setup.arm.port} has no valve "
                         "sensor: set valve.sensor (dynamixel or serial) in the setup file")
    defaults = ARM_ENV_DEFAULTS if spec.kind in ARM_DEFAULT_KINDS and not (env_kwargs or {}).get("actuator") else {}
    kwargs = {**defaults, **spec.env_kwargs(variant), **(env_kwargs or {}), **setup.env_kwargs()}
    for fixed in SETUP_FIXED_OPTIONS:
        kwargs.pop(fixed, None)
    on_bus = sensor_setup.type == "dynamixel" and sensor_setup.port in (None, setup.arm.port)
    extra = ({"valve_id": sensor_setup.id, "valve_zero_ticks": sensor_setup.zero_ticks,
              "valve_direction": sensor_setup.direction} if on_bus else {})
    robot = OpenManipulatorX(OpenManipulatorXConfig.from_setup(setup.arm, calibration_dir, **extra))
    robot.connect(calibrate=calibrate)
    sensor = None
    try:
        robot.require_calibration()
        sensor = open_sensor(setup, robot)
        world = RealWorld(robot, setup, sensor, operator, valve_locked=spec.kind == "reach",
                          needs_valve=spec.kind != "reach", settle=kwargs.get("settle", "moving"))
        return make_env(task, world=world, **kwargs)
    except BaseException:
        if sensor is not None:
            sensor.close()
        robot.disconnect()
        raise


__all__ = ["ARM_DEFAULT_KINDS", "ARM_ENV_DEFAULTS", "SETUP_FIXED_OPTIONS", "SIM_ENV_SETTINGS", "Setup", "SetupError", "load_setup", "make_real_env"]
