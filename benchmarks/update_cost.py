"""What one gradient step of each off-policy learner costs on this machine, at one torch thread.

    python benchmarks/update_cost.py [--task reach-turn-valve] [--updates 300]

Records 5 expert demonstrations of ``--task`` (random variant, sparse reward; Box actions for SAC),
builds each learner as ``finetune`` does (its defaults, the demonstrations attached, BC's network
architecture; no pre-training, which does not change an update's cost), fills its buffer with
``learning_starts`` env steps, then times ``--updates`` of its
own ``train`` (one gradient step each: a batch drawn half from the demonstrations, the loss, the
backward pass, the target update). A run of few demonstrations makes one such step per env step
(docs/results/few-demos.md, "Few demonstrations"): the column "50,000 updates" is that run's training
compute alone, on one core of an otherwise idle machine. Writes its table into docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import torch
from report import machine, rerun_command, write_section

from bc2rl.datasets.lerobot_io import DatasetWriter
from bc2rl.datasets.transitions import demonstration_transitions
from bc2rl.envs import get_task, make_env
from bc2rl.policy.network import DEFAULT_ARCHITECTURE
from bc2rl.rl.offpolicy import attach_demonstrations, build_offpolicy, resolve_offpolicy
from bc2rl.teleop.recorder import ExpertCommands, record

#: SAC's critics of BC's architecture, the actor's.
BC_CRITICS = {"critic_hidden": DEFAULT_ARCHITECTURE["hidden"], "critic_activation": DEFAULT_ARCHITECTURE["activation"]}
#: The learners timed: name, algorithm, overrides of its defaults, env options beyond the variant's.
LEARNERS = (
    ("DQN (DemoDQN, its defaults)", "dqn", {}, {}),
    ("SAC (DemoSAC, its defaults: RLPD's critics, 4 LayerNorm ones of 256, 256 ReLU)", "sac", {}, {"continuous": True}),
    ("SAC with BC's critics (4 LayerNorm ones of 400, 400 tanh, the actor's)", "sac", BC_CRITICS, {"continuous": True}),
    ("SAC with BC's critics, 2 of them", "sac", {**BC_CRITICS, "n_critics": 2, "target_subset": 2}, {"continuous": True}),
)
RUN_UPDATES = 50_000


def time_updates(task: str, algo: str, overrides: dict, env_kwargs: dict, root: Path, updates: int) -> float:
    """Seconds per gradient step of ``algo`` on ``task``'s env of ``env_kwargs``, demonstrations from ``root``."""
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv

    params = resolve_offpolicy(algo, {**overrides, "pretrain_steps": 0}, env_kwargs)
    env = DummyVecEnv([lambda: make_env(task, **env_kwargs)])
    try:
        model = build_offpolicy(algo, params, env, None, seed=0)
        attach_demonstrations(model, demonstration_transitions(root, task, env_kwargs), params["demo_share"])
        model.set_logger(Logger(None, []))
        model.learn(params["learning_starts"] + 10)  # a buffer of its own transitions, and a few updates
        model.train(20, params["batch_size"])  # warm-up: the allocator's first passes
        start = time.perf_counter()
        model.train(updates, params["batch_size"])
        return (time.perf_counter() - start) / updates
    finally:
        env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="reach-turn-valve")
    ap.add_argument("--updates", type=int, default=300)
    ap.add_argument("--threads", type=int, nargs="+", default=[1],
                    help="torch thread counts to time each learner at (the first: one core per run, as a compare's "
                         "jobs train; a finetune on a 2-core machine trains DQN on 2)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="update_cost_"))
    root, options = tmp / "demos", {**get_task(args.task).env_kwargs("random"), "reward_mode": "sparse"}
    rows = []
    try:
        env = make_env(args.task, **options)  # recorded with keys; SAC replays them as its Box actions
        record(env, ExpertCommands(env, seed=0), DatasetWriter(root, args.task, env, options), 5)
        env.close()
        for name, algo, overrides, extra in LEARNERS:
            seconds = []
            for threads in args.threads:
                torch.set_num_threads(threads)
                seconds.append(time_updates(args.task, algo, overrides, {**options, **extra}, root, args.updates))
                print(f"{name}, {threads} thread(s): {1000 * seconds[-1]:.1f} ms per update")
            rows.append((name, seconds))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    dqn = rows[0][1][0]
    first = "one torch thread" if args.threads[0] == 1 else f"{args.threads[0]} torch threads"
    lines = [f"Command: `{rerun_command('update_cost.py', args)}`. Machine: {machine()}.", "",
             f"{args.task}, random variant, sparse reward: {args.updates} gradient steps of each learner's own `train` "
             "after its buffer holds `learning_starts` env steps (BC's network architecture, half of every batch from 5 "
             f"expert demonstrations). × DQN's and the 50,000 updates at {first}.", "",
             "| learner | " + " | ".join(f"ms per update, {t} thread{'s' if t > 1 else ''}" for t in args.threads)
             + " | × DQN's | 50,000 updates, min |", "|---|" + "---:|" * (len(args.threads) + 2)]
    lines += [f"| {name} | " + " | ".join(f"{1000 * x:.1f}" for x in s) + f" | {s[0] / dqn:.1f} | {RUN_UPDATES * s[0] / 60:.0f} |"
              for name, s in rows]
    write_section("update_cost", "## Off-policy update cost (`benchmarks/update_cost.py`)\n\n" + "\n".join(lines))


if __name__ == "__main__":
    main()
