"""Opening any policy bc2rl trains — a PPO ``.zip`` or run folder (plain or residual), or a BC
run — for evaluation, with the env it acts in."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym

from bc2rl.bc.trainer import META_FILE, POLICY_FILE, BCError, load_bc
from bc2rl.envs import make_env
from bc2rl.policy.evaluation import ModelError
from bc2rl.rl.residual import ResidualError, ResidualObservation, ResidualSpec


@dataclass
class LoadedModel:
    """A trained policy and what it needs to act: ``policy.predict(obs)`` on the observations of
    :meth:`make_env` (or of any task env passed through :meth:`wrap`)."""

    policy: object  # an SB3 PPO model or a BC ActorCriticPolicy: anything with ``predict``
    task: str
    env_kwargs: dict
    kind: str  # "bc", "ppo" or "residual"
    residual: ResidualSpec | None = None

    def wrap(self, env: gym.Env) -> gym.Env:
        """``env`` as the policy observes it: a residual policy's gets its base's output appended."""
        return env if self.residual is None else ResidualObservation(env, self.residual)

    def make_env(self, **overrides) -> gym.Env:
        """The task env with the model's env options (updated by ``overrides``), wrapped for it."""
        return self.wrap(make_env(self.task, **{**self.env_kwargs, **overrides}))


def load_model(path, task: str | None = None) -> LoadedModel:
    """The policy in a PPO ``.zip``, a PPO run folder (a residual run's opens with ``PPO.load``
    and its base), or a BC run folder / ``bc_policy.pth``. The task and env options come from the
    run's own config when it has one; ``task`` must agree with them."""
    path = Path(path)
    if not path.exists():
        raise ModelError(f"no model at {path}: pass a PPO .zip, a PPO run folder or a BC run folder")
    if path.is_dir() and (path / META_FILE).exists() or path.name == POLICY_FILE:
        try:
            policy, meta = load_bc(path)
        except BCError as e:
            raise ModelError(str(e)) from None
        kind, run_task, env_kwargs, residual = "bc", meta["task"], meta["env_kwargs"], None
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
        run_task, env_kwargs = cfg.get("task", task), cfg.get("env_kwargs", {})
        try:
            residual = ResidualSpec(**cfg["residual"]) if cfg.get("residual") else None
        except (ResidualError, TypeError) as e:
            raise ModelError(f"{config} has a bad residual entry ({e})") from None
        kind = "ppo" if residual is None else "residual"
    if run_task is None:
        raise ModelError(f"{path} does not say its task: pass --task")
    if task is not None and task != run_task:
        raise ModelError(f"{path} was trained for {run_task}, not {task}: pass --task {run_task}")
    return LoadedModel(policy, run_task, env_kwargs, kind, residual)
