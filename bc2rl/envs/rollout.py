"""Running episodes with any policy-like callable: the one rollout loop of bc2rl."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

Policy = Callable[[np.ndarray, dict], object]


@dataclass
class EpisodeResult:
    seed: int
    success: bool
    ret: float
    length: int
    configuration: dict = field(default_factory=dict)  # the env's initial configuration, when it reports one


def run_episode(env: gym.Env, policy: Policy, seed: int) -> EpisodeResult:
    """Roll out one episode from ``env.reset(seed=seed)`` with ``policy(obs, info) -> action``
    (after ``policy.reset()``, where it has one: a policy with memory starts afresh)."""
    obs, info = env.reset(seed=seed)
    reset = getattr(policy, "reset", None)
    if callable(reset):
        reset()
    configuration = dict(info.get("configuration") or {})
    ret, length, done = 0.0, 0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        ret += reward
        length += 1
        done = terminated or truncated
    return EpisodeResult(seed, bool(info.get("is_success", False)), ret, length, configuration)


def run_episodes(env: gym.Env, policy: Policy, seeds: Iterable[int]) -> list[EpisodeResult]:
    return [run_episode(env, policy, s) for s in seeds]


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval for a success rate (sound at 0 % and 100 %, unlike the normal one)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarise(results: list[EpisodeResult]) -> dict[str, float]:
    """Success rate (with its 95 % interval), mean return and mean length of some episodes."""
    n = len(results)
    k = sum(r.success for r in results)
    lo, hi = wilson_interval(k, n)
    return {
        "episodes": n,
        "success_rate": k / n if n else 0.0,
        "success_ci95": [lo, hi],
        "mean_return": float(np.mean([r.ret for r in results])) if n else 0.0,
        "mean_length": float(np.mean([r.length for r in results])) if n else 0.0,
    }
