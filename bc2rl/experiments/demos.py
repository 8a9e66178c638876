"""Demonstrations for experiments: the scripted expert standing in for an operator."""

from __future__ import annotations

import json
import shutil
from pathlib import Path


def record_demos(task: str, env_kwargs: dict, root: Path, episodes: int, seed: int = 0, noise: float = 0.0,
                 style: str = "precise") -> Path:
    """Record ``episodes`` expert demonstrations (seeds ``seed``, ``seed + 1``, ...; a random action
    with probability ``noise``; ``style`` as in :func:`bc2rl.envs.experts.make_expert`) into
    ``root``. A complete dataset recorded with the same settings is reused; an incomplete one, or
    one recorded otherwise, is recorded again."""
    from bc2rl.datasets.lerobot_io import DatasetWriter, open_dataset, read_sidecar
    from bc2rl.envs import make_env
    from bc2rl.teleop.recorder import ExpertCommands, expert_source, record

    root = Path(root)
    source = expert_source(noise, style, seed)
    if root.exists():
        try:
            sidecar = read_sidecar(root) or {}
            # as the sidecar holds them, in JSON: a variant's ranges are tuples here, lists there
            same = sidecar.get("source") == source and sidecar.get("env_kwargs") == json.loads(json.dumps(env_kwargs))
            if same and open_dataset(root).num_episodes == episodes:
                return root
        except Exception:  # noqa: BLE001  (unreadable or partial: record again)
            pass
        shutil.rmtree(root)
    env = make_env(task, **env_kwargs)
    try:
        writer = DatasetWriter(root, task, env, env_kwargs, source=source)
        record(env, ExpertCommands(env, noise=noise, seed=seed, style=style), writer, episodes, seed=seed)
    finally:
        env.close()
    return root
