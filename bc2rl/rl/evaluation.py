"""Evaluating a policy on a fixed set of seeded episodes, deterministic and stochastic."""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np

from bc2rl.envs import make_env
from bc2rl.envs.rollout import run_episodes, summarise

#: Evaluation episodes use seeds EVAL_SEED_BASE, EVAL_SEED_BASE + 1, ... (demonstrations use 0, 1, ...).
EVAL_SEED_BASE = 100_000


def eval_seeds(n: int) -> list[int]:
    return list(range(EVAL_SEED_BASE, EVAL_SEED_BASE + n))


class SeedCycle(gym.Wrapper):
    """Resets without a seed take the next of ``seeds`` (from the start again after :meth:`restart`),
    so SB3's EvalCallback, whose vec env resets unseeded, plays exactly the episodes of :func:`evaluate`."""

    def __init__(self, env: gym.Env, seeds: list[int]) -> None:
        super().__init__(env)
        self.seeds, self._next = list(seeds), 0

    def restart(self) -> None:
        self._next = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None:
            seed = self.seeds[self._next % len(self.seeds)]
            self._next += 1
        return self.env.reset(seed=seed, options=options)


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


class ModelError(Exception):
    """A model path that cannot be evaluated as asked."""


def load_model(path, task: str | None = None):
    """(policy-like with ``predict``, task, env kwargs, kind) for a PPO ``.zip``, a PPO run folder,
    or a BC run folder / ``bc_policy.pth``. The task and env options come from the run's own
    config when it has one; ``task`` must agree with them."""
    import json
    from pathlib import Path

    from bc2rl.bc.trainer import META_FILE, POLICY_FILE, BCError, load_bc

    path = Path(path)
    if not path.exists():
        raise ModelError(f"no model at {path}: pass a PPO .zip, a PPO run folder or a BC run folder")
    if path.is_dir() and (path / META_FILE).exists() or path.name == POLICY_FILE:
        try:
            policy, meta = load_bc(path)
        except BCError as e:
            raise ModelError(str(e)) from None
        kind, run_task, env_kwargs = "bc", meta["task"], meta["env_kwargs"]
    else:
        if path.is_dir():
            if not (path / "ppo.zip").exists():
                raise ModelError(f"{path} holds neither ppo.zip nor {META_FILE}")
            path = path / "ppo.zip"
        if path.suffix != ".zip":
            raise ModelError(f"{path} is not a PPO .zip or a BC run")
        from stable_baselines3 import PPO

        try:
            policy = PPO.load(str(path), device="cpu")
        except Exception as e:  # SB3 raises several kinds on a bad zip
            raise ModelError(f"{path} could not be loaded with PPO.load: {type(e).__name__}: {e}") from None
        config = next((d / "config.json" for d in (path.parent, path.parent.parent) if (d / "config.json").exists()), None)
        cfg = json.loads(config.read_text()) if config else {}
        kind, run_task, env_kwargs = "ppo", cfg.get("task", task), cfg.get("env_kwargs", {})
    if run_task is None:
        raise ModelError(f"{path} does not say its task: pass --task")
    if task is not None and task != run_task:
        raise ModelError(f"{path} was trained for {run_task}, not {task}: pass --task {run_task}")
    return policy, run_task, env_kwargs, kind


def check_spaces(policy, env) -> None:
    """Refuse a model whose observation or action space does not fit ``env``."""
    from bc2rl.rl.policy import describe_space, space_mismatch

    mismatch = space_mismatch({f"{n}_space": describe_space(getattr(policy, f"{n}_space"))
                               for n in ("observation", "action")}, env)
    if mismatch:
        name, theirs, mine = mismatch
        raise ModelError(f"the model's {name} space {theirs} does not fit the env's {mine}")
