"""LeRobot ``EnvConfig`` choices for bc2rl's tasks: ``--env.type=bc2rl_reach_valve`` and so on.

Each task of :data:`bc2rl.envs.TASKS` gets one registered config, named ``bc2rl_`` + the task name
with underscores (:func:`env_type`). Its options:

- ``variant`` (``thesis`` | ``random``) and ``reward`` (``shaped`` | ``sparse``): the env options, as
  in ``cli.py``'s ``--variant`` and ``--reward``; ``continuous``: the continuous action space
  (default: the discrete one the datasets are recorded with);
- ``obs_type`` (``state`` | ``pixels_state``), ``observation_height`` / ``observation_width``: what
  the policy observes (``pixels_state`` adds the front camera, as ``record --camera`` records it);
- ``episode_length``: the step limit (default: the task's).

The features, fps and step limit come from the task env itself, so they always match the
datasets ``record`` writes for the same options.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE

from bc2rl.datasets.lerobot_io import IMAGE_FEATURE
from bc2rl.envs import TASKS, get_task, make_env
from bc2rl.envs.actions import command_size
from bc2rl.envs.tasks import REWARD_MODES, VARIANTS
from bc2rl.lerobot_env.adapter import CAMERA, OBS_TYPES, gym_id


def env_type(task: str) -> str:
    """The ``--env.type`` of a bc2rl task: ``bc2rl_reach_valve`` for ``reach-valve``."""
    return "bc2rl_" + get_task(task).name.replace("-", "_")


@dataclass
class Bc2rlEnvConfig(EnvConfig):
    """A bc2rl task for LeRobot (registered once per task; see the module docstring)."""

    task: str | None = None
    variant: str = "thesis"
    reward: str = "shaped"
    continuous: bool = False
    obs_type: str = "state"
    observation_height: int = 128
    observation_width: int = 128
    episode_length: int | None = None
    render_mode: str = "rgb_array"
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        spec = get_task(self.task)
        if env_type(spec.name) != self.type:
            raise ValueError(f"--env.type={self.type} is for task {self._own_task()}, not {self.task}: "
                             f"use --env.type={env_type(spec.name)}")
        for name, value, choices in (("variant", self.variant, VARIANTS), ("reward", self.reward, REWARD_MODES),
                                     ("obs_type", self.obs_type, OBS_TYPES)):
            if value not in choices:
                raise ValueError(f"--env.{name}={value} is not one of {', '.join(choices)}")
        if self.episode_length is None:
            self.episode_length = spec.max_episode_steps
        env = make_env(spec.name, **self.env_kwargs)
        try:
            u = env.unwrapped
            self.fps = int(env.metadata["render_fps"])
            n_state, n_env = len(u.obs_layout.state_names), u.obs_layout.env_state_dim
            n_action = command_size(len(u.active_idx), u.gripper_actions)
        finally:
            env.close()
        self.features = {ACTION: PolicyFeature(FeatureType.ACTION, (n_action,)),
                         "agent_pos": PolicyFeature(FeatureType.STATE, (n_state,)),
                         "environment_state": PolicyFeature(FeatureType.ENV, (n_env,))}
        self.features_map = {ACTION: ACTION, "agent_pos": OBS_STATE, "environment_state": OBS_ENV_STATE}
        if self.obs_type == "pixels_state":
            key = f"pixels/{CAMERA}"
            self.features[key] = PolicyFeature(FeatureType.VISUAL,
                                               (self.observation_height, self.observation_width, 3))
            self.features_map[key] = IMAGE_FEATURE

    def _own_task(self) -> str:
        return next(t for t in TASKS if env_type(t) == self.type)

    @property
    def env_kwargs(self) -> dict:
        """The task env's options (``bc2rl.envs.make_env`` kwargs) these settings give."""
        kwargs = {**get_task(self.task).env_kwargs(self.variant), "reward_mode": self.reward}
        if self.continuous:
            kwargs["continuous"] = True
        return kwargs

    @property
    def package_name(self) -> str:
        return "bc2rl.lerobot_env"

    @property
    def gym_id(self) -> str:
        return gym_id(self.task)

    @property
    def gym_kwargs(self) -> dict:
        return {"obs_type": self.obs_type, "camera": (self.observation_height, self.observation_width),
                "render_mode": self.render_mode, "episode_length": self.episode_length, **self.env_kwargs}


def _register(task: str) -> type[Bc2rlEnvConfig]:
    name = "".join(part.title() for part in task.split("-")) + "Env"
    cls = dataclass(type(name, (Bc2rlEnvConfig,), {"__annotations__": {"task": "str | None"}, "task": task,
                                                    "__module__": __name__, "__qualname__": name}))
    globals()[name] = cls
    return EnvConfig.register_subclass(env_type(task))(cls)


#: The registered config class of each task.
CONFIGS: dict[str, type[Bc2rlEnvConfig]] = {task: _register(task) for task in TASKS}
