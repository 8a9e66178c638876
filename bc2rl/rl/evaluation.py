"""Evaluating a policy on a fixed set of seeded episodes, deterministic and stochastic."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from bc2rl.envs import make_env
from bc2rl.envs.rollout import run_episodes, summarise

#: Evaluation episodes use seeds EVAL_SEED_BASE, EVAL_SEED_BASE + 1, ... (demonstrations use 0, 1, ...).
EVAL_SEED_BASE = 100_000


def eval_seeds(n: int) -> list[int]:
    return list(range(EVAL_SEED_BASE, EVAL_SEED_BASE + n))


def predictor(policy, deterministic: bool) -> Callable[[np.ndarray, dict], object]:
    """``policy(obs, info) -> action`` from anything with SB3's ``predict`` (a policy or a PPO model)."""

    def act(obs: np.ndarray, info: dict):
        action, _ = policy.predict(obs, deterministic=deterministic)
        return action

    return act


def evaluate(policy, task: str, env_kwargs: dict, episodes: int, modes: tuple[str, ...] = ("deterministic", "stochastic"),
             env=None) -> dict[str, dict]:
    """Success rate (95 % Wilson interval), mean return and length per mode on the fixed seeds.

    ``policy`` needs SB3's ``predict``. Torch's global generator is seeded before each mode, so
    stochastic evaluations repeat exactly.
    """
    import torch as th

    own = env is None
    env = env or make_env(task, **env_kwargs)
    try:
        out = {}
        for mode in modes:
            th.manual_seed(EVAL_SEED_BASE)
            out[mode] = summarise(run_episodes(env, predictor(policy, mode == "deterministic"), eval_seeds(episodes)))
        return out
    finally:
        if own:
            env.close()
