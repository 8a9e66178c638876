"""The behaviour-cloning trainer: dataset frames in, an SB3 ``ActorCriticPolicy`` actor out.

Observations are rebuilt from the recorded physical quantities with the env's own
:meth:`~bc2rl.envs.observations.ObservationLayout.scale`, and the recorded joint increments are mapped
to the task's action space with the env's ``action_for`` (:mod:`bc2rl.envs.actions`), so nothing about
the task is re-implemented here. The network is :func:`~bc2rl.policy.network.build_policy`, the very
policy PPO builds, so its weights load into PPO key for key.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch as th
from gymnasium import spaces

from bc2rl.bc.budget import MIN_STEPS, MIN_VAL_EPISODES, epoch_budget, plan, split_episodes
from bc2rl.datasets.lerobot_io import DatasetError
from bc2rl.datasets.transitions import read_frames
from bc2rl.envs import get_task
from bc2rl.policy.evaluation import HELDOUT_EPISODES, evaluate
from bc2rl.policy.network import action_targets, architecture, build_policy, demonstrated_targets, describe_space

POLICY_FILE = "bc_policy.pth"
META_FILE = "bc_meta.json"
REPORT_FILE = "bc_report.json"
LOSSES = ("mse", "nll")
#: How BC weighs each demonstrated action's frames (Discrete actions): ``none`` as recorded (the
#: thesis's MSE); ``sqrt`` and ``inverse`` by the inverse square root, or the inverse, of how often
#: the action was demonstrated, so a rare key that decides the task (the gripper's close) is not
#: drowned by the frequent joint keys around it. docs/results/few-demos.md, "BC that keeps the rare keys".
CLASS_WEIGHTINGS = {"none": 0.0, "sqrt": 0.5, "inverse": 1.0}


class BCError(Exception):
    """Input that BC cannot train on; the message says why and what to do."""


#: A correction session's frames in BC's loss: the operator's takeovers count as demonstrations;
#: the policy's own frames are left out (HG-DAgger trains on the human segments only).
TAKEOVER_WEIGHT, POLICY_FRAME_WEIGHT = 1.0, 0.0


@dataclass
class BCConfig:
    epochs: int | None = None  # None: the default budget (bc2rl.bc.budget); a number: that many at most
    min_steps: int = MIN_STEPS
    min_val_episodes: int = MIN_VAL_EPISODES
    batch_size: int = 32
    learning_rate: float = 3e-3
    seed: int = 0
    loss: str = "mse"
    val_fraction: float = 0.1
    patience: int = 10  # epochs without a better validation loss before stopping (with a validation split)
    log_std: float | None = None  # Box actions: None = from the demonstrated actions' spread
    eval_episodes: int = HELDOUT_EPISODES  # on the held-out seeds
    class_weighting: str = "none"  # CLASS_WEIGHTINGS: the frames of rare demonstrated actions weighed up
    takeover_weight: float = TAKEOVER_WEIGHT  # a correction session's takeover frames in the loss
    policy_frame_weight: float = POLICY_FRAME_WEIGHT  # ... and the policy's own frames (0: left out, as HG-DAgger)
    arch: dict = field(default_factory=architecture)


@dataclass
class Demonstrations:
    """Policy inputs and targets rebuilt from a dataset, with what identifies it."""

    obs: np.ndarray  # (N, obs_dim) float32, scaled as the env scales them
    actions: np.ndarray  # (N,) int64 for Discrete, (N, n) float32 for Box
    episodes: np.ndarray  # (N,) episode index of each frame
    task: str
    env_kwargs: dict
    fingerprint: dict
    #: (N,) float32, the reward each frame's action earned as recorded (next.reward, in the dataset's
    #: reward mode); RL takes its own env's from bc2rl.datasets.transitions.demonstration_rewards
    rewards: np.ndarray | None = None
    #: (N,) float32 weight of each frame in BC's loss, or None (all 1): a correction session's takeover
    #: frames and the policy's own frames weigh as :func:`load_demonstrations` was told.
    weights: np.ndarray | None = None

    @property
    def labelled(self) -> np.ndarray:
        """Which frames carry an operator's action (a demonstration's, or a takeover's): weight above 0."""
        return np.ones(len(self.obs), bool) if self.weights is None else self.weights > 0


