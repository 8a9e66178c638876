"""bc2rl's tasks as a LeRobot env plugin, and LeRobot policies in bc2rl's evaluation.

Pass ``--env.discover_packages_path=bc2rl.lerobot_env`` to ``lerobot-eval`` or ``lerobot-train``
and choose a task with ``--env.type=bc2rl_reach_valve`` (``bc2rl_push_valve``, ...):
:mod:`bc2rl.lerobot_env.configs` registers one ``EnvConfig`` per task, :mod:`bc2rl.lerobot_env.adapter`
the gymnasium envs they build (importing this package registers those), and
:mod:`bc2rl.lerobot_env.policy` runs a trained LeRobot policy in them. Only ``configs`` and
``policy`` import LeRobot.
"""

from bc2rl.lerobot_env.adapter import LeRobotEnv, gym_id, make_lerobot_env

__all__ = ["LeRobotEnv", "gym_id", "make_lerobot_env"]
