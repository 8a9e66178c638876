"""Training one of LeRobot's policies on a bc2rl dataset with LeRobot's own ``lerobot-train``.

:func:`train_command` is the command line (docs/guide/datasets.md shows the same one), :func:`train_policy`
runs it in a subprocess, offline and on the CPU, and returns its wall time; the policy is then in
``OUT/checkpoints/last/pretrained_model``, which ``cli.py eval`` and ``lerobot-eval`` open.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from bc2rl.processes import die_with_parent

#: LeRobot policy types bc2rl trains as baselines.
POLICY_TYPES: tuple[str, ...] = ("diffusion", "act")
#: Settings that make each policy train and act in reasonable time on a CPU (LeRobot's defaults
#: are sized for a GPU: Diffusion's default U-Net denoises in 100 steps, ACT acts in 100-step chunks). ``steps`` and ``batch_size`` are lerobot-train's; the rest are ``--policy.*`` options.
CPU_SETTINGS: dict[str, dict] = {
    "diffusion": {"steps": 3000, "batch_size": 64, "down_dims": [64, 128, 256], "num_inference_steps": 10},
    "act": {"steps": 3000, "batch_size": 64, "dim_model": 128, "dim_feedforward": 512, "chunk_size": 16,
            "n_action_steps": 8},
}


class LeRobotTrainError(Exception):
    """lerobot-train failed; the message says where its log is."""


def _arg(value) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (list, tuple)):
        return json.dumps(list(value), separators=(",", ":"))
    return str(value)


def train_command(dataset: Path | str, out: Path | str, policy: str = "diffusion", seed: int = 0,
                  settings: dict | None = None) -> list[str]:
    """The ``lerobot-train`` arguments (after the program) that train ``policy`` on ``dataset`` into
    ``out``: offline, on the CPU, no evaluation during training (bc2rl evaluates), one checkpoint at
    the end; ``settings`` update :data:`CPU_SETTINGS`."""
    if policy not in POLICY_TYPES:
        raise ValueError(f"unknown LeRobot policy {policy!r}: choose one of {', '.join(POLICY_TYPES)}")
    opts = {**CPU_SETTINGS[policy], **(settings or {})}
    steps, batch = int(opts.pop("steps")), int(opts.pop("batch_size"))
    dataset = Path(dataset)
    return [f"--dataset.repo_id=local/{dataset.name}", f"--dataset.root={dataset}", f"--policy.type={policy}",
            "--policy.device=cpu", "--policy.push_to_hub=false",
            *(f"--policy.{k}={_arg(v)}" for k, v in opts.items()),
            f"--steps={steps}", f"--batch_size={batch}", f"--save_freq={steps}", "--eval_freq=0",
            f"--log_freq={max(1, steps // 20)}", "--num_workers=0", "--wandb.enable=false", f"--seed={seed}",
            f"--output_dir={out}"]


def check_trainable(dataset: Path | str) -> None:
    """Refuse a dataset LeRobot's policies cannot train on: LeRobot 0.4.4 stores a one-value
    feature as a scalar, and Diffusion and ACT then fail to stack it with the others."""
    info = Path(dataset) / "meta" / "info.json"
    if not info.exists():
        raise LeRobotTrainError(f"{dataset} is not a LeRobot dataset (no meta/info.json)")
    features = json.loads(info.read_text())["features"]
    for key in ("observation.state", "observation.environment_state"):
        if key in features and list(features[key]["shape"]) == [1]:
            raise LeRobotTrainError(f"{dataset}'s {key} has one value, which LeRobot 0.4.4 reads as a scalar that its "
                                    "policies cannot take (the thesis push-valve and turn-valve observe only the "
                                    "valve's progress): record with --variant random, which observes the valve's pose too")


def train_policy(dataset: Path | str, out: Path | str, policy: str = "diffusion", seed: int = 0,
                 settings: dict | None = None, overwrite: bool = False, threads: int | None = None) -> float:
    """Run ``lerobot-train`` (its log in ``OUT.log``); return its wall time in seconds.

    ``out`` must not exist unless ``overwrite`` (then it is replaced: lerobot-train cannot resume a
    run without its last checkpoint). It computes on ``threads`` threads (default: as many as torch
    uses here, one inside a compare job; more threads than cores slow it down many times over)."""
    import torch

    dataset = Path(dataset).resolve()  # train_config.json records it: cli.py eval finds it from any folder
    check_trainable(dataset)
    out = Path(out)
    if out.exists():
        if not overwrite:
            raise FileExistsError(f"{out} exists: pass another output folder, or overwrite")
        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    log = out.with_name(out.name + ".log")
    cmd = [sys.executable, "-m", "lerobot.scripts.lerobot_train",
           *train_command(dataset, out, policy, seed, settings)]
    threads = str(threads or torch.get_num_threads())
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": threads,
           "MKL_NUM_THREADS": threads}
    start = time.perf_counter()
    with log.open("w") as f:
        code = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env, preexec_fn=die_with_parent).returncode
    wall = time.perf_counter() - start
    if code != 0:
        raise LeRobotTrainError(f"lerobot-train exited with code {code}: see {log}")
    return wall
