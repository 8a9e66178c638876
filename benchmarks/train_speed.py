"""PPO training throughput, and where its time goes.

    python benchmarks/train_speed.py [--task reach-valve] [--timesteps 12000]

Measures, in one run: the env's steps/s in one process (random actions, resets included), then
``run_training`` (BC→PPO's and PPO's own code path, from scratch here) for ``--n-envs`` 1, 2 and 4
with SB3's ``DummyVecEnv`` and ``SubprocVecEnv``, with its evaluation callback on (the default
``--eval-freq``, 50 curve episodes) and off. Each run's wall time is split by timing, in the
same run: rollout collection (``collect_rollouts``), within it the vec env's ``step`` (the envs'
own time, which the one-process rate predicts; for subprocesses the rest of it is inter-process
communication and waiting) and the policy's forward passes, the gradient updates (``train``) and
the evaluations. Writes its tables into docs/BENCHMARKS.md. Target: training (evaluation off) at
≥ 40 % of the one-process env rate.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from env_speed import env_rate
from report import machine, rerun_command, write_section

TIMED = defaultdict(float)
ACTIVE: set[str] = set()  # the timed parts running now


@contextmanager
def timed(obj, name: str, key: str):
    """Add the time spent in ``obj.name`` (a method, patched on the class) to ``TIMED[key]``, except
    inside an evaluation (the evaluation's own env steps are its time, not the rollouts')."""
    original = getattr(obj, name)

    def wrapper(*args, **kwargs):
        if "callback" in ACTIVE and key != "callback":
            return original(*args, **kwargs)
        ACTIVE.add(key)
        t = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            TIMED[key] += time.perf_counter() - t
            ACTIVE.discard(key)

    setattr(obj, name, wrapper)
    try:
        yield
    finally:
        setattr(obj, name, original)


def training_run(task: str, timesteps: int, n_envs: int, vec_env: str, evaluate: bool, threads: int | None) -> dict:
    """One from-scratch run through run_training; its wall time and the timed parts, s."""
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from bc2rl.envs import get_task
    from bc2rl.rl.ppo import WarmStartPPO
    from bc2rl.rl.training import NO_WARM_START_PREP, CurveCallback, RunConfig, run_training

    TIMED.clear()
    vec = DummyVecEnv if vec_env == "dummy" else SubprocVecEnv
    cfg = RunConfig(task=task, timesteps=timesteps, env_kwargs=get_task(task).env_kwargs("random"),
                    warm_start=dict(NO_WARM_START_PREP), n_envs=n_envs, vec_env=vec_env, torch_threads=threads,
                    eval_freq=2_000 if evaluate else 10**9, eval_episodes=50, checkpoint_freq=10**9)
    with tempfile.TemporaryDirectory() as tmp, \
            timed(WarmStartPPO, "collect_rollouts", "rollouts"), timed(WarmStartPPO, "train", "updates"), \
            timed(vec, "step_wait", "vec_step"), timed(ActorCriticPolicy, "forward", "forward"), \
            timed(CurveCallback, "_on_step", "callback"):
        t0 = time.perf_counter()
        summary = run_training(cfg, Path(tmp) / "run", progress_bar=False)
        wall = time.perf_counter() - t0
    return {"wall": wall, "steps": summary["env_steps"], "evaluations": len(summary["curve"]), **TIMED}


def learning_check(task: str, timesteps: int, seeds: int) -> list[str]:
    """The same runs with one torch thread and with torch's default: their curves, side by side."""
    from bc2rl.envs import get_task
    from bc2rl.rl.training import NO_WARM_START_PREP, RunConfig, run_training

    lines = ["", f"What the thread count changes in what PPO learns: {task} (random variant), PPO from scratch, "
             f"{timesteps:,} env steps, 2 envs (the default), the curve's 50 episodes every 2,000 steps.", "",
             "| seed | torch threads | curve (success every 2,000 steps) | mean | steps/s |", "|---:|---|---|---:|---:|"]
    for seed in range(seeds):
        for threads in (1, os.cpu_count()):
            cfg = RunConfig(task=task, timesteps=timesteps, env_kwargs=get_task(task).env_kwargs("random"),
                            warm_start=dict(NO_WARM_START_PREP), seed=seed, torch_threads=threads,
                            checkpoint_freq=10**9)
            with tempfile.TemporaryDirectory() as tmp:
                s = run_training(cfg, Path(tmp) / "run", progress_bar=False)
            curve = [r["success_rate"] for r in s["curve"]]
            lines.append(f"| {seed} | {'default' if threads != 1 else 1} | {' '.join(f'{c:.0%}' for c in curve)} "
                         f"| {np.mean(curve):.1%} | {s['env_steps'] / s['wall_time']:,.0f} |")
            print(lines[-1], flush=True)
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="reach-valve")
    ap.add_argument("--timesteps", type=int, default=12_000)
    ap.add_argument("--env-steps", type=int, default=20_000)
    ap.add_argument("--n-envs", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--torch-threads", type=int, nargs="+", default=[1, 0],
                    help="torch threads while training (0: torch's default, one per core)")
    ap.add_argument("--check-seeds", type=int, default=3, help="seeds of the learning check (0: none)")
    ap.add_argument("--check-timesteps", type=int, default=20_000)
    args = ap.parse_args()
    rate = env_rate(args.task, args.env_steps)[0]  # env_speed.py's one-process rate
    print(f"env alone: {rate:,.0f} steps/s")
    rows = []
    for threads in args.torch_threads:
        for n in args.n_envs:
            for vec in ("dummy", "subproc"):
                for evaluate in (False, True):
                    r = training_run(args.task, args.timesteps, n, vec, evaluate, threads or os.cpu_count())
                    rows.append((threads, n, vec, evaluate, r))
                    print(threads, n, vec, evaluate, {k: round(v, 2) if isinstance(v, float) else v for k, v in r.items()},
                          flush=True)
    lines = [f"Command: `{rerun_command('train_speed.py', args)}`. Machine: {machine()}.", "",
             f"{args.task} (random variant), PPO from scratch through `run_training` with the `default` preset "
             f"(`n_steps` 256 per env, batch 128, 10 epochs, 2 × 400 actor and critic), {args.timesteps:,} env steps. "
             f"The env alone, in one process: **{rate:,.0f} steps/s**. Target: training without evaluation at "
             f"≥ 40 % of it ({0.4 * rate:,.0f} steps/s).", "",
             "| torch threads | envs | vec env | evaluation | steps/s | of the env's rate | rollouts, s | of which vec env step | "
             "of which policy forward | gradient updates, s | evaluation, s | other, s | target |",
             "|---:|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for threads, n, vec, evaluate, r in rows:
        sps = r["steps"] / r["wall"]
        callback = r.get("callback", 0.0)
        rollouts = r.get("rollouts", 0.0) - callback  # the callback runs inside collect_rollouts
        other = r["wall"] - rollouts - callback - r.get("updates", 0.0)
        target = "–" if evaluate else ("met" if sps >= 0.4 * rate else "missed")
        lines.append(f"| {threads or 'default'} | {n} | {vec} | {'on' if evaluate else 'off'} | {sps:,.0f} | {sps / rate:.0%} | {rollouts:.1f} "
                     f"| {r.get('vec_step', 0.0):.1f} | {r.get('forward', 0.0):.1f} | {r.get('updates', 0.0):.1f} "
                     f"| {callback:.1f} | {other:.1f} | {target} |")
    lines += ["", "Rollouts: `collect_rollouts` less the evaluations that run inside it (the callback fires every "
              "step); vec env step: the main process's wait for the envs' step, which for subprocesses includes the "
              "inter-process communication; policy forward: the rollouts' forward passes. Other: set-up, the final "
              "save and what the timers do not cover."]
    if args.check_seeds:
        lines += learning_check(args.task, args.check_timesteps, args.check_seeds)
    write_section("train_speed", "## PPO training throughput (`benchmarks/train_speed.py`)\n\n" + "\n".join(lines))
    print("wrote docs/BENCHMARKS.md")


if __name__ == "__main__":
    main()
