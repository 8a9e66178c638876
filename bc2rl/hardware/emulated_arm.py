"""The emulated OpenManipulator-X: the servo bus emulator (:mod:`bc2rl.hardware.emulator`) backed
by the simulated arm and valve, running in real time (and, for a camera sensor, the emulated camera:
:mod:`bc2rl.hardware.emulated_camera`).

Goal Position and Torque Enable reach the simulated joints; Present Position, Velocity, Current
and Moving are read back from the physics; a valve encoder (setup sensor ``dynamixel``) reads the
simulated valve. What it models and does not is in docs/guide/emulator.md ("What the emulator models"). This module
knows the Dynamixel registers and the simulated world's interface, never PyBullet itself.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from bc2rl.envs import get_task
from bc2rl.envs.actuator import CURRENT_PER_NM, SETTING_REGISTERS, VELOCITY_UNIT, ActuatorParams
from bc2rl.envs.robot import GRASP_PHYSICS, GRIPPER_CLOSED, GRIPPER_OPEN, PUSH_GRIPPER_FORCE, sized_valve
from bc2rl.envs.valve_env import SUBSTEPS, TIME_STEP
from bc2rl.envs.world import PyBulletWorld
from bc2rl.hardware.emulator import EmulatedServo, ServoBusEmulator
from bc2rl.envs.actuator import GRIPPER_M_PER_RAD
from bc2rl.envs.options import with_defaults
from bc2rl.hardware.openmanipulator_x import ARM, REST_POSE, TICKS_PER_TURN, from_ticks, to_ticks
from bc2rl.hardware.setup import Setup
from bc2rl.hardware.world import Operator

#: A limp joint's resistance to being back-driven through its gearbox (N·m; a stand-in, docs/guide/emulator.md).
LIMP_FRICTION = 0.3
#: Goal_Current's unit is 2.69 mA; ROBOTIS's gripper setting (200) gives the simulated fingers their force.
GRIPPER_CURRENT_REF = 200


class SimulatedArm:
    """The plant behind the emulated servos: one :class:`PyBulletWorld` stepped in real time
    (``speed`` times faster where asked: the physics and the servo model advance by the same
    simulated time per step either way) by a thread, under the bus's lock.

    ``reality``: the arm's env options (``actuator``, ``valve_friction``, ``valve_damping``;
    :func:`bc2rl.envs.actuator.reality_options`); None is the ideal arm, PyBullet's position motors.
    With one, the servos' registers (gains, profile, Drive Mode) shape the motion through the servo
    model, as the firmware's do."""

    def __init__(self, setup: Setup, task: str = "reach-valve", speed: float = 1.0, reality: dict | None = None) -> None:
        spec = get_task(task)
        self.setup, self.kind, self.speed = setup, spec.kind, float(speed)
        v = setup.valve
        shape = sized_valve(v.handle_length, v.handle_radius, v.axle_radius)
        self.grasps = spec.kind in ("turn", "reach-turn")
        actuator = None if reality is None or reality.get("actuator") is None else ActuatorParams.from_dict(reality["actuator"])
        markers = setup.valve.sensor.layout if setup.valve.sensor.type == "camera" else None  # a camera sees them
        self.world = PyBulletWorld(shape, self.grasps, locked=spec.kind == "reach", time_step=TIME_STEP,
                                   substeps=SUBSTEPS, actuator=actuator, markers=markers)
        #: the gripper's true finger travel per servo radian (the driver assumes GRIPPER_M_PER_RAD)
        self._travel = actuator.gripper_m_per_rad if actuator is not None else GRIPPER_M_PER_RAD
        x, z = v.axle
        q0 = REST_POSE.copy()  # as the last session left it: holding its rest pose
        valve = {k: (reality or {}).get(k, with_defaults({})[k]) for k in ("valve_friction", "valve_damping")}
        self.world.reset({"valve_x": x, "valve_z": z, "handle_angle": 0.0, **valve}, q0, GRIPPER_CLOSED)
        self.ids = dict(setup.arm.ids)
        self.names = {i: name for name, i in self.ids.items()}
        self.valve_id = v.sensor.id if v.sensor.type == "dynamixel" else None
        self.lock = threading.RLock()
        self._torque = {name: True for name in self.ids}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.steps = 0

    # ------------------------------------------------------------------ the bus
    def servos(self) -> list[EmulatedServo]:
        """The servos on the arm's bus: the five of the arm, and the valve's encoder where it shares the bus."""
        out = []
        for name, i in self.ids.items():
            out.append(EmulatedServo(i))
        s = self.setup.valve.sensor
        if self.valve_id is not None and s.port in (None, self.setup.arm.port):
            out.append(EmulatedServo(self.valve_id))
        with self.lock:
            self.before_read(out)
            for servo in out:
                servo.set("Goal_Position", servo.get("Present_Position"))
                servo.set("Torque_Enable", int(servo.id != self.valve_id))
                self._sync_settings(servo)
        return out

    def _sync_settings(self, servo: EmulatedServo) -> None:
        """Hand a joint servo's motion registers to the servo model (power-on values at first)."""
        name = self.names.get(servo.id)
        if self.world.servos is None or name is None or name == "gripper":
            return
        self.world.servos.set_setting(ARM.index(name), **{f: servo.get(reg) for reg, f in SETTING_REGISTERS.items()})

    def on_write(self, servo: EmulatedServo, address: int, data: bytes) -> None:
        name = self.names.get(servo.id)
        if name is None:
            return
        touched = lambda reg: address <= EmulatedServo.locate(reg)[0] < address + len(data)  # noqa: E731
        with self.lock:
            if any(touched(reg) for reg in SETTING_REGISTERS):
                self._sync_settings(servo)
            if touched("Torque_Enable"):
                self._torque[name] = bool(servo.get("Torque_Enable"))
                if not self._torque[name]:
                    self.world.release(None if name == "gripper" else ARM.index(name), LIMP_FRICTION)
            if self._torque[name] and (touched("Torque_Enable") or touched("Goal_Position") or touched("Goal_Current")):
                goal = servo.get("Goal_Position") - servo.get("Homing_Offset")
                if name == "gripper":  # the driver's metres are the assumed travel's; the fingers move the true one's
                    opening = from_ticks(name, goal) * self._travel / GRIPPER_M_PER_RAD
                    self.world.command_gripper(float(np.clip(opening, GRIPPER_CLOSED, GRIPPER_OPEN)),
                                               self._gripper_force(servo))
                else:
                    self.world.command_joint(ARM.index(name), from_ticks(name, goal))

    def _gripper_force(self, servo: EmulatedServo) -> float:
        full = GRASP_PHYSICS.gripper_force if self.grasps else PUSH_GRIPPER_FORCE
        return full * min(servo.get("Goal_Current"), 1193) / GRIPPER_CURRENT_REF

    def before_read(self, servos: list[EmulatedServo]) -> None:
        with self.lock:
            q, opening = self.world.joint_and_gripper_positions()
            vel = self.world.joint_velocities()
            chain = self.world.servos
            if chain is not None:
                moving, status, torque, enabled = chain.moving(), chain.moving_status(), chain.torque, chain.enabled
                trajectory, trajectory_v, _ = chain.desired()
            for servo in servos:
                if servo.id == self.valve_id:
                    s = self.setup.valve.sensor
                    ticks = s.zero_ticks + s.direction * self.world.valve_angle() * TICKS_PER_TURN / (2 * math.pi)
                    servo.set("Present_Position", int(round(ticks)))
                    continue
                name = self.names.get(servo.id)
                if name is None:
                    continue
                homing = servo.get("Homing_Offset")
                if name == "gripper":
                    pos, v = opening * GRIPPER_M_PER_RAD / self._travel, self.world.gripper_velocity() / self._travel
                    # Current-based position mode: the position controller's output is the current, capped by
                    # Goal Current; the gripper keeps its factory P and no profile, so fingers held open by the
                    # handle, far from their goal, draw the cap whether or not they jiggle (P/128 per tick, the
                    # position mode's scaling: an assumption for this mode, docs/guide/emulator.md).
                    error = to_ticks(name, pos) - (servo.get("Goal_Position") - homing)
                    cap = servo.get("Goal_Current")
                    current = -float(np.clip(servo.get("Position_P_Gain") / 128.0 * error, -cap, cap))
                else:
                    i = ARM.index(name)
                    pos, v = q[i], vel[i]
                    current = 0.0
                is_moving = abs(v / VELOCITY_UNIT) > servo.get("Moving_Threshold")
                if chain is not None and name != "gripper":  # the servo model's own registers
                    current = torque[i] * CURRENT_PER_NM if enabled[i] else 0.0
                    is_moving = bool(moving[i])
                    servo.set("Moving_Status", int(status[i]))
                    servo.set("Position_Trajectory", to_ticks(name, trajectory[i]) + homing)
                    servo.set("Velocity_Trajectory", int(round(trajectory_v[i] / VELOCITY_UNIT)))
                servo.set("Present_Position", to_ticks(name, pos) + homing)
                servo.set("Present_Velocity", int(round(v / VELOCITY_UNIT)))
                servo.set("Present_Current", int(round(current)))
                servo.set("Moving", int(is_moving))

    def valve_angle(self) -> float:
        """The simulated handle's angle (rad), as a sensor on the axle reads it."""
        with self.lock:
            return float(self.world.valve_angle())

    # ------------------------------------------------------------------ the operator's hands
    def set_valve_angle(self, angle: float) -> None:
        """Turn the simulated handle to ``angle`` (rad), as the operator sets the real one by hand."""
        with self.lock:
            self.world.set_valve_angle(angle)

    # ------------------------------------------------------------------ real time
    def _run(self) -> None:
        dt = TIME_STEP / self.speed
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += dt
            with self.lock:
                self.world.step_physics()
                self.steps += 1
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:  # fell behind (a busy machine): drop the backlog rather than race
                next_t = time.monotonic()

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, daemon=True, name="emulated-arm-physics")
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.world.close()


