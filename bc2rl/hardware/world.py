"""The real world below :class:`~bc2rl.envs.valve_env.ValveEnv`: the OpenManipulator-X on its
Dynamixel bus and the valve's sensor (the simulated one is :class:`bc2rl.envs.world.PyBulletWorld`).

- a step sends the increment, then waits until every joint's Moving flag is clear (or the
  setup's ``settle_timeout``) and observes; ``info["settle_time"]`` says how long it took;
- a reset drives the arm to the task's start through a safe waypoint (up and back, clear of the
  plate and the valve), asks the operator to set the valve, and checks the sensor's reading;
- the work-area guard: a commanded target whose forward kinematics leaves the work area (below
  the plate, outside the box) or comes near the valve with an arm link is refused: nothing is
  sent, and the env ends the episode as a failure;
- the grip (turn tasks) is read from the gripper: a close stalled on the handle, its current
  above ``grip_current``, is both fingers pressing, so the task's GripMonitor serves unchanged.
"""

from __future__ import annotations

import math
import time
from typing import Any

import gymnasium as gym
import numpy as np

from bc2rl.envs.actuator import GRIP_CLOSE_WAIT, RESET_WAYPOINT, Settler, reset_path
from bc2rl.envs.kinematics import arm_geometry, planar_points, tool_position
from bc2rl.envs.robot import GRASP_PHYSICS, GRIPPER_CLOSED, GRIPPER_OPEN
from bc2rl.envs.tasks import grip_point, in_work_area
from bc2rl.envs.world import World
from bc2rl.hardware.openmanipulator_x import ARM, RobotFault
from bc2rl.hardware.setup import Setup
from bc2rl.hardware.valve_sensor import ValveSensor

#: How close (m) an arm link (the upper arm and the forearm, not the gripper) may come to the valve.
LINK_CLEARANCE = 0.025
#: The reset's waypoint: arm raised and drawn back, clear of the plate and the valve (rad).
SAFE_WAYPOINT = np.array(RESET_WAYPOINT)
#: A stalled close: the fingers stopped at least this far (m) short of closed on nothing.
STALL_MARGIN = 0.002
#: How often the settle loop reads the Moving flags, s.
POLL = 0.005


class EmergencyStop(RuntimeError):
    """The operator pressed the emergency-stop key: the arm holds where it is."""


class Operator:
    """The person beside the arm, as the real world needs them: setting the valve before an
    episode, and the emergency-stop key. The panel implements it (bc2rl.teleop)."""

    def set_valve(self, angle_deg: float, reading_deg: float | None) -> bool:
        """Ask for the handle at ``angle_deg`` (the sensor reads ``reading_deg``); True once confirmed."""
        raise NotImplementedError

    def emergency_stop(self) -> bool:
        """Whether the emergency-stop key was pressed since the last call."""
        return False

    def judge_success(self, computed: bool) -> bool:
        """At an episode's end, whether it succeeded, as the operator sees it (``computed``: the env's verdict)."""
        return computed


class OperatorJudgesSuccess(gym.Wrapper):
    """Success as the operator confirms it at each episode's end, where no sensor measures the task
    (reach-valve on a setup without one: the env's verdict rests on a hand-measured valve pose).
    ``info["computed_success"]`` keeps the env's own verdict."""

    def __init__(self, env: gym.Env, operator: Operator) -> None:
        super().__init__(env)
        self.operator = operator

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            info = {**info, "computed_success": bool(info.get("is_success")),
                    "is_success": self.operator.judge_success(bool(info.get("is_success")))}
        return obs, reward, terminated, truncated, info


def _segment_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> float:
    """The least distance between segments ab and cd in the plane."""
    def point_segment(p, s0, s1):
        v = s1 - s0
        t = 0.0 if not v.any() else float(np.clip(np.dot(p - s0, v) / np.dot(v, v), 0.0, 1.0))
        return float(np.hypot(*(p - (s0 + t * v))))
    ab, cd = b - a, d - c
    den = ab[0] * cd[1] - ab[1] * cd[0]
    if den:
        t = ((c - a)[0] * cd[1] - (c - a)[1] * cd[0]) / den
        u = ((c - a)[0] * ab[1] - (c - a)[1] * ab[0]) / den
        if 0 <= t <= 1 and 0 <= u <= 1:
            return 0.0
    return min(point_segment(a, c, d), point_segment(b, c, d), point_segment(c, a, b), point_segment(d, a, b))


