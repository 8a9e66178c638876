"""Test-wide settings: headless, offline."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest


@pytest.fixture
def make():
    """Make bc2rl envs by task name; closes them at the end of the test."""
    from bc2rl.envs import make_env

    envs = []

    def _make(task: str, **kwargs):
        env = make_env(task, **kwargs)
        envs.append(env)
        return env

    yield _make
    for env in envs:
        env.close()


@pytest.fixture(scope="session")
def expert_dataset(tmp_path_factory):
    """Record (once per session) an expert dataset: ``expert_dataset(task, episodes, noise=0, camera=None)``."""
    from bc2rl.datasets.lerobot_io import DatasetWriter
    from bc2rl.envs import make_env
    from bc2rl.teleop.recorder import ExpertCommands, record

    cache = {}

    def _dataset(task: str, episodes: int, noise: float = 0.0, camera=None, variant: str = "thesis"):
        key = (task, episodes, noise, camera, variant)
        if key not in cache:
            from bc2rl.envs import get_task

            kwargs = get_task(task).env_kwargs(variant)
            root = tmp_path_factory.mktemp("datasets") / f"{task}_{episodes}"
            env = make_env(task, **kwargs)
            try:
                writer = DatasetWriter(root, task, env, kwargs, camera=camera,
                                       source={"source": "expert", "noise": noise, "style": "precise", "seed": 0})
                record(env, ExpertCommands(env, noise=noise, seed=0), writer, episodes, seed=0, camera=camera)
            finally:
                env.close()
            cache[key] = root
        return cache[key]

    return _dataset
