"""Opening any policy bc2rl trains — a PPO ``.zip`` or run folder, or a BC run — for evaluation."""

from __future__ import annotations

import json
from pathlib import Path

from bc2rl.bc.trainer import META_FILE, POLICY_FILE, BCError, load_bc
from bc2rl.policy.evaluation import ModelError


def load_model(path, task: str | None = None):
    """(policy-like with ``predict``, task, env kwargs, kind) for a PPO ``.zip``, a PPO run folder,
    or a BC run folder / ``bc_policy.pth``. The task and env options come from the run's own
    config when it has one; ``task`` must agree with them."""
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