class WorkAreaGuard:
    """Whether a joint target is safe to send: its tool point inside the task's work area, and the
    upper arm and forearm clear of the valve's axle and handle."""

    def __init__(self, setup: Setup) -> None:
        self.axle = np.array(setup.valve.axle)
        self.valve = setup.valve

    def problem(self, q: np.ndarray, handle_angle: float) -> str | None:
        """Why target ``q`` (joint1..joint4, rad) is unsafe, or None."""
        g = arm_geometry()
        if np.any(q < g.lower - 1e-9) or np.any(q > g.upper + 1e-9):
            return "outside the joint limits"
        if not in_work_area(tool_position(q)):
            return "the tool point would leave the work area"
        points = planar_points(q[1:4])
        tip = grip_point(self.axle, handle_angle, self.valve.handle_length)
        for a, b in zip(points[:2], points[1:3]):  # joint2→joint3, joint3→joint4: the links that must not touch
            if _segment_distance(a, b, self.axle, self.axle) < LINK_CLEARANCE + self.valve.axle_radius:
                return "an arm link would hit the valve's axle"
            if _segment_distance(a, b, self.axle, tip) < LINK_CLEARANCE + self.valve.handle_radius:
                return "an arm link would hit the valve's handle"
        return None


class RealWorld(World):
    """The real arm (:class:`~bc2rl.hardware.openmanipulator_x.OpenManipulatorX`, connected) and valve."""

    name = "real"

    def __init__(self, robot, setup: Setup, sensor: ValveSensor, operator: Operator, valve_locked: bool,
                 needs_valve: bool, settle: str = "moving") -> None:
        self.robot, self.setup, self.sensor, self.operator = robot, setup, sensor, operator
        self.valve_locked, self.needs_valve = valve_locked, needs_valve
        self.guard = WorkAreaGuard(setup)
        self._targets = np.zeros(4)
        self._gripper_target: float | None = None
        self._state: dict | None = None
        self._handle_angle = 0.0  # the angle the operator set (the valve's angle where no sensor reads it)
        self._refused: str | None = None
        self.settle_times: list[float] = []
        self.settler = Settler(settle)

    @property
    def targets(self) -> np.ndarray:
        return self._targets

    @property
    def gripper_target(self) -> float | None:
        return self._gripper_target

    def configuration(self, config: dict) -> dict:
        x, z = self.setup.valve.axle
        return {**config, "valve_x": float(x), "valve_z": float(z)}

    # ------------------------------------------------------------------ reading
    def _read(self) -> dict:
        self._state = self.robot.read_state()
        return self._state

    def _positions(self) -> dict[str, float]:
        return (self._state or self._read())["position"]

    def joint_and_gripper_positions(self) -> tuple[np.ndarray, float]:
        p = self._positions()
        return np.array([p[m] for m in ARM]), float(p["gripper"])

    def tool_and_pinch_positions(self) -> tuple[np.ndarray, np.ndarray]:
        q = self.joint_positions()
        return tool_position(q), tool_position(q, hand=arm_geometry().pinch)

    def valve_angle(self) -> float:
        angle = self.sensor.angle()
        return self._handle_angle if angle is None else float(angle)

    def finger_forces(self) -> tuple[float, float]:
        state = self._state or self._read()
        stalled = (self._gripper_target == GRIPPER_CLOSED
                   and state["position"]["gripper"] > GRIPPER_CLOSED + STALL_MARGIN
                   and abs(state["gripper_current"]) >= self.setup.arm.grip_current)
        force = 2 * GRASP_PHYSICS.contact_force if stalled else 0.0  # a pressing finger, as the monitor counts it
        return force, force

    def camera_image(self, width: int, height: int) -> np.ndarray:
        """The valve camera's last frame (a camera sensor's), resized to ``width`` × ``height``."""
        frame = getattr(self.sensor, "frame", None)
        if frame is None:
            raise NotImplementedError("the real world's camera is its camera sensor's: this setup's valve.sensor is "
                                      f"{self.setup.valve.sensor.type}, or it has sent no frame yet")
        import cv2

        return cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA)

    def forbidden_contact(self) -> bool:
        """Whether the measured pose puts an arm link on the valve (the geometry stands in for contact sensing)."""
        problem = self.guard.problem(self.joint_positions(), self.valve_angle())
        return problem is not None and "valve" in problem

    # ------------------------------------------------------------------ commanding
    def command(self, targets: np.ndarray) -> np.ndarray:
        g = arm_geometry()
        targets = np.clip(np.asarray(targets, dtype=float), g.lower, g.upper)
        problem = self.guard.problem(targets, self.valve_angle())
        if problem is not None:
            self._refused = problem  # nothing is sent: the env ends the episode as a failure
            return self._targets
        self._refused = None
        sent = self.robot.send_action({f"{m}.pos": float(v) for m, v in zip(ARM, targets)})
        self._targets = np.array([sent[f"{m}.pos"] for m in ARM])
        return self._targets

    def set_gripper(self, target: float) -> None:
        self._gripper_target = float(target)
        self.robot.send_action({"gripper.pos": float(target)})

    def settle(self, motors: tuple[str, ...] = ARM) -> dict[str, Any]:
        """Wait until none of ``motors`` moves (the arm's joints: the gripper closes over several steps,
        as the simulated one does), or the setup's ``settle_timeout``."""
        if self._refused is not None:
            return {"refused": self._refused, "settle_time": 0.0}
        start = time.monotonic()
        deadline = start + self.setup.arm.settle_timeout
        time.sleep(POLL)  # the servos raise Moving once their profile starts
        self.settler.start()
        while True:
            if self.operator.emergency_stop():
                self.robot.hold()
                raise EmergencyStop("emergency stop: the arm holds where it is")
            state = self._read()
            now = time.monotonic()
            readings = [state["position"][m] for m in ARM]
            if self.settler.done(now - start, any(state["moving"][m] for m in motors), readings) or now >= deadline:
                break
            time.sleep(POLL)
        elapsed = time.monotonic() - start
        self.settle_times.append(elapsed)
        self.robot.check_torque()  # once a step: a servo that lost torque (a brown-out) ends the session
        return {"settle_time": elapsed, "settle_timeout": elapsed >= self.setup.arm.settle_timeout}

    # ------------------------------------------------------------------ reset
    def _drive(self, goal: np.ndarray, handle_angle: float) -> None:
        """Move to ``goal`` in steps of at most the setup's ``max_step``, each checked and settled, until the
        goal itself is sent uncapped (:func:`~bc2rl.envs.actuator.reset_path`)."""
        for q in reset_path(self.joint_positions(), goal, self.setup.arm.max_step):
            problem = self.guard.problem(q, handle_angle)
            if problem is None:
                self.command(q)
                problem = self._refused  # checked again at the valve's measured angle
            if problem is not None:
                raise RobotFault(f"the reset path is blocked: {problem} at {np.round(q, 3).tolist()} rad; move the "
                                 "arm clear by hand (torque off: `python cli.py robot release SETUP`) and retry")
            self.settle()
            if np.array_equal(self._targets, goal):
                return
        raise RobotFault(f"the reset could not reach the start {np.round(goal, 3).tolist()} rad (the arm reads "
                         f"{np.round(self.joint_positions(), 3).tolist()}): check for a blocked or overloaded joint "
                         "(`python cli.py robot check SETUP`)")

    def reset(self, config: dict, q0: np.ndarray, gripper: float, finger_start: float | None = None,
              settle_steps: int = 0) -> None:
        angle = float(config["handle_angle"])
        self._state = None
        self._targets = self.joint_positions().copy()
        grasp_start = finger_start is not None  # turn-valve starts holding the handle: close once in place
        self.set_gripper(GRIPPER_OPEN if grasp_start else gripper)
        waypoint = SAFE_WAYPOINT.copy()
        waypoint[0] = self._targets[0]
        self._drive(waypoint, self.valve_angle())
        self._set_valve(angle)
        self._drive(np.asarray(q0, dtype=float), angle)
        if grasp_start:  # the task starts holding the handle: wait until the fingers have closed on it
            self.set_gripper(gripper)
            time.sleep(GRIP_CLOSE_WAIT)
            self.settle((*ARM, "gripper"))
        self._state = None

    def _set_valve(self, angle: float) -> None:
        """Ask the operator to set the handle at ``angle`` and check the sensor agrees."""
        tolerance = self.setup.valve.angle_tolerance_deg
        while True:
            reading = self.sensor.angle()
            if not self.operator.set_valve(math.degrees(angle), None if reading is None else math.degrees(reading)):
                raise EmergencyStop("the operator stopped the session at the valve prompt")
            reading = self.sensor.angle()
            if reading is None or abs(math.degrees(reading - angle)) <= tolerance:
                break
        self._handle_angle = angle if reading is None else float(reading)

    def close(self) -> None:
        try:
            if self.robot.is_connected:
                self.robot.disconnect()
        finally:
            self.sensor.close()