def _fingerprint(root: Path, arrays: dict[str, np.ndarray], num_episodes: int) -> dict:
    h = hashlib.sha256()
    for key in ("observation.state", "observation.environment_state", "action", "episode_index"):
        h.update(np.ascontiguousarray(arrays[key]).tobytes())
    return {"path": str(Path(root).resolve()), "episodes": int(num_episodes), "frames": int(len(arrays["action"])),
            "sha256": h.hexdigest()}


def load_demonstrations(root: Path | str, task: str, env_kwargs: dict | None = None,
                        takeover_weight: float = TAKEOVER_WEIGHT,
                        policy_frame_weight: float = POLICY_FRAME_WEIGHT) -> tuple[Demonstrations, object]:
    """Read a dataset for ``task``; returns the demonstrations and the task env they fit.

    The env is built with the dataset's recorded env kwargs (``meta/bc2rl.json``), updated by
    ``env_kwargs``. Every mismatch is a :class:`BCError` with one line. A correction session's
    frames get weights: ``takeover_weight`` for the operator's, ``policy_frame_weight`` for the
    policy's own.
    """
    try:
        frames, env = read_frames(root, task, env_kwargs)
    except DatasetError as e:
        raise BCError(str(e)) from None
    arrays = frames.arrays
    rewards = arrays["next.reward"].reshape(-1).astype(np.float32) if "next.reward" in arrays else None
    fingerprint = _fingerprint(root, arrays, frames.num_episodes)
    weights = None
    if frames.takeovers is not None:
        took = frames.takeovers
        weights = np.where(took, takeover_weight, policy_frame_weight).astype(np.float32)
        fingerprint.update(takeovers=int(took.sum()), takeover_weight=float(takeover_weight),
                           policy_frame_weight=float(policy_frame_weight))
    demos = Demonstrations(frames.obs, frames.actions, frames.episodes, frames.task, frames.env_kwargs, fingerprint,
                           rewards, weights)
    return demos, env


def combine_demonstrations(parts: list[Demonstrations]) -> Demonstrations:
    """Several datasets' demonstrations as one (their episodes kept apart), refused in one line where
    they are of different tasks or env options."""
    first = parts[0]
    for d in parts[1:]:
        if (d.task, d.env_kwargs) != (first.task, first.env_kwargs):
            raise BCError(f"{d.fingerprint['path']} holds {d.task} demonstrations with env options {d.env_kwargs}, "
                          f"but {first.fingerprint['path']} {first.task} with {first.env_kwargs}: train on datasets of "
                          "one task and env")
    offsets = np.cumsum([0] + [int(d.episodes.max()) + 1 for d in parts[:-1]])
    rewards = None if any(d.rewards is None for d in parts) else np.concatenate([d.rewards for d in parts])
    weights = (None if all(d.weights is None for d in parts)
               else np.concatenate([np.ones(len(d.obs), np.float32) if d.weights is None else d.weights for d in parts]))
    fingerprint = {**first.fingerprint, "datasets": [d.fingerprint for d in parts]}
    return Demonstrations(np.concatenate([d.obs for d in parts]), np.concatenate([d.actions for d in parts]),
                          np.concatenate([d.episodes + o for d, o in zip(parts, offsets)]), first.task, first.env_kwargs,
                          fingerprint, rewards, weights)


def load_datasets(datasets: Path | str | list, task: str, env_kwargs: dict | None = None,
                  takeover_weight: float = TAKEOVER_WEIGHT,
                  policy_frame_weight: float = POLICY_FRAME_WEIGHT) -> tuple[Demonstrations, object]:
    """One dataset's demonstrations, or several datasets' combined (:func:`combine_demonstrations`)."""
    roots = list(datasets) if isinstance(datasets, (list, tuple)) else [datasets]
    parts, env = [], None
    try:
        for root in roots:
            demos, part_env = load_demonstrations(root, task, env_kwargs, takeover_weight, policy_frame_weight)
            parts.append(demos)
            if env is None:
                env = part_env
            else:
                part_env.close()
        demos = parts[0] if len(parts) == 1 else combine_demonstrations(parts)
        if not demos.labelled.any():
            raise BCError(f"{', '.join(map(str, roots))}: no frame to learn from (corrections without a takeover): add "
                          "demonstrations, or pass a --policy-frame-weight above 0")
        return demos, env
    except BaseException:
        if env is not None:
            env.close()
        raise


