"""Env steps per second for each task, beside the raw PyBullet cost of the same world.

    python benchmarks/env_speed.py [--steps 20000]

Measures, per task: one process stepping the gymnasium env (random actions, resets included),
SB3 ``SubprocVecEnv`` with 2 workers, the physics cost inside that same run (every
``stepSimulation`` call timed), and the idle world's ``stepSimulation`` rate ÷ substeps per step. Writes its table into docs/BENCHMARKS.md.
Targets: env overhead above raw physics ≤ 30 %, and ≥ 1,000 env steps/s on one core.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from report import machine, write_section
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv

from bc2rl.envs import TASKS, make_env


def env_rate(task: str, steps: int, **env_kwargs) -> tuple[float, float]:
    """(env steps/s, env steps/s if only the physics ran): the physics is timed in the same run."""
    env = make_env(task, **env_kwargs)
    env.reset(seed=0)
    client = env.unwrapped.client
    step_simulation, physics = client.stepSimulation, [0.0]

    def timed_step() -> None:
        t = time.perf_counter()
        step_simulation()
        physics[0] += time.perf_counter() - t

    client.stepSimulation = timed_step
    total = _random_steps(env, steps)
    env.close()
    return steps / total, steps / physics[0]


def _random_steps(env, steps: int) -> float:
    """Seconds ``steps`` seeded random actions take, resets included."""
    actions = np.random.default_rng(0).integers(0, env.action_space.n, size=steps)
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(int(a))
        if term or trunc:
            env.reset()
    return time.perf_counter() - t0


def raw_physics_rate(task: str, steps: int) -> tuple[float, int]:
    """stepSimulation calls/s in the env's own world with the arm held still, and its substeps."""
    env = make_env(task).unwrapped
    env.reset(seed=0)
    n = steps * env.substeps
    t0 = time.perf_counter()
    for _ in range(n):
        env.client.stepSimulation()
    rate = n / (time.perf_counter() - t0)
    env.close()
    return rate, env.substeps


def actuator_rate(task: str, steps: int) -> tuple[float, float, float]:
    """(env steps/s without and with the omx actuator model, physics steps per env step with it)."""
    plain, _ = env_rate(task, steps)
    env = make_env(task, actuator="omx")
    env.reset(seed=0)
    world, counted = env.unwrapped.world, [0]
    step_physics = world.step_physics

    def counting(n: int = 1) -> None:
        counted[0] += n
        step_physics(n)

    world.step_physics = counting
    rate = steps / _random_steps(env, steps)
    env.close()
    return plain, rate, counted[0] / steps


def vec_rate(task: str, steps: int, n_envs: int = 2) -> float:
    vec = make_vec_env(lambda: make_env(task), n_envs=n_envs, vec_env_cls=SubprocVecEnv, seed=0)
    vec.reset()
    n_calls = steps // n_envs
    actions = np.random.default_rng(0).integers(0, vec.action_space.n, size=(n_calls, n_envs))
    t0 = time.perf_counter()
    for a in actions:
        vec.step(a)
    rate = n_calls * n_envs / (time.perf_counter() - t0)
    vec.close()
    return rate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="env steps per measurement")
    args = ap.parse_args()
    rows = []
    for task in TASKS:
        raw, substeps = raw_physics_rate(task, args.steps)
        one, physics_only = env_rate(task, args.steps)
        two = vec_rate(task, args.steps)
        overhead = physics_only / one - 1.0
        rows.append((task, one, two, raw, substeps, physics_only, overhead))
        print(f"{task}: {one:,.0f} env steps/s (1 process), {two:,.0f} (SubprocVecEnv x2); physics alone in the "
              f"same run {physics_only:,.0f}/s, overhead {overhead:.0%}; idle world {raw:,.0f} stepSimulation/s / {substeps}")
    lines = [
        "## Env speed (`benchmarks/env_speed.py`)",
        "",
        f"Command: `python benchmarks/env_speed.py --steps {args.steps}`. Machine: {machine()}.",
        "Random discrete actions, resets included. *Physics alone*: env steps/s if only the `stepSimulation` calls of the same run",
        "(timed one by one, contacts included) had run; overhead = the rest. *Idle world*: `stepSimulation` calls/s of the same world",
        "with the arm at rest, ÷ substeps per env step (a lower bound of the physics cost: no contacts).",
        "Targets: overhead above raw physics ≤ 30 %; ≥ 1,000 env steps/s on one core.",
        "",
        "| task | env steps/s (1 process) | env steps/s (SubprocVecEnv, 2 workers) | physics alone, env steps/s | overhead | idle world stepSimulation/s | substeps | idle world ÷ substeps | targets |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for task, one, two, raw, substeps, physics_only, overhead in rows:
        ok = "met" if overhead <= 0.30 and one >= 1000 else "missed"
        lines.append(f"| {task} | {one:,.0f} | {two:,.0f} | {physics_only:,.0f} | {overhead:.0%} | {raw:,.0f} | {substeps} "
                     f"| {raw / substeps:,.0f} | {ok} |")
    lines += [
        "",
        "**With the actuator model** (`actuator: omx`, docs/REAL.md, \"The actuator model\"): the same random actions, one",
        "process, each measured afresh beside the plain env. A step then lasts until no joint is Moving, as on the arm, and a",
        "reset retreats from the last episode's end to the waypoint, holds 0.25 s and drives to the start in settled moves,",
        "as the real arm's does, so the physics steps per env step change too. Target: ≤ 25 % slower.",
        "",
        "| task | env steps/s, plain | env steps/s, actuator | slower by | physics steps per env step (plain: substeps) | target |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for task in TASKS:
        plain, rate, physics = actuator_rate(task, args.steps // 4)
        slower = plain / rate - 1.0
        lines.append(f"| {task} | {plain:,.0f} | {rate:,.0f} | {slower:.0%} | {physics:.1f} (8) | "
                     f"{'met' if slower <= 0.25 else 'missed'} |")
        print(f"{task}: actuator {rate:,.0f} env steps/s against {plain:,.0f} plain, {physics:.1f} physics steps a step")
    print("wrote", write_section("env_speed", "\n".join(lines)))


if __name__ == "__main__":
    main()