#: How fast the emulator's hands turn the valve to where a prompt asks (deg/s): a person's quick turn, below
#: the sensors' max_turn_rate (a reading that jumps faster is refused as a misread).
HAND_TURN_RATE = 180.0
#: ... in steps this far apart (s of simulated time).
HAND_TICK = 0.02


class EmulatorHands(Operator):
    """The operator at an emulated arm, for rehearsals without a person: turns the simulated valve
    where the prompt asks, as a hand does (at ``turn_rate`` deg/s; None: at once), and confirms (and
    judges each episode by the env's own verdict)."""

    def __init__(self, emu: "EmulatedSetup", turn_rate: float | None = HAND_TURN_RATE) -> None:
        self.emu, self.turn_rate = emu, turn_rate

    def set_valve(self, angle_deg: float, reading_deg: float | None) -> bool:
        start = math.degrees(self.emu.arm.valve_angle())
        steps = 1 if self.turn_rate is None else max(1, math.ceil(abs(angle_deg - start) / self.turn_rate / HAND_TICK))
        for k in range(1, steps + 1):
            self.emu.arm.set_valve_angle(math.radians(start + (angle_deg - start) * k / steps))
            if k < steps:
                time.sleep(HAND_TICK / self.emu.arm.speed)
        return True


class EmulatedSetup:
    """The emulator of a whole setup: the arm's bus on a pty (``port``), a valve encoder on a bus of
    its own where the setup puts it there or a serial valve sensor on a pty of its own (``valve_link``: a
    symlink to that bus or line), the valve camera's frames; ``with
    EmulatedSetup(setup) as emu:`` runs it."""

    def __init__(self, setup: Setup, task: str = "reach-valve", link: str | None = None, speed: float = 1.0,
                 response_delay: float = 0.0, valve_link: str | None = None, reality: dict | None = None) -> None:
        s = setup.valve.sensor
        if s.type == "camera" and not str(s.camera).startswith("zmq://"):
            raise ValueError(f"the emulator serves the valve camera's frames over the network: set "
                             f"valve.sensor.camera to zmq://127.0.0.1:5555 (not {s.camera!r}) to rehearse")
        self.arm = SimulatedArm(setup, task, speed, reality)
        self.camera = None
        if s.type == "camera":  # the valve camera's frames, served as LeRobot's ZMQ camera reads them
            from bc2rl.hardware.emulated_camera import FrameServer

            try:
                self.camera = FrameServer(self.arm, setup)
            except ValueError:
                self.arm.close()
                raise
        self.bus = ServoBusEmulator(self.arm.servos(), link=link, baudrate=setup.arm.baudrate,
                                    response_delay=response_delay)
        self.bus.plant = self.arm
        self.valve_bus = self.sensor = None
        if s.type == "serial":
            from bc2rl.hardware.emulated_sensor import SerialSensorEmulator

            try:
                self.sensor = SerialSensorEmulator(self.arm.valve_angle, s, link=valve_link)
            except ValueError:
                self.bus.close()
                self.arm.close()
                raise
        if s.type == "dynamixel" and s.port not in (None, setup.arm.port):
            valve = EmulatedServo(s.id)
            self.valve_bus = ServoBusEmulator([valve], link=valve_link, baudrate=s.baudrate)
            self.valve_bus.plant = self.arm

    @property
    def port(self) -> str:
        return self.bus.port

    def servo(self, name_or_id: str | int) -> EmulatedServo:
        i = self.arm.ids[name_or_id] if isinstance(name_or_id, str) else name_or_id
        return self.bus.servos[i]

    def calibrate(self, setup: Setup) -> None:
        """Calibrate the emulated arm through the driver, as a user who confirms its readings does once
        (``setup``: the one pointing at this emulator; the calibration goes where it says)."""
        import builtins

        from bc2rl.hardware.config_openmanipulator_x import OpenManipulatorXConfig
        from bc2rl.hardware.openmanipulator_x import OpenManipulatorX

        robot = OpenManipulatorX(OpenManipulatorXConfig.from_setup(setup.arm))
        answer, builtins.input = builtins.input, lambda *a: "y"
        try:
            robot.connect(calibrate=True)
        finally:
            builtins.input = answer
            robot.disconnect()

    def __enter__(self) -> "EmulatedSetup":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        self.arm.start()
        self.bus.start()
        if self.valve_bus is not None:
            self.valve_bus.start()
        if self.sensor is not None:
            self.sensor.start()
        if self.camera is not None:
            self.camera.start()

    def close(self) -> None:
        for part in (self.camera, self.sensor):
            if part is not None:
                part.close()
        for bus in (self.bus, self.valve_bus):
            if bus is not None:
                bus.close()
        self.arm.close()