def bc_dataset_roots(meta: dict) -> list[str]:
    """The dataset folders a BC run (its bc_meta.json) trained on, in order."""
    return [fp["path"] for fp in meta["dataset"].get("datasets") or [meta["dataset"]]]


def load_bc_demonstrations(meta: dict) -> tuple[Demonstrations, object]:
    """The demonstrations a BC run (its bc_meta.json) trained on, weighted as it weighed them."""
    config = meta.get("config", {})
    return load_datasets(bc_dataset_roots(meta), meta["task"], meta["env_kwargs"],
                         config.get("takeover_weight", TAKEOVER_WEIGHT), config.get("policy_frame_weight", POLICY_FRAME_WEIGHT))


def class_weights(actions: np.ndarray, frames: np.ndarray, weighting: str) -> np.ndarray | None:
    """Each frame's weight for its demonstrated action's frequency among ``frames`` (the training
    frames): ``count ** -power`` (:data:`CLASS_WEIGHTINGS`), scaled to a mean of 1 over ``frames``
    so the loss keeps its scale; None for ``none``."""
    power = CLASS_WEIGHTINGS[weighting]
    if not power:
        return None
    counts = np.bincount(actions[frames], minlength=int(actions.max()) + 1).astype(np.float64)
    per_class = np.maximum(counts, 1.0) ** -power  # an action only in validation: as if seen once
    weights = per_class[actions]
    return (weights / weights[frames].mean()).astype(np.float32)


def loss_weights(weights: np.ndarray | None, actions: np.ndarray, frames: np.ndarray, weighting: str) -> np.ndarray | None:
    """Each frame's weight in BC's loss: its own (``weights``, e.g. a correction session's takeover
    weight; None: all 1) times its action's :func:`class_weights` among ``frames``; None if all 1."""
    balance = class_weights(actions, frames, weighting)
    if balance is None:
        return weights
    return balance if weights is None else weights * balance


def bc_loss(policy, obs: th.Tensor, actions: th.Tensor, loss: str, weights: th.Tensor | None = None) -> th.Tensor:
    """MSE to the one-hot demonstrated action (Discrete: on the probabilities) or to the
    demonstrated action (Box: on the Gaussian mean); or the negative log-likelihood. ``weights``:
    each frame's weight (the weighted mean)."""
    if loss == "nll":
        _, log_prob, _ = policy.evaluate_actions(obs, actions)
        per_frame = -log_prob
    elif weights is None:
        return th.nn.functional.mse_loss(action_targets(policy, obs), demonstrated_targets(policy.action_space, actions))
    else:
        per_frame = ((action_targets(policy, obs) - demonstrated_targets(policy.action_space, actions)) ** 2).mean(dim=-1)
    if weights is None:
        return per_frame.mean()
    return (per_frame * weights).sum() / weights.sum().clamp_min(1e-8)


@dataclass
class EpochLog:
    epoch: int
    train_loss: float
    val_loss: float | None
    seconds: float
    max_epochs: int = 0  # the run's budget (for progress bars; not saved per epoch)


