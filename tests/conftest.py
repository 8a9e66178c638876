"""Test-wide settings: headless, offline; under pytest-xdist, one thread per worker."""

import functools
import inspect
import os

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
if os.environ.get("PYTEST_XDIST_WORKER"):
    # The workers share the machine's cores: one thread each, for torch here and in the commands the
    # tests start (inherited). Two threads beside a busy core cost more than they gain: on 2 cores, a
    # 400 × 400 QR (PPO's orthogonal init) took 49 ms on 2 threads against 5 ms on 1.
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    # and where a test asks for more threads, they sleep while they wait instead of spinning on a
    # core another worker needs (the 2-thread pipeline check took 54 s of CPU spinning, 42 s passive)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import pytest

if os.environ.get("PYTEST_XDIST_WORKER"):
    import torch

    torch.set_num_threads(1)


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


@pytest.fixture
def fast_bootstrap(monkeypatch):
    """A tenth of the bootstrap replications (200 for the tables' intervals, 50 for the curves'
    bands) for the tests that run whole compares: they check what the tables, files and plots hold
    and how compares resume, not the intervals' precision (tests/test_evaluation.py checks the
    statistics at the full count). Saves ~7 s per compare."""
    _fewer_bootstrap_replications(monkeypatch)


@pytest.fixture(scope="module")
def fast_bootstrap_module():
    """:func:`fast_bootstrap` for a module's fixtures that run a compare."""
    with pytest.MonkeyPatch.context() as mp:
        _fewer_bootstrap_replications(mp)
        yield


def _fewer_bootstrap_replications(mp: pytest.MonkeyPatch) -> None:
    from bc2rl.experiments import stats

    mp.setattr(stats, "BOOTSTRAP_REPS", 200)
    curve = stats.iqm_curve
    mp.setattr(stats, "iqm_curve", lambda values, reps=50: curve(values, reps))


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


@pytest.fixture
def lerobot_scripts(monkeypatch):
    """For running LeRobot's scripts in this process (``script.main()`` with ``sys.argv`` set), as
    their entry points run them: the logging handlers they install (on streams the test's capture
    closes) are removed afterwards, and their arguments are parsed faster. draccus (LeRobot's
    parser) reads every config field's help from its class's source, and inspect.getsource parses
    the whole module again for each field (~8 s of CPU per script's arguments); here each class's
    source is read once. The parsed config is the same."""
    import logging
    import types

    from draccus.wrappers import docstring

    monkeypatch.setattr(docstring, "inspect", types.SimpleNamespace(getsource=_class_source, getmro=inspect.getmro))
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


@functools.cache
def _class_source(cls) -> str:
    return inspect.getsource(cls)


@pytest.fixture
def run_cli():
    """Run the command line in this process, as ``python cli.py ARGS`` would (the same entry point: one
    line on stderr and exit code 2 for a user error): ``run_cli(*args)`` gives a CompletedProcess. For the
    tests that check what a command says and leaves behind, not how its process behaves; it saves a
    Python start and the imports (~3-4 s of CPU) per call."""
    import subprocess
    import sys

    from typer.testing import CliRunner

    from bc2rl.cli import main
    from bc2rl.cli.common import console, err_console

    def _run(*args, env: dict | None = None) -> subprocess.CompletedProcess:
        """``env``: environment variables to set (or, as None, unset) while it runs."""
        argv = [str(a) for a in args]
        # 80 columns, as rich gives a command whose output is not a terminal, unless env says otherwise;
        # the command line's consoles read COLUMNS once, when bc2rl.cli.common is imported
        env = {"COLUMNS": "80", **(env or {})}
        widths = [c.width for c in (console, err_console)]
        for c in (console, err_console):
            c.width = int(env["COLUMNS"])
        with CliRunner().isolation(env=env) as (out, err, _):
            try:
                main(argv)
                code = 0
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else int(e.code is not None)
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                for c, width in zip((console, err_console), widths):
                    c.width = width
            stdout, stderr = out.getvalue().decode(), err.getvalue().decode()  # closed on leaving
        return subprocess.CompletedProcess(["cli.py", *argv], code, stdout, stderr)

    return _run
