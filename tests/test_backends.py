"""The experiments' job backends: local processes and Ray (embedded, and a simulated two-node cluster)."""

import json
import sys

import pytest

from bc2rl.experiments.backends import BackendError, check_backend, run_jobs
from bc2rl.experiments.compare import CompareConfig, run_compare

ray = pytest.importorskip("ray")
# Under pytest-xdist every test here runs on one worker, one after the other: one Ray at a time on
# this machine (an embedded Ray of 2 CPUs, or the simulated cluster), never two starving each other.
pytestmark = [pytest.mark.xdist_group("ray"), pytest.mark.usefixtures("fast_bootstrap")]

TINY = dict(task="reach-valve", seeds=2, timesteps=256, eval_freq=128, eval_episodes=2, heldout_episodes=2,
            methods=("ppo",))


@pytest.fixture(autouse=True)
def _no_usage_stats(monkeypatch):
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")


@pytest.fixture(scope="module")
def _shut_ray_down_at_the_end():
    yield
    ray.shutdown()


def test_both_backends_run_every_job_in_order(_shut_ray_down_at_the_end):
    ray.shutdown()  # the first Ray run starts its own, and stops it
    for backend in ("local", "ray"):  # jobs are pickled by reference: a function workers can import
        jobs = run_jobs(pow, [(k, 2) for k in range(4)], backend=backend, workers=2)
        assert [j.value for j in jobs] == [0, 1, 4, 9] and [j.index for j in jobs] == [0, 1, 2, 3]
    assert not ray.is_initialized()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    # one running already: run_jobs joins it, and leaves it running
    assert all(j.node != "local" for j in run_jobs(pow, [(1, 2)], backend="ray", workers=1))
    assert ray.is_initialized()
    with pytest.raises(BackendError, match="unknown backend 'spark'"):
        check_backend("spark")
    with pytest.raises(BackendError, match="--ray-address goes with --backend ray"):
        check_backend("local", "127.0.0.1:6379")


def test_a_compare_on_a_two_node_cluster_matches_local_and_a_rerun_submits_nothing(tmp_path):
    from ray.cluster_utils import Cluster

    cfg = dict(TINY)  # the default preset: Ray's workers import the package afresh
    local = run_compare(CompareConfig(**cfg, workers=1), tmp_path / "local")
    ray.shutdown()  # no embedded Ray: run_jobs joins the cluster at its address
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    try:
        on_ray = run_compare(CompareConfig(**cfg, backend="ray", ray_address=cluster.address), tmp_path / "cmp")
        saved = json.loads((tmp_path / "cmp" / "results.json").read_text())
        again = run_compare(CompareConfig(**cfg, backend="ray", ray_address=cluster.address), tmp_path / "cmp")
    finally:
        ray.shutdown()
        cluster.shutdown()
    assert on_ray["jobs"]["backend"] == "ray" and on_ray["jobs"]["submitted"] == [0, 1]
    nodes = on_ray["jobs"]["nodes"]
    assert sorted(nodes) == ["0", "1"] and len(set(nodes.values())) == 2  # one seed on each node
    assert saved["jobs"]["nodes"] == nodes
    assert set(on_ray) == set(local) and set(on_ray["methods"]["ppo"]) == set(local["methods"]["ppo"])
    assert on_ray["methods"]["ppo"]["heldout"]["per_seed"] == local["methods"]["ppo"]["heldout"]["per_seed"]
    assert again["jobs"]["submitted"] == [] and again["methods"] == on_ray["methods"]


def test_bad_backends_are_refused_in_one_line(tmp_path, run_cli):
    import subprocess
    import sys
    from pathlib import Path

    cli = Path(__file__).resolve().parent.parent / "cli.py"
    first = True  # through cli.py in a process of its own; the rest in this one (the same entry point)
    for args, message in ((["--backend", "spark"], "unknown backend 'spark'"),
                          (["--ray-address", "10.0.0.1:6379"], "--ray-address goes with --backend ray")):
        for command in (["compare", "--task", "reach-valve", "--out", str(tmp_path / "c")],
                        ["map", "expert", "--task", "reach-valve", "--x", "valve_x:0:0.01:2", "--out", str(tmp_path / "m")]):
            r = subprocess.run([sys.executable, str(cli), *command, *args], capture_output=True, text=True) if first \
                else run_cli(*command, *args)
            first = False
            assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "c").exists()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signals and /proc are Linux's")
def test_local_workers_end_with_a_killed_parent(tmp_path):
    """A compare killed outright (SIGKILL, a closed session) leaves no pool worker running its jobs on."""
    import os
    import signal
    import subprocess
    import time

    pids = tmp_path / "pids"
    script = ("import os; from bc2rl.experiments.backends import run_jobs\n"
              f"run_jobs(os.system, [('echo $PPID >> {pids}; exec sleep 30',)] * 2, workers=2)\n")
    parent = subprocess.Popen([sys.executable, "-c", script])
    deadline = time.monotonic() + 60
    while (not pids.exists() or len(pids.read_text().split()) < 2) and time.monotonic() < deadline:
        time.sleep(0.2)
    workers = [int(p) for p in pids.read_text().split()]
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 20
    alive = workers
    while alive and time.monotonic() < deadline:
        alive = [p for p in workers if _running(p)]
        time.sleep(0.2)
    assert not alive, f"workers {alive} outlived their parent"


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False
