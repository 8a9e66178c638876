"""The gymnasium environments: the arm, the valve and a task in one PyBullet world.

Kept thin in the spirit of panda-gym: :mod:`bc2rl.envs.robot` owns the PyBullet models,
:mod:`bc2rl.envs.tasks` the goals and rewards, :mod:`bc2rl.envs.actions` the action encoding and
:mod:`bc2rl.envs.observations` the observation scaling. This module steps the world.

Every step applies one joint increment to the position targets, then advances the physics by a
fixed number of substeps (simulated time, never wall time) so the arm settles before the
observation is read, as the thesis's arm stopped before each observation.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from bc2rl.envs.bullet import connect, p, pybullet_data
from bc2rl.envs.actions import DEFAULT_DELTA, action_space, to_increments
from bc2rl.envs.kinematics import ARM_JOINTS
from bc2rl.envs.observations import ObservationLayout
from bc2rl.envs.robot import OpenManipulatorX, Valve
from bc2rl.envs.tasks import (HANDLE_ANGLES, PUSH_MIN_IMPROVEMENT, REACH_MIN_IMPROVEMENT, VALVE_CENTRE, PushTask, ReachTask, grip_point,
                              in_work_area)

#: Physics time step (s) and substeps per env step: the control rate is 1 / (TIME_STEP * SUBSTEPS).
TIME_STEP = 1.0 / 240.0
SUBSTEPS = 8

#: Initial joint angles (joint1..joint4, rad) of each task: the tool point a few centimetres from
#: the valve (reach: about (0.22, 0.17), 4.8 cm from the axle; push: about (0.248, 0.200), 1.3 cm behind the upright handle).
INITIAL_JOINTS: dict[str, tuple[float, ...]] = {
    "reach": (0.0, -0.50, 0.62, 0.0),
    "push": (0.0, -0.2955, 0.3213, 0.0),
}

ACTIVE_JOINT_SETS: tuple[tuple[int, ...], ...] = ((2, 3), (2, 3, 4), (1, 2, 3, 4))

Range = tuple[float, float] | None


def _uniform(rng: np.random.Generator, rng_range: Range, default: float) -> float:
    return default if rng_range is None else float(rng.uniform(*rng_range))


class ValveEnv(gym.Env):
    """OpenManipulator-X and the T valve in PyBullet, with a reach or push task.

    All options default to the thesis's setting; see the README for what each one does.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": int(round(1 / (TIME_STEP * SUBSTEPS)))}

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
        goal_angle_deg: float = 60.0,
        push_min_improvement: float = PUSH_MIN_IMPROVEMENT,
        reach_min_improvement: float = REACH_MIN_IMPROVEMENT,
        observe_valve: bool = False,
        observe_targets: bool = False,
        render_mode: str | None = None,
        render_width: int = 320,
        render_height: int = 240,
    ) -> None:
        active_joints = tuple(int(j) for j in active_joints)
        if active_joints not in ACTIVE_JOINT_SETS:
            raise ValueError(f"active_joints {active_joints} is not one of {ACTIVE_JOINT_SETS}")
        if task not in INITIAL_JOINTS:
            raise ValueError(f"task must be 'reach' or 'push', not {task!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.kind = task
        self.active_joints = active_joints
        self.active_idx = [ARM_JOINTS.index(f"joint{j}") for j in active_joints]
        self.continuous = continuous
        self.delta = float(delta)
        self.substeps = int(substeps)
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

        if task == "reach":
            self.task: ReachTask | PushTask = ReachTask(goal_tolerance=goal_tolerance, planar=1 not in active_joints,
                                                        min_improvement=reach_min_improvement)
        else:
            self.task = PushTask(goal_angle=math.radians(goal_angle_deg), min_improvement=push_min_improvement)
        n = len(active_joints)
        self.obs_layout = ObservationLayout(task, active_joints, bool(observe_valve), bool(observe_targets))
        self.action_space = action_space(n, continuous)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(self.obs_layout.dim,), dtype=np.float32)

        self.client = connect(gui=render_mode == "human")
        if render_mode == "human":
            self.client.configureDebugVisualizer(p.COV_ENABLE_GUI, 0)
            self.client.resetDebugVisualizerCamera(0.55, 0.0, -15.0, [0.16, 0.0, 0.16])
        self.client.setTimeStep(TIME_STEP)
        self.client.setGravity(0, 0, -9.81)
        self.client.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.plane = self.client.loadURDF("plane.urdf", useFixedBase=True)
        self.robot = OpenManipulatorX(self.client)
        self.valve = Valve(self.client, tuple(VALVE_CENTRE))
        self._initial_state = self.client.saveState()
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
            angle = 0.0  # push-valve starts upright
        noise = rng.uniform(-self.joint_noise, self.joint_noise, size=len(self.active_idx)) if self.joint_noise else 0.0
        return {
            "valve_x": float(VALVE_CENTRE[0] + dx),
            "valve_z": float(VALVE_CENTRE[1] + dz),
            "handle_angle": angle,
            "valve_friction": _uniform(rng, self.valve_friction_range, self.valve_friction),
            "valve_damping": _uniform(rng, self.valve_damping_range, self.valve_damping),
            "joint_noise": np.broadcast_to(noise, (len(self.active_idx),)).astype(float).tolist(),
        }

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode. ``options={"configuration": {...}}`` replays a recorded start exactly."""
        super().reset(seed=seed)
        config = dict((options or {}).get("configuration") or self._sample_configuration())
        self.configuration = config
        self.client.restoreState(self._initial_state)
        q0 = self.initial_joints.copy()
        q0[self.active_idx] += np.asarray(config["joint_noise"], dtype=float)
        self.robot.reset(q0)
        self.valve_centre = np.array([config["valve_x"], config["valve_z"]])
        self.handle_angle = float(config["handle_angle"])
        self.valve.reset(tuple(self.valve_centre), self.handle_angle, config["valve_friction"],
                         config["valve_damping"], self.valve_locked)
        tool = self.robot.tool_position()
        if self.kind == "reach":
            self.task.reset(grip_point(self.valve_centre, self.handle_angle), tool)
        else:
            self.task.reset(self.handle_angle)
        obs, info = self._observe(tool, self.valve.angle())
        info.update(is_success=False, configuration=config)
        self._last_info = info
        if self.render_mode == "human":
            self.render()
        return obs, info

    def step(self, action):
        targets = self.robot.targets.copy()
        targets[self.active_idx] += to_increments(action, len(self.active_idx), self.continuous, self.delta)
        self.robot.command(targets)
        for _ in range(self.substeps):
            self.client.stepSimulation()
        tool, angle = self.robot.tool_position(), self.valve.angle()
        out = not in_work_area(tool) or self._forbidden_contact()
        if self.kind == "reach":
            reward, success, extra = self.task.step(tool, out)
        else:
            reward, success, extra = self.task.step(angle, out)
        obs, info = self._observe(tool, angle)
        info.update(extra, is_success=success, out_of_work_area=out)
        self._last_info = info
        return obs, float(reward), bool(success or out), False, info

    def _forbidden_contact(self) -> bool:
        """Whether a link other than the gripper touches the valve."""
        contacts = self.client.getContactPoints(bodyA=self.robot.body, bodyB=self.valve.body)
        return any(c[3] not in self.robot.tool_link_ids for c in contacts)

    def _observe(self, tool: np.ndarray, angle: float) -> tuple[np.ndarray, dict[str, Any]]:
        q = self.robot.joint_positions()[self.active_idx]
        task_state = self.task.env_state(tool) if self.kind == "reach" else self.task.env_state(angle)
        env_state = self.obs_layout.env_state(task_state, angle, self.valve_centre - VALVE_CENTRE,
                                              self.robot.targets[self.active_idx] - q)
        obs = self.obs_layout.scale(q, env_state)
        if self.obs_noise:
            obs = np.clip(obs + self.np_random.normal(0.0, self.obs_noise, obs.shape), -1, 1).astype(np.float32)
        info = {
            "joint_positions": q.astype(np.float32),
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
        view = self.client.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=[0.16, 0.0, 0.15], distance=0.55, yaw=0.0, pitch=-15.0, roll=0.0, upAxisIndex=2
        )
        proj = self.client.computeProjectionMatrixFOV(fov=50.0, aspect=width / height, nearVal=0.05, farVal=3.0)
        _, _, rgba, _, _ = self.client.getCameraImage(
            width, height, view, proj, renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]

    def close(self) -> None:
        if getattr(self, "client", None) is not None:
            try:
                self.client.disconnect()
            except p.error:  # already disconnected
                pass
            self.client = None


class ReachValveEnv(ValveEnv):
    """Reach-valve: bring the gripper to the valve handle (thesis configuration by default)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(task="reach", **kwargs)


class PushValveEnv(ValveEnv):
    """Push-valve: push the freely turning T valve 60 degrees with the closed gripper."""

    def __init__(self, **kwargs) -> None:
        super().__init__(task="push", **kwargs)
