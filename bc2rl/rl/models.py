"""Opening any policy bc2rl evaluates — an SB3 ``.zip`` or run folder (PPO, plain or residual, or the
off-policy DQN and SAC of :mod:`bc2rl.rl.offpolicy`), a BC run, or a LeRobot policy ``lerobot-train``
wrote — with the env it acts in."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym

from bc2rl.bc.trainer import META_FILE, POLICY_FILE, BCError, load_bc
from bc2rl.datasets.lerobot_io import DatasetError, read_sidecar
from bc2rl.envs import get_task, make_env
from bc2rl.envs.options import check_env_options
from bc2rl.lerobot_env.adapter import LeRobotEnv
from bc2rl.lerobot_env.policy import LeRobotPolicy, LeRobotPolicyError, find_pretrained
from bc2rl.policy.evaluation import ModelError
from bc2rl.rl.residual import ResidualError, ResidualObservation, ResidualSpec


@dataclass
class LoadedModel:
    """A trained policy and what it needs to act: ``policy.predict(obs)`` on the observations of
    :meth:`make_env` (or of any task env passed through :meth:`wrap`)."""

    policy: object  # an SB3 model, a BC ActorCriticPolicy or a LeRobotPolicy: anything with ``predict``
    task: str
    env_kwargs: dict
    kind: str  # "bc", "ppo", "dqn", "sac", "residual" or "lerobot-<type>" (e.g. "lerobot-diffusion")
    residual: ResidualSpec | None = None
    file: Path | None = None  # the SB3 model file opened (a run folder names its final or selected one)

    @property
    def modes(self) -> tuple[str, ...]:
        """The evaluation modes that differ: a LeRobot policy acts one way (``select_action``)."""
        return ("stochastic",) if isinstance(self.policy, LeRobotPolicy) else ("deterministic", "stochastic")

    def wrap(self, env: gym.Env) -> gym.Env:
        """``env`` as the policy observes it: a residual policy's gets its base's output appended, a
        LeRobot policy's is LeRobot's dict observations and command actions."""
        if isinstance(self.policy, LeRobotPolicy):
            return LeRobotEnv(env, self.policy.camera)
        return env if self.residual is None else ResidualObservation(env, self.residual)

    def make_env(self, **overrides) -> gym.Env:
        """The task env with the model's env options (updated by ``overrides``), wrapped for it."""
        return self.wrap(make_env(self.task, **{**self.env_kwargs, **overrides}))


def _model_class(algo: str):
    """The SB3 class whose ``load`` opens a run's models (the algorithm its config.json records)."""
    from stable_baselines3 import PPO

    from bc2rl.rl.offpolicy import MODEL_CLASSES

    if algo != "ppo" and algo not in MODEL_CLASSES:
        raise ModelError(f"unknown algorithm {algo!r} in the run's config.json: choose ppo, {', '.join(MODEL_CLASSES)}")
    return PPO if algo == "ppo" else MODEL_CLASSES[algo]


def load_model(path, task: str | None = None) -> LoadedModel:
    """The policy in an SB3 ``.zip`` or run folder (opened with the ``load`` of the algorithm its
    config.json records, PPO by default; a residual run's with its base), a BC run folder /
    ``bc_policy.pth``, or a LeRobot ``pretrained_model`` folder
    (or the ``lerobot-train`` output holding it). The task and env options come from the run's own
    config when it has one (a LeRobot policy's: from the bc2rl dataset it was trained on); ``task``
    must agree with them."""
    path = Path(path)
    if not path.exists():
        raise ModelError(f"no model at {path}: pass a model .zip, a PPO/DQN/SAC run folder, a BC run folder or a "
                         "LeRobot pretrained_model folder")
    pretrained = find_pretrained(path) if path.is_dir() else None
    if pretrained is not None:
        return _load_lerobot(pretrained, task)
    if path.is_dir() and (path / META_FILE).exists() or path.name == POLICY_FILE:
        try:
            policy, meta = load_bc(path)
        except BCError as e:
            raise ModelError(str(e)) from None
        kind, run_task, env_kwargs, residual, opened = "bc", meta["task"], meta["env_kwargs"], None, None
        source = (path if path.is_dir() else path.parent) / META_FILE
    else:
        folder = path if path.is_dir() else path.parent
        config = next((d / "config.json" for d in (folder, folder.parent) if (d / "config.json").exists()), None)
        cfg = json.loads(config.read_text()) if config else {}
        algo = cfg.get("algo", "ppo")
        if path.is_dir():
            from bc2rl.rl.offpolicy import selected_model

            named = selected_model(path, cfg)  # the run's final model, or the checkpoint it selected
            if not named.exists():
                raise ModelError(f"{path} holds neither {named.name} nor {META_FILE}")
            path = named
        if path.suffix != ".zip":
            raise ModelError(f"{path} is not a model .zip or a BC run")
        cls = _model_class(algo)
        try:
            policy = cls.load(str(path), device="cpu")
        except Exception as e:  # SB3 raises several kinds on a bad zip
            raise ModelError(f"{path} could not be loaded with {cls.__name__}.load: {type(e).__name__}: {e}") from None
        run_task, env_kwargs = cfg.get("task", task), cfg.get("env_kwargs", {})
        try:
            residual = ResidualSpec(**cfg["residual"]) if cfg.get("residual") else None
        except (ResidualError, TypeError) as e:
            raise ModelError(f"{config} has a bad residual entry ({e})") from None
        kind = algo if residual is None else "residual"
        source, opened = config or path, path
    if run_task is None:
        raise ModelError(f"{path} does not say its task: pass --task")
    if task is not None and task != run_task:
        raise ModelError(f"{path} was trained for {run_task}, not {task}: pass --task {run_task}")
    _check_recorded(source, run_task, env_kwargs)
    return LoadedModel(policy, run_task, env_kwargs, kind, residual, opened)


def _check_recorded(source: Path, task: str, env_kwargs: dict) -> None:
    """Refuse env options a model's files record that no env accepts (edited by hand, or from a version
    with other options), before anything builds an env with them."""
    try:
        check_env_options(task, env_kwargs)
    except ValueError as e:
        raise ModelError(f"{source} records env options that are refused: {e}") from None


def _load_lerobot(folder: Path, task: str | None) -> LoadedModel:
    try:
        policy = LeRobotPolicy(folder)
    except LeRobotPolicyError as e:
        raise ModelError(str(e)) from None
    root = policy.dataset_root
    try:
        sidecar = read_sidecar(root) if root is not None and root.exists() else None
    except DatasetError as e:
        raise ModelError(str(e)) from None
    run_task, env_kwargs = (sidecar["task"], sidecar.get("env_kwargs", {})) if sidecar else (task, {})
    if run_task is None:
        raise ModelError(f"{folder} was trained on {root or 'a dataset'}, which is not a bc2rl dataset here: "
                         "pass --task (and --variant)")
    if task is not None and task != run_task:
        raise ModelError(f"{folder} was trained on {run_task} demonstrations ({root}), not {task}: pass --task {run_task}")
    _check_recorded(root, run_task, env_kwargs)
    policy.task_text = get_task(run_task).description
    return LoadedModel(policy, run_task, env_kwargs, f"lerobot-{policy.type}")
