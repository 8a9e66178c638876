"""BC's training budget: which episodes it trains and validates on, and for how many epochs at
most. Numpy only, so the command line can name the defaults without loading torch.

By default BC trains for at most ``DEFAULT_EPOCHS`` epochs or ``MIN_STEPS`` gradient steps,
whichever is more (early stopping on the validation loss may end it sooner), so a few
demonstrations get enough updates to fit them. ``MIN_STEPS`` is below what 30 epochs of 20
demonstrations make (about 240), so it changes nothing there: training those longer (1,000 steps)
gave sharper policies (entropy 0.08–0.18 nats against 0.2–0.29) that PPO improved less. And it
makes no validation split of fewer than
``MIN_VAL_EPISODES`` episodes (an early stop on one episode's loss stops where one handle angle's
loss turns, and costs a third of three demonstrations). Without a split it trains the whole
budget: the training loss of two minibatches an epoch is too noisy to stop on. docs/results/bc.md
("BC's training budget", ``benchmarks/bc_budget.py``) measures both.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

DEFAULT_EPOCHS = 30
MIN_STEPS = 200
MIN_VAL_EPISODES = 2


class BudgetSettings(Protocol):
    """The training settings the budget reads: :class:`bc2rl.bc.trainer.BCConfig` has them all. Named
    here, so this module needs nothing from the trainer, which imports it."""

    epochs: int | None  # None: the default budget
    min_steps: int
    min_val_episodes: int
    batch_size: int
    val_fraction: float
    seed: int


def split_episodes(episodes: np.ndarray, val_fraction: float, seed: int,
                   min_val_episodes: int = MIN_VAL_EPISODES) -> tuple[np.ndarray, np.ndarray]:
    """Frame masks (train, validation), split by whole episodes: ``val_fraction`` of them (at least
    one, leaving one to train on), none when that is fewer than ``min_val_episodes``."""
    ids = np.unique(episodes)
    n_val = min(max(int(round(val_fraction * len(ids))), 1), len(ids) - 1) if val_fraction > 0 else 0
    if n_val < min_val_episodes:
        n_val = 0
    val_ids = np.random.default_rng(seed).permutation(ids)[:n_val]
    val = np.isin(episodes, val_ids)
    return ~val, val


def epoch_budget(cfg: BudgetSettings, train_frames: int) -> int:
    """The most epochs BC runs on ``train_frames`` frames: ``cfg.epochs``, or by default
    ``DEFAULT_EPOCHS`` or as many as make ``cfg.min_steps`` gradient steps, whichever is more."""
    if cfg.epochs is not None:
        return cfg.epochs
    return max(DEFAULT_EPOCHS, math.ceil(cfg.min_steps / max(1, math.ceil(train_frames / cfg.batch_size))))


def plan(episodes: np.ndarray, cfg: BudgetSettings) -> dict:
    """What BC trains on and for how long (bc_meta.json's ``budget``): episodes and frames on each
    side of the split, gradient steps per epoch and the most epochs."""
    train, val = split_episodes(episodes, cfg.val_fraction, cfg.seed, cfg.min_val_episodes)
    frames = int(train.sum())
    return {"train_episodes": len(np.unique(episodes[train])), "val_episodes": len(np.unique(episodes[val])),
            "train_frames": frames, "steps_per_epoch": math.ceil(frames / cfg.batch_size),
            "max_epochs": epoch_budget(cfg, frames)}
