"""Robot and valve models, the gymnasium environments, action/observation definitions, experts.

Importing this package registers ``bc2rl/ReachValve-v0``, ``bc2rl/PushValve-v0``,
``bc2rl/TurnValve-v0`` and ``bc2rl/ReachTurnValve-v0``.
"""

import gymnasium as gym

from bc2rl.envs.tasks import TASKS, TaskSpec, get_task

_ENTRY_POINTS = {"reach": "bc2rl.envs.valve_env:ReachValveEnv", "push": "bc2rl.envs.valve_env:PushValveEnv",
                 "turn": "bc2rl.envs.valve_env:TurnValveEnv", "reach-turn": "bc2rl.envs.valve_env:ReachTurnValveEnv"}

for _spec in TASKS.values():
    if _spec.env_id not in gym.registry:
        gym.register(id=_spec.env_id, entry_point=_ENTRY_POINTS[_spec.kind], max_episode_steps=_spec.max_episode_steps)


def make_env(task: str, **kwargs) -> gym.Env:
    """``gymnasium.make`` for a bc2rl task name (e.g. "reach-valve", "turn-valve") with env kwargs."""
    return gym.make(get_task(task).env_id, **kwargs)


__all__ = ["TASKS", "TaskSpec", "get_task", "make_env"]