def train_policy(demos: Demonstrations, env, cfg: BCConfig,
                 on_epoch: Callable[[EpochLog], None] | None = None) -> tuple[object, list[EpochLog], int]:
    """Fit the actor; returns (policy with the best validation weights, epoch logs, best epoch)."""
    if cfg.loss not in LOSSES:
        raise BCError(f"unknown loss {cfg.loss!r}: choose mse or nll")
    if cfg.class_weighting not in CLASS_WEIGHTINGS:
        raise BCError(f"unknown class weighting {cfg.class_weighting!r}: choose {', '.join(CLASS_WEIGHTINGS)}")
    th.manual_seed(cfg.seed)
    box = isinstance(env.action_space, spaces.Box)
    if box and cfg.class_weighting != "none":
        raise BCError("--class-weighting weighs Discrete actions' classes; a Box policy has none: "
                      "pass --class-weighting none or train on Discrete actions")
    log_std = 0.0
    if box:
        spread = np.log(np.clip(demos.actions.std(axis=0).mean(), 1e-3, None))
        log_std = float(spread if cfg.log_std is None else cfg.log_std)
    policy = build_policy(env.observation_space, env.action_space, cfg.arch, log_std_init=log_std)
    policy.set_training_mode(True)
    params = [p for n, p in policy.named_parameters()
              if n.startswith(("mlp_extractor.policy_net.", "action_net.")) or (n == "log_std" and cfg.loss == "nll")]
    optimizer = th.optim.Adam(params, lr=cfg.learning_rate)
    train_mask, val_mask = split_episodes(demos.episodes, cfg.val_fraction, cfg.seed, cfg.min_val_episodes)
    labelled = demos.labelled  # frames of weight 0 (a policy's own, in corrections) are left out of the batches
    max_epochs = epoch_budget(cfg, int((train_mask & labelled).sum()))
    obs = th.as_tensor(demos.obs)
    act = th.as_tensor(demos.actions)
    tr_idx, val_idx = np.flatnonzero(train_mask & labelled), np.flatnonzero(val_mask & labelled)
    weights = demos.weights if box else loss_weights(demos.weights, demos.actions, tr_idx, cfg.class_weighting)
    w = None if weights is None else th.as_tensor(weights)
    rng = np.random.default_rng(cfg.seed)
    logs: list[EpochLog] = []
    best, best_epoch, best_state, stale = float("inf"), 0, None, 0
    for epoch in range(1, max_epochs + 1):
        t0 = time.perf_counter()
        total, count = 0.0, 0
        order = rng.permutation(tr_idx)
        for start in range(0, len(order), cfg.batch_size):
            batch = order[start:start + cfg.batch_size]
            loss = bc_loss(policy, obs[batch], act[batch], cfg.loss, None if w is None else w[batch])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.item() * len(batch)
            count += len(batch)
        train_loss = total / count
        with th.no_grad():
            val_loss = (float(bc_loss(policy, obs[val_idx], act[val_idx], cfg.loss, None if w is None else w[val_idx]))
                        if len(val_idx) else None)
        log = EpochLog(epoch, train_loss, val_loss, time.perf_counter() - t0, max_epochs)
        logs.append(log)
        if on_epoch:
            on_epoch(log)
        score = val_loss if val_loss is not None else train_loss
        if score < best - 1e-9:
            best, best_epoch, stale = score, epoch, 0
            best_state = {k: v.detach().clone() for k, v in policy.state_dict().items()}
        else:
            stale += 1
            if stale >= cfg.patience and len(val_idx):  # without a split, the whole budget (the best training loss kept)
                break
    policy.load_state_dict(best_state)
    policy.set_training_mode(False)
    return policy, logs, best_epoch


def _prepare_out(out: Path, overwrite: bool) -> Path:
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise BCError(f"{out} already exists: pass --overwrite to replace it or choose another --out")
    building = out.with_name(f".{out.name}.partial")
    shutil.rmtree(building, ignore_errors=True)
    building.mkdir(parents=True)
    return building


def _finish_out(building: Path, out: Path) -> None:
    if out.exists():
        shutil.rmtree(out)
    os.replace(building, out)


