"""Evaluating a policy on fixed seeded episodes, and the one home of bc2rl's seed ranges.

Seed ranges (episode k of a range uses seed ``base + k``):

=====================  ===================  ============================================
range                  seeds                used by
=====================  ===================  ============================================
demonstrations         0 – 99,999           ``record`` (``--seed``, default 0), compare's demos
expert development     0 – 199, 1,000 – 1,999  the seeds the scripted experts were tuned on
curves                 100,000 – 199,999    learning curves (``curve.csv``)
held out               1,000,000 and up     final figures: ``eval``, BC's report, compare's finals
=====================  ===================  ============================================

Final figures come from the held-out range, which no demonstration, curve or expert development
ever touches (a test checks the ranges are disjoint).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable

import gymnasium as gym

from bc2rl.envs import make_env
from bc2rl.envs.rollout import EpisodeResult, run_episodes, summarise

#: First seed of the learning curves' episodes.
CURVE_SEED_BASE = 100_000
#: First seed of the held-out episodes that final figures use.
HELDOUT_SEED_BASE = 1_000_000
#: Episodes of a final figure (at least 200).
HELDOUT_EPISODES = 200
#: Held-out episodes on which the stand-in operator watches a policy to measure its takeover rate
#: (``bc2rl.experiments.dagger``): the first ones, the same for every round.
PROBE_EPISODES = 50
#: A compare's seed k records its own demonstrations from DEMO_DRAW_BASE + k * DEMO_DRAW_STRIDE (inside the
#: demonstrations' range, clear of the experts' development seeds), so its intervals cover the draw.
DEMO_DRAW_BASE, DEMO_DRAW_STRIDE = 10_000, 1_000
#: (first, last) seed of each range, inclusive.
SEED_RANGES: dict[str, tuple[tuple[int, int], ...]] = {
    "demonstrations": ((0, CURVE_SEED_BASE - 1),),
    "demonstration draws": ((DEMO_DRAW_BASE, CURVE_SEED_BASE - 1),),
    "expert development": ((0, 199), (1_000, 1_999)),
    "curves": ((CURVE_SEED_BASE, 2 * CURVE_SEED_BASE - 1),),
    "held out": ((HELDOUT_SEED_BASE, 2**31 - 1),),
}


def demo_draw_seed(seed: int) -> int:
    """The first demonstration seed of a compare's training seed ``seed`` (its own draw)."""
    first = DEMO_DRAW_BASE + seed * DEMO_DRAW_STRIDE
    if seed < 0 or first + DEMO_DRAW_STRIDE - 1 > SEED_RANGES["demonstration draws"][0][1]:
        raise ValueError(f"seed {seed} has no demonstration draw of its own (seeds 0.."
                         f"{(CURVE_SEED_BASE - DEMO_DRAW_BASE) // DEMO_DRAW_STRIDE - 1} have): use fewer --seeds")
    return first


def curve_seeds(n: int) -> list[int]:
    """The seeds of a learning curve's ``n`` evaluation episodes."""
    return list(range(CURVE_SEED_BASE, CURVE_SEED_BASE + n))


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


class Predictor:
    """``policy(obs, info) -> action`` from anything with SB3's ``predict`` (a policy, a PPO model,
    an expert, a LeRobot policy). At each episode's start :meth:`reset` clears the policy's memory
    when it has one (LeRobot policies queue observations and actions); the calls are timed."""

    def __init__(self, policy, deterministic: bool) -> None:
        self.policy, self.deterministic = policy, deterministic
        self.seconds, self.calls = 0.0, 0

    def reset(self) -> None:
        reset = getattr(self.policy, "reset", None)
        if callable(reset):
            reset()

    def __call__(self, obs, info: dict):
        start = time.perf_counter()
        action, _ = self.policy.predict(obs, deterministic=self.deterministic)
        self.seconds += time.perf_counter() - start
        self.calls += 1
        return action

    @property
    def ms_per_step(self) -> float:
        """Mean time of one call, ms."""
        return 1000 * self.seconds / self.calls if self.calls else 0.0


def predictor(policy, deterministic: bool) -> Predictor:
    """The :class:`Predictor` of ``policy`` in one mode."""
    return Predictor(policy, deterministic)


def distinct_configurations(results: list[EpisodeResult]) -> int:
    """How many different initial configurations (valve pose, handle angle, joint noise, ...) the
    episodes started from: the thesis variants have only a handful, whatever the episode count."""
    return len({json.dumps(r.configuration, sort_keys=True) for r in results})


def evaluate(policy, task: str, env_kwargs: dict, episodes: int, modes: tuple[str, ...] = ("deterministic", "stochastic"),
             env=None, seed: int = HELDOUT_SEED_BASE, wrap: Callable[[gym.Env], gym.Env] | None = None,
             per_episode: bool = False) -> dict[str, dict]:
    """Success rate (95 % Wilson interval), mean return and length per mode on episodes seeded
    ``seed``, ``seed + 1``, ... (default: the held-out range), with the seeds, the number of
    distinct initial configurations they covered and the policy's mean time per step (ms).

    ``policy`` needs SB3's ``predict``; ``wrap`` turns the task env into the one it observes (a
    residual policy's: :meth:`bc2rl.rl.models.LoadedModel.wrap`). Torch's global generator is seeded before each mode, so
    stochastic evaluations repeat exactly. ``per_episode``: each mode's ``successes`` too, 0 or 1 per episode.
    """
    import torch as th

    own = env is None
    if env is None:
        env = make_env(task, **env_kwargs)
        env = wrap(env) if wrap else env
    seeds = list(range(seed, seed + episodes))
    try:
        out = {}
        for mode in modes:
            th.manual_seed(seed)
            act = predictor(policy, mode == "deterministic")
            results = run_episodes(env, act, seeds)
            out[mode] = {**summarise(results), "first_seed": seed,
                         "distinct_configurations": distinct_configurations(results),
                         "policy_ms_per_step": act.ms_per_step}
            if per_episode:  # for paired comparisons of two policies on the same seeds
                out[mode]["successes"] = [int(r.success) for r in results]
        return out
    finally:
        if own:
            env.close()


#: Keys of :func:`evaluate`'s metrics that measure the machine, not the episodes.
TIMING_KEYS: tuple[str, ...] = ("policy_ms_per_step",)


def outcomes(metrics: dict[str, dict]) -> dict[str, dict]:
    """:func:`evaluate`'s metrics without the timings: what two evaluations of the same policy on the
    same seeds share exactly."""
    return {mode: {k: v for k, v in m.items() if k not in TIMING_KEYS} for mode, m in metrics.items()}


class ModelError(Exception):
    """A model path that cannot be evaluated as asked."""


def check_spaces(policy, env) -> None:
    """Refuse a model whose observation or action space does not fit ``env``."""
    from bc2rl.policy.network import describe_space, space_mismatch

    mismatch = space_mismatch({f"{n}_space": describe_space(getattr(policy, f"{n}_space"))
                               for n in ("observation", "action")}, env)
    if mismatch:
        name, theirs, mine = mismatch
        raise ModelError(f"the model's {name} space {theirs} does not fit the env's {mine}")
