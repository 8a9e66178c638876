"""Behaviour-cloning speed: training samples/s and seconds per epoch, beside dataset loading.

    python benchmarks/bc_speed.py [--task reach-valve] [--epochs 10]

Records expert datasets of 20 and 200 episodes (into a temporary folder), then times
``load_demonstrations`` (opening the LeRobot dataset and rebuilding observations and actions)
and ``train_policy`` with the default configuration (batch 32, the 2 × 400 actor) on one
CPU process.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import torch
from report import machine, write_section

from bc2rl.bc.trainer import BCConfig, load_demonstrations, train_policy
from bc2rl.datasets.lerobot_io import DatasetWriter
from bc2rl.envs import make_env
from bc2rl.teleop.recorder import ExpertCommands, record


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="reach-valve")
    ap.add_argument("--epochs", type=int, default=10)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bc_speed_"))
    rows = []
    try:
        for episodes in (20, 200):
            root = tmp / f"ds{episodes}"
            env = make_env(args.task)
            record(env, ExpertCommands(env, noise=0.1, seed=0), DatasetWriter(root, args.task, env, {}), episodes)
            env.close()
            t0 = time.perf_counter()
            demos, env = load_demonstrations(root, args.task)
            load_s = time.perf_counter() - t0
            cfg = BCConfig(epochs=args.epochs, patience=args.epochs + 1, eval_episodes=0)
            t0 = time.perf_counter()
            _, logs, _ = train_policy(demos, env, cfg)
            train_s = time.perf_counter() - t0
            env.close()
            n_train = len(demos.obs)
            per_epoch = train_s / len(logs)
            rows.append((episodes, len(demos.obs), load_s, per_epoch, len(logs) * n_train / train_s))
            print(f"{episodes} episodes, {len(demos.obs)} frames: load {load_s:.2f} s, {per_epoch:.3f} s/epoch, "
                  f"{rows[-1][4]:,.0f} samples/s")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    lines = [
        "## Behaviour-cloning speed (`benchmarks/bc_speed.py`)",
        "",
        f"Command: `python benchmarks/bc_speed.py --task {args.task} --epochs {args.epochs}`. Machine: {machine()}, "
        f"torch threads {torch.get_num_threads()}.",
        "Expert demonstrations (10 % random actions). Loading = opening the LeRobot dataset and rebuilding observations",
        "and actions; samples/s counts every frame of the dataset once per epoch (validation included) over the training time.",
        "",
        "| episodes | frames | loading, s | s per epoch | samples/s |",
        "|---:|---:|---:|---:|---:|",
    ]
    for episodes, frames, load_s, per_epoch, rate in rows:
        lines.append(f"| {episodes} | {frames:,} | {load_s:.2f} | {per_epoch:.3f} | {rate:,.0f} |")
    print("wrote", write_section("bc_speed", "\n".join(lines)))


if __name__ == "__main__":
    main()