def run_bc(dataset: Path | str | list, task: str, out: Path | str, cfg: BCConfig, overwrite: bool = False,
           env_kwargs: dict | None = None, on_epoch: Callable[[EpochLog], None] | None = None,
           tensorboard: bool = True) -> dict:
    """Train, evaluate and save a BC policy into ``out``; returns the report.

    Everything is written into a hidden folder beside ``out`` and moved into place at the end, so
    a failed or interrupted run leaves no half-written policy behind.
    """
    out = Path(out)
    try:
        architecture(**cfg.arch)
    except ValueError as e:
        raise BCError(str(e)) from None
    if (cfg.epochs is not None and cfg.epochs < 1) or cfg.min_steps < 0 or cfg.batch_size < 1 or cfg.learning_rate <= 0:
        raise BCError("--epochs, --batch-size and --lr must be positive (--min-steps at least 0)")
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise BCError(f"{out} already exists: pass --overwrite to replace it or choose another --out")
    demos, env = load_datasets(dataset, task, env_kwargs, cfg.takeover_weight, cfg.policy_frame_weight)
    building = _prepare_out(out, overwrite)
    try:
        writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            writer = SummaryWriter(str(building / "tensorboard"))

        def log_epoch(log: EpochLog) -> None:
            if writer:
                writer.add_scalar("bc/train_loss", log.train_loss, log.epoch)
                if log.val_loss is not None:
                    writer.add_scalar("bc/val_loss", log.val_loss, log.epoch)
            if on_epoch:
                on_epoch(log)

        t0 = time.perf_counter()
        policy, logs, best_epoch = train_policy(demos, env, cfg, log_epoch)
        train_seconds = time.perf_counter() - t0
        if writer:
            writer.close()
        policy.save(str(building / POLICY_FILE))
        metrics = evaluate(policy, demos.task, demos.env_kwargs, cfg.eval_episodes, env=env) if cfg.eval_episodes else {}
        best = logs[best_epoch - 1]
        report = {"task": demos.task, "eval_episodes": cfg.eval_episodes, **metrics,
                  "train_loss": best.train_loss, "val_loss": best.val_loss, "best_epoch": best_epoch,
                  "epochs_run": len(logs), "train_seconds": train_seconds}
        meta = {
            "format": 1,
            "task": demos.task,
            "env_id": get_task(demos.task).env_id,
            "env_kwargs": demos.env_kwargs,
            "observation_space": describe_space(env.observation_space),
            "action_space": describe_space(env.action_space),
            "architecture": cfg.arch,
            "log_std_init": float(policy.log_std.detach().mean()) if hasattr(policy, "log_std") else None,
            "dataset": demos.fingerprint,
            "config": {k: v for k, v in asdict(cfg).items() if k != "arch"},
            "budget": plan(demos.episodes, cfg),
            "epochs": [{k: v for k, v in asdict(log).items() if k != "max_epochs"} for log in logs],
            "best_epoch": best_epoch,
            "metrics": report,
        }
        (building / REPORT_FILE).write_text(json.dumps(report, indent=1))
        (building / META_FILE).write_text(json.dumps(meta, indent=1))
        _finish_out(building, out)
        return report
    finally:
        env.close()
        shutil.rmtree(building, ignore_errors=True)


def load_bc(path: Path | str):
    """(policy, meta) of a BC run folder, with one-line errors."""
    from stable_baselines3.common.policies import ActorCriticPolicy

    path = Path(path)
    if path.is_file() and path.name in (POLICY_FILE, META_FILE):
        path = path.parent
    if not (path / META_FILE).exists() or not (path / POLICY_FILE).exists():
        raise BCError(f"{path} is not a BC run (no {META_FILE} and {POLICY_FILE}): train one with `python cli.py bc`")
    meta = json.loads((path / META_FILE).read_text())
    policy = ActorCriticPolicy.load(str(path / POLICY_FILE), device="cpu")
    policy.set_training_mode(False)
    return policy, meta


def finished_training(meta: dict) -> tuple[bool, str]:
    """Whether a BC run (its bc_meta.json) trained to the end of its learning, with why in words:
    not when an ``--epochs`` cap ended it while its loss still fell (best epoch = last = cap, e.g.
    ``--epochs 1``); BC's default budget is sized to train to the end (bc2rl.bc.budget)."""
    ran, best, cap = len(meta["epochs"]), int(meta["best_epoch"]), meta["config"].get("epochs")
    if cap is None or ("min_steps" not in meta["config"] and cap == 30):  # the default budget (before: 30 epochs)
        return True, f"BC's default budget, best epoch {best} of {ran}"
    if ran < cap:
        return True, f"early stopping ended it at epoch {ran} of at most {cap}"
    if best < ran:
        return True, f"its best epoch ({best}) came before its last ({ran})"
    return False, f"--epochs {cap} ended it while its loss still fell"
