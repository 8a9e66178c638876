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
