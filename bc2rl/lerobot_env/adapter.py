"""bc2rl's task envs as LeRobot's env scripts (``lerobot-eval``, ``lerobot-train``'s evaluation) use them.

LeRobot's rollout sends action vectors and reads dict observations. :class:`LeRobotEnv` gives it
the datasets' own quantities: ``agent_pos`` is the ``observation.state`` column (joint angles in
rad, then the gripper's opening), ``environment_state`` the ``observation.environment_state``
column (physical units), and with ``obs_type="pixels_state"`` ``pixels/front`` the
``observation.images.front`` camera. An action is the ``action`` column's command — joint
increments in rad, then the gripper command — mapped onto the task env's action space through the
action encoding: on a discrete env the nearest discrete action
(:func:`bc2rl.envs.actions.nearest_index`), on a continuous one the clipped scaled command.

Importing this module registers ``bc2rl_lerobot/<task>`` for every task (:func:`gym_id`).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from bc2rl.envs import TASKS, get_task, make_env
from bc2rl.envs.actions import command_size, from_increments, nearest_index

#: What a LeRobot env observes: the state columns only, or the front camera as well.
OBS_TYPES: tuple[str, ...] = ("state", "pixels_state")
#: The camera's key under ``pixels`` (LeRobot maps ``pixels/front`` to ``observation.images.front``).
CAMERA = "front"


def gym_id(task: str) -> str:
    """The gymnasium id of ``task``'s LeRobot-facing env."""
    return f"bc2rl_lerobot/{get_task(task).name}"


def observation_space(n_state: int, n_env_state: int, camera: tuple[int, int] | None = None) -> spaces.Dict:
    """LeRobot's dict observation space: ``agent_pos``, ``environment_state`` (physical units, so
    unbounded) and, with a camera (height, width), ``pixels/front``."""
    obs = {"agent_pos": spaces.Box(-np.inf, np.inf, (n_state,), np.float32),
           "environment_state": spaces.Box(-np.inf, np.inf, (n_env_state,), np.float32)}
    if camera is not None:
        obs["pixels"] = spaces.Dict({CAMERA: spaces.Box(0, 255, (*camera, 3), np.uint8)})
    return spaces.Dict(obs)


def command_space(n: int) -> spaces.Box:
    """LeRobot's action space: a command of ``n`` values. Any finite command is accepted: it is
    mapped onto the nearest action of the task env."""
    return spaces.Box(-np.inf, np.inf, (n,), np.float32)


class LeRobotEnv(gym.Wrapper):
    """A bc2rl task env with LeRobot's dict observations and command-vector actions."""

    def __init__(self, env: gym.Env, camera: tuple[int, int] | None = None) -> None:
        super().__init__(env)
        u = env.unwrapped
        self._u, self.camera = u, camera
        self.observation_space = observation_space(len(u.obs_layout.state_names), u.obs_layout.env_state_dim, camera)
        self._command_size = command_size(len(u.active_idx), u.gripper_actions)
        self.action_space = command_space(self._command_size)
        task = next((t for t in TASKS.values() if env.spec is not None and t.env_id == env.spec.id), None)
        if task is None:
            raise ValueError("LeRobotEnv wraps a bc2rl task env made with bc2rl.envs.make_env")
        #: The LeRobot task string (the datasets' ``task``), which LeRobot's rollout passes to the policy.
        self.task = self.task_description = task.description

    def _observation(self, info: dict) -> dict:
        obs = {"agent_pos": np.asarray(info["robot_state"], np.float32),
               "environment_state": np.asarray(info["environment_state"], np.float32)}
        if self.camera is not None:
            obs["pixels"] = {CAMERA: self._u.camera_image(self.camera[1], self.camera[0])}
        return obs

    def env_action(self, command) -> object:
        """The task env's action for a LeRobot action vector (a command)."""
        cmd = np.asarray(command, dtype=np.float32).reshape(-1)
        if cmd.size != self._command_size:
            raise ValueError(f"a LeRobot action has {cmd.size} values but this env's command has "
                             f"{self._command_size} (joint increments in rad" + (", then the gripper command)"
                                                                              if self._u.gripper_actions else ")"))
        if not np.isfinite(cmd).all():
            raise ValueError(f"a LeRobot action is not finite: {cmd.tolist()}")
        if self._u.continuous:
            return from_increments(cmd, True, self._u.delta, self._u.gripper_actions)
        return nearest_index(cmd, self._u.delta, self._u.gripper_actions)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        _, info = self.env.reset(seed=seed, options=options)
        return self._observation(info), info

    def step(self, action):
        _, reward, terminated, truncated, info = self.env.step(self.env_action(action))
        return self._observation(info), reward, terminated, truncated, info


def make_lerobot_env(task: str, obs_type: str = "state", camera: tuple[int, int] | None = None,
                     episode_length: int | None = None, **env_kwargs) -> LeRobotEnv:
    """``task``'s env (with ``env_kwargs``, e.g. ``render_mode``) for LeRobot, stopped after
    ``episode_length`` steps (default: the task's limit); ``camera`` is the (height, width) of
    ``pixels/front`` when ``obs_type`` is ``pixels_state``."""
    if obs_type not in OBS_TYPES:
        raise ValueError(f"unknown obs_type {obs_type!r}: choose one of {', '.join(OBS_TYPES)}")
    if obs_type == "pixels_state" and camera is None:
        raise ValueError("obs_type 'pixels_state' needs camera=(height, width)")
    if episode_length is not None:
        env_kwargs["max_episode_steps"] = episode_length
    return LeRobotEnv(make_env(task, **env_kwargs), tuple(camera) if obs_type == "pixels_state" else None)


for _spec in TASKS.values():
    if gym_id(_spec.name) not in gym.registry:
        # Registered without gymnasium's outer wrappers (the task env inside has its own TimeLimit), so
        # LeRobot's ``hasattr(env, "task")`` finds the wrapper's attributes.
        gym.register(id=gym_id(_spec.name), entry_point=make_lerobot_env, kwargs={"task": _spec.name},
                     order_enforce=False, disable_env_checker=True)
