"""The gymnasium environments: the arm, the valve and a task in one PyBullet world.

Kept thin in the spirit of panda-gym: :mod:`bc2rl.envs.robot` owns the PyBullet models,
:mod:`bc2rl.envs.tasks` the goals and rewards, :mod:`bc2rl.envs.actions` the action encoding and
:mod:`bc2rl.envs.observations` the observation scaling. This module steps the world.

Every step applies one joint increment to the position targets, then advances the physics by a
fixed number of substeps (simulated time, never wall time) so the arm settles before the
observation is read, as the thesis's arm stopped before each observation.
"""

from __future__ import annotations

import inspect
import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from bc2rl.envs.actuator import actuator_params, draw_params
from bc2rl.envs.actions import DEFAULT_DELTA, action_space, from_increments, gripper_command, to_increments
from bc2rl.envs.kinematics import ARM_JOINTS, arm_geometry, planar_ik
from bc2rl.envs.markers import SimCamera
from bc2rl.envs.observations import ObservationLayout
from bc2rl.envs.options import RENDER_MODES, TURN_DIRECTIONS, check_env_options
from bc2rl.envs.robot import GRASP_PHYSICS, GRIPPER_CLOSED, GRIPPER_OPEN, sized_valve, valve_shape
from bc2rl.envs.tasks import (GRIP_RADIUS, GRIP_STEPS, HANDLE_ANGLES, PUSH_MIN_IMPROVEMENT, REACH_MIN_IMPROVEMENT,
                              VALVE_CENTRE, GripMonitor, PushTask, ReachTask, ReachTurnTask, TurnTask,
                              grip_point, in_work_area)
from bc2rl.envs.world import PyBulletWorld, World

#: Physics time step (s) and substeps per env step: the control rate is 1 / (TIME_STEP * SUBSTEPS).
TIME_STEP = 1.0 / 240.0
SUBSTEPS = 8

#: Initial joint angles (joint1..joint4, rad) of each task: the tool point a few centimetres from
#: the valve (reach: about (0.22, 0.17), 4.8 cm from the axle; push: about (0.248, 0.200), 1.3 cm behind the upright handle).
INITIAL_JOINTS: dict[str, tuple[float, ...]] = {
    "reach": (0.0, -0.50, 0.62, 0.0),
    "push": (0.0, -0.2955, 0.3213, 0.0),
    "reach-turn": (0.0, -0.50, 0.62, 0.0),  # the pinch point about 6 cm from the upright grip point
    "turn": (0.0, 0.0, 0.0, 0.0),  # joint1 and joint4 only: reset() solves joint2 and joint3 for the grip
}
#: Default goal turn (degrees) of the tasks that turn the valve.
GOAL_ANGLE_DEG = {"push": 60.0, "turn": 90.0, "reach-turn": 90.0}
#: Env steps of physics in reset() that let the closed fingers settle on the handle (turn-valve).
GRIP_SETTLE_STEPS = 3

Range = tuple[float, float] | None


def _uniform(rng: np.random.Generator, rng_range: Range, default: float) -> float:
    return default if rng_range is None else float(rng.uniform(*rng_range))


class ValveEnv(gym.Env):
    """OpenManipulator-X and the T valve, with a reach, push, turn or reach-turn task.

    All options default to the thesis's setting; docs/guide/tasks.md says what each one does. ``world``
    is where the arm and the valve are: by default a :class:`~bc2rl.envs.world.PyBulletWorld` the
    env builds; :func:`bc2rl.hardware.make_real_env` passes the real arm's.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": int(round(1 / (TIME_STEP * SUBSTEPS)))}

    def __init__(
        self,
        task: str = "reach",
        active_joints: tuple[int, ...] = (2, 3),
        continuous: bool = False,
        delta: float = DEFAULT_DELTA,
        substeps: int = SUBSTEPS,
        initial_joints: tuple[float, ...] | None = None,
        joint_noise: float = 0.0,
        valve_x_range: Range = None,
        valve_z_range: Range = None,
        handle_angle_range: Range = None,
        obs_noise: float = 0.0,
        valve_friction: float = 0.002,
        valve_damping: float = 0.001,
        valve_friction_range: Range = None,
        valve_damping_range: Range = None,
        valve_locked: bool | None = None,
        goal_tolerance: float = 0.01,
        goal_angle_deg: float | None = None,
        turn_direction: str = "toward",
        reward_mode: str = "shaped",
        grip_offset_range: Range = None,
        grip_steps: int = GRIP_STEPS,
        handle_length: float | None = None,
        handle_radius: float | None = None,
        axle_radius: float | None = None,
        valve_scale: float = 1.0,
        push_min_improvement: float = PUSH_MIN_IMPROVEMENT,
        reach_min_improvement: float = REACH_MIN_IMPROVEMENT,
        observe_valve: bool = False,
        observe_targets: bool = False,
        render_mode: str | None = None,
        render_width: int = 320,
        render_height: int = 240,
        actuator: str | dict | None = None,
        actuator_ranges: dict | None = None,
        settle: str = "moving",
        target_lag_deadband: float = 0.0,
        valve_camera: bool | dict | None = None,
        world: World | None = None,
    ) -> None:
        if task not in GOAL_ANGLE_DEG and task != "reach":
            raise ValueError(f"task must be 'reach', 'push', 'turn' or 'reach-turn', not {task!r}")
        options = dict(locals())
        check_env_options(task, {k: options[k] for k in inspect.signature(ValveEnv.__init__).parameters
                                 if k not in ("self", "task")})
        active_joints = tuple(int(j) for j in active_joints)
        self.valve_shape = sized_valve(handle_length, handle_radius, axle_radius, valve_scale)
        #: The grip point's distance from the axle: the thesis's, moved with the handle's length.
        self.grip_radius_nominal = GRIP_RADIUS * self.valve_shape.stem_length / valve_shape().stem_length
        self.grip_radius = self.grip_radius_nominal
        self.kind = task
        self.active_joints = active_joints
        self.active_idx = [ARM_JOINTS.index(f"joint{j}") for j in active_joints]
        self.continuous = continuous
        self.delta = float(delta)
        self.substeps = int(substeps)
        self.reward_mode = reward_mode
        self.grasps = task in ("turn", "reach-turn")  # the fingers hold the handle (grasp physics, grip state)
        self.gripper_actions = task == "reach-turn"  # the agent opens and closes the gripper
        self.grip_offset_range = grip_offset_range
        self.initial_joints = np.array(initial_joints or INITIAL_JOINTS[task], dtype=float)
        self.joint_noise = joint_noise
        self.valve_x_range, self.valve_z_range = valve_x_range, valve_z_range
        self.handle_angle_range = handle_angle_range
        self.obs_noise = obs_noise
        self.valve_friction, self.valve_damping = valve_friction, valve_damping
        self.valve_friction_range, self.valve_damping_range = valve_friction_range, valve_damping_range
        self.valve_locked = (task == "reach") if valve_locked is None else valve_locked
        self.render_mode = render_mode
        self.render_width, self.render_height = render_width, render_height
        self.actuator = actuator_params(actuator)
        self.actuator_ranges = actuator_ranges

        goal = math.radians(GOAL_ANGLE_DEG.get(task, 0.0) if goal_angle_deg is None else goal_angle_deg)
        direction = TURN_DIRECTIONS[turn_direction]
        if task == "reach":
            self.task: ReachTask | PushTask | TurnTask | ReachTurnTask = ReachTask(
                goal_tolerance=goal_tolerance, planar=1 not in active_joints, min_improvement=reach_min_improvement)
        elif task == "push":
            self.task = PushTask(goal_angle=goal, min_improvement=push_min_improvement)
        elif task == "turn":
            self.task = TurnTask(goal_angle=goal, direction=direction, min_improvement=push_min_improvement)
        else:
            self.task = ReachTurnTask(goal_angle=goal, direction=direction, min_improvement=push_min_improvement)
        self.grip = GripMonitor(GRASP_PHYSICS.contact_force, grip_steps)
        n = len(active_joints)
        self.obs_layout = ObservationLayout(task, active_joints, bool(observe_valve), bool(observe_targets),
                                            gripper=self.gripper_actions, lag_deadband=float(target_lag_deadband))
        self.action_space = action_space(n, continuous, self.gripper_actions)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(self.obs_layout.dim,), dtype=np.float32)

        camera = SimCamera.of(valve_camera)
        if world is None:
            world = PyBulletWorld(self.valve_shape, self.grasps, self.valve_locked, TIME_STEP, self.substeps,
                                  gui=render_mode == "human", actuator=self.actuator, settle=settle, camera=camera)
        elif render_mode == "human":
            raise ValueError(f"render_mode 'human' opens the PyBullet window, which the {world.name} world has not")
        elif camera is not None:
            raise ValueError(f"valve_camera simulates a camera: the {world.name} world's valve sensor is its setup's")
        self.world = world
        self.valve_centre = VALVE_CENTRE.copy()
        self.handle_angle = 0.0
        self._last_info: dict[str, Any] = {}

    # ------------------------------------------------------------------ configuration
    def _sample_configuration(self) -> dict[str, float]:
        rng = self.np_random
        dx = _uniform(rng, self.valve_x_range, 0.0)
        dz = _uniform(rng, self.valve_z_range, 0.0)
        if self.handle_angle_range is not None:
            angle = float(rng.uniform(*self.handle_angle_range))
        elif self.kind == "reach":
            angle = HANDLE_ANGLES[int(rng.integers(len(HANDLE_ANGLES)))]
        else:
            angle = 0.0  # the valve starts upright
        noise = rng.uniform(-self.joint_noise, self.joint_noise, size=len(self.active_idx)) if self.joint_noise else 0.0
        extra = {"grip_offset": _uniform(rng, self.grip_offset_range, 0.0)} if self.kind == "turn" else {}
        if self.actuator_ranges:  # drawn last, so the other draws stay those of an env without it
            extra["actuator"] = draw_params(self.actuator, self.actuator_ranges, rng).as_dict()
        return {
            "valve_x": float(VALVE_CENTRE[0] + dx),
            "valve_z": float(VALVE_CENTRE[1] + dz),
            "handle_angle": angle,
            "valve_friction": _uniform(rng, self.valve_friction_range, self.valve_friction),
            "valve_damping": _uniform(rng, self.valve_damping_range, self.valve_damping),
            "joint_noise": np.broadcast_to(noise, (len(self.active_idx),)).astype(float).tolist(),
            **extra,
        }

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode. ``options={"configuration": {...}}`` replays a recorded start exactly."""
        super().reset(seed=seed)
        config = self.world.configuration(dict((options or {}).get("configuration") or self._sample_configuration()))
        self.configuration = config
        self.valve_centre = np.array([config["valve_x"], config["valve_z"]])
        self.handle_angle = float(config["handle_angle"])
        self.grip_radius = self.grip_radius_nominal + float(config.get("grip_offset", 0.0))
        q0 = self.initial_joints.copy()
        q0[self.active_idx] += np.asarray(config["joint_noise"], dtype=float)
        if self.kind == "turn":
            self.world.reset(config, self._turn_start(q0), GRIPPER_CLOSED,
                             finger_start=GRIPPER_CLOSED + self.valve_shape.stem_radius, settle_steps=GRIP_SETTLE_STEPS)
        else:
            self.world.reset(config, q0, GRIPPER_OPEN if self.kind == "reach-turn" else GRIPPER_CLOSED)
        self.grip.reset(held=self.kind == "turn")
        grip = self.grip.update(self.world.finger_forces()) if self.grasps else {}
        angle = self.world.valve_angle()
        tool, pinch_to_grip = self._tool_and_pinch_to_grip(angle)
        if self.kind == "reach":
            self.task.reset(grip_point(self.valve_centre, self.handle_angle, self.grip_radius), tool)
        elif self.kind == "reach-turn":
            self.task.reset(angle, float(np.linalg.norm(pinch_to_grip)))
        else:
            self.task.reset(angle)
        obs, info = self._observe(tool, angle, pinch_to_grip)
        info.update(**grip, is_success=False, configuration=config, world=self.world.name)
        self._last_info = info
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _turn_start(self, q0: np.ndarray) -> np.ndarray:
        """Joint angles that put the pinch point on the handle's grip point (joint4 at ``q0``'s)."""
        target = grip_point(self.valve_centre, self.handle_angle, self.grip_radius)
        sol = planar_ik(target, q0[3], (0.0, 0.0), hand=arm_geometry().pinch)
        if sol is None:
            raise ValueError(f"the grip point {target.round(3).tolist()} is out of the arm's reach: "
                             "narrow valve_x_range / valve_z_range")
        q = q0.copy()
        q[1], q[2] = sol
        return q

    @property
    def turn_task(self) -> PushTask | None:
        """The part of the task that turns the valve (its goal angle and direction); None on reach-valve."""
        if self.kind == "reach":
            return None
        return self.task.turn if self.kind == "reach-turn" else self.task

    def _pinch_to_grip(self, angle: float, pinch: np.ndarray) -> np.ndarray:
        """(X, Z) from the pinch point (world, m) to the handle's grip point at ``angle``, m."""
        return grip_point(self.valve_centre, angle, self.grip_radius) - pinch[[0, 2]]

    def _tool_and_pinch_to_grip(self, angle: float) -> tuple[np.ndarray, np.ndarray | None]:
        """The tool point, and on reach-turn-valve the pinch point's vector to the grip point."""
        if self.kind != "reach-turn":
            return self.world.tool_position(), None
        tool, pinch = self.world.tool_and_pinch_positions()
        return tool, self._pinch_to_grip(angle, pinch)

    def command_of(self, action) -> np.ndarray:
        """The command (joint increments, then the gripper command) that ``action`` gives."""
        return to_increments(action, len(self.active_idx), self.continuous, self.delta, self.gripper_actions)

    def action_for(self, command: np.ndarray):
        """The action of this env's space that gives ``command`` (ValueError if none does)."""
        return from_increments(command, self.continuous, self.delta, self.gripper_actions)

    def step(self, action):
        n = len(self.active_idx)
        cmd = self.command_of(action)
        targets = self.world.targets.copy()
        targets[self.active_idx] += cmd[:n]
        self.world.command(targets)
        if self.gripper_actions and gripper_command(float(cmd[n])):
            self.world.set_gripper(GRIPPER_OPEN if cmd[n] > 0 else GRIPPER_CLOSED)
        settled = self.world.settle()
        angle = self.world.valve_angle()
        tool, pinch_to_grip = self._tool_and_pinch_to_grip(angle)
        out = bool(settled.get("refused")) or not in_work_area(tool) or self.world.forbidden_contact()
        grip = self.grip.update(self.world.finger_forces()) if self.grasps else {}
        failed = out
        if self.kind == "reach":
            reward, success, extra = self.task.step(tool, out)
        elif self.kind == "push":
            reward, success, extra = self.task.step(angle, out)
        elif self.kind == "turn":
            reward, success, failed, extra = self.task.turn_step(angle, grip["grip_lost"], out)
        else:
            reward, success, failed, extra = self.task.step(float(np.linalg.norm(pinch_to_grip)), angle, grip, out)
        if self.reward_mode == "sparse":
            reward = 1.0 if success else 0.0
        obs, info = self._observe(tool, angle, pinch_to_grip)
        info.update(**grip, **extra, **settled, is_success=success, out_of_work_area=out, world=self.world.name)
        self._last_info = info
        return obs, float(reward), bool(success or failed), False, info

    # The simulated world's parts, for code that works on PyBullet itself (tests, benchmarks).
    @property
    def client(self):
        return self._sim("client")

    @property
    def robot(self):
        return self._sim("robot")

    @property
    def valve(self):
        return self._sim("valve")

    def _sim(self, part: str):
        try:
            return getattr(self.world, part)
        except AttributeError:
            raise AttributeError(f"the {self.world.name} world has no PyBullet {part}") from None

    def _task_state(self, tool: np.ndarray, angle: float, pinch_to_grip: np.ndarray | None) -> np.ndarray:
        if self.kind == "reach":
            return self.task.env_state(tool)
        if self.kind == "reach-turn":
            return self.task.env_state(pinch_to_grip, angle)
        return self.task.env_state(angle)

    def _observe(self, tool: np.ndarray, angle: float,
                 pinch_to_grip: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        if self.gripper_actions:
            joints, opening = self.world.joint_and_gripper_positions()
            q = joints[self.active_idx]
            state = np.r_[q, opening]
        else:
            q = state = self.world.joint_positions()[self.active_idx]
        env_state = self.obs_layout.env_state(self._task_state(tool, angle, pinch_to_grip), angle, self.valve_centre - VALVE_CENTRE,
                                              self.world.targets[self.active_idx] - q)
        obs = self.obs_layout.scale(state, env_state)
        if self.obs_noise:
            obs = np.clip(obs + self.np_random.normal(0.0, self.obs_noise, obs.shape), -1, 1).astype(np.float32)
        info = {
            "joint_positions": q.astype(np.float32),
            "robot_state": state.astype(np.float32),  # the datasets' observation.state
            "environment_state": env_state.astype(np.float32),
            "tool_position": tool,
            "valve_angle": angle,
        }
        return obs, info

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if self.render_mode == "human":
            return None  # the GUI window draws itself
        return self.camera_image(self.render_width, self.render_height)

    def camera_image(self, width: int, height: int) -> np.ndarray:
        """An RGB image (height, width, 3) of the arm's plane from the side (TinyRenderer)."""
        return self.world.camera_image(width, height)

    def close(self) -> None:
        if getattr(self, "world", None) is not None:
            self.world.close()


class ReachValveEnv(ValveEnv):
    """Reach-valve: bring the gripper to the valve handle (thesis configuration by default)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(task="reach", **kwargs)


class PushValveEnv(ValveEnv):
    """Push-valve: push the freely turning T valve 60 degrees with the closed gripper."""

    def __init__(self, **kwargs) -> None:
        super().__init__(task="push", **kwargs)


class TurnValveEnv(ValveEnv):
    """Turn-valve: start gripping the handle and turn the valve a quarter turn, keeping the grip."""

    def __init__(self, **kwargs) -> None:
        super().__init__(task="turn", **kwargs)


class ReachTurnValveEnv(ValveEnv):
    """Reach-turn-valve: reach the handle, close the gripper on it and turn the valve a quarter turn."""

    def __init__(self, **kwargs) -> None:
        super().__init__(task="reach-turn", **kwargs)
