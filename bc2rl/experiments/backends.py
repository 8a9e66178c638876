"""Where an experiment's independent jobs run: a local process pool (the default) or Ray.

One job function serves both: ``run_jobs(fn, jobs)`` calls ``fn(*args)`` for each job's args, one
CPU and one torch thread each, and hands each result over as it finishes. ``local`` spawns up to
``workers`` processes on this machine (or runs the jobs in this process when ``workers`` is 1);
``ray`` joins the cluster at ``address`` (or ``RAY_ADDRESS``), or starts an embedded Ray on this
machine when there is none: nothing to start by hand. Ray is imported only here, with its usage
statistics and dashboard off and its workers' output kept out of the terminal. The jobs must make
their own writes safe to repeat (Ray retries a job whose worker died): compare's runs write
``done.json`` atomically and start a crashed run afresh.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context

from bc2rl.processes import die_with_parent

BACKENDS = ("local", "ray")


class BackendError(Exception):
    """A backend that cannot run as asked; the message says why and what to do."""


@dataclass
class JobResult:
    index: int  # the job's position in the list given to run_jobs
    value: object
    node: str  # where it ran: "local", or the Ray node's id


def check_backend(backend: str, address: str | None = None) -> None:
    if backend not in BACKENDS:
        raise BackendError(f"unknown backend {backend!r}: choose {' or '.join(BACKENDS)}")
    if address and backend != "ray":
        raise BackendError("--ray-address goes with --backend ray")


def _one_thread(fn: Callable, args: tuple):
    import torch

    torch.set_num_threads(1)  # one CPU per job
    return fn(*args)


def _ray_job(fn: Callable, args: tuple):
    import ray

    return _one_thread(fn, args), ray.get_runtime_context().get_node_id()


def run_jobs(fn: Callable, jobs: Sequence[tuple], backend: str = "local", workers: int = 0,
             address: str | None = None, on_done: Callable[[JobResult], None] | None = None) -> list[JobResult]:
    """Run ``fn(*args)`` for every ``args`` in ``jobs``; the results in job order. ``workers``
    (local; 0: one per core) caps the parallel processes; Ray gives each job one CPU."""
    check_backend(backend, address)
    results: list[JobResult] = []

    def done(r: JobResult) -> None:
        results.append(r)
        if on_done:
            on_done(r)

    if not jobs:
        return []
    if backend == "ray":
        _run_ray(fn, jobs, workers, address, done)
    else:
        workers = workers or min(len(jobs), os.cpu_count() or 1)
        if workers <= 1:
            for i, args in enumerate(jobs):
                done(JobResult(i, _one_thread(fn, args), "local"))
        else:
            with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                                     initializer=die_with_parent) as pool:  # no orphans if this process is killed
                futures = {pool.submit(_one_thread, fn, args): i for i, args in enumerate(jobs)}
                for fut in as_completed(futures):
                    done(JobResult(futures[fut], fut.result(), "local"))
    return sorted(results, key=lambda r: r.index)


def _run_ray(fn: Callable, jobs: Sequence[tuple], workers: int, address: str | None, done) -> None:
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError:
        raise BackendError("--backend ray needs Ray: pip install 'ray>=2.40,<3'") from None
    address = address or os.environ.get("RAY_ADDRESS")
    started = not ray.is_initialized()
    if started:
        options = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        try:
            if address:
                ray.init(address=address, **options)
            else:  # embedded: this machine only, as many CPUs as asked for
                ray.init(num_cpus=workers or os.cpu_count() or 1, **options)
        except ConnectionError as e:
            raise BackendError(f"no Ray cluster at {address}: start one with `ray start --head`, "
                               f"or drop --ray-address for an embedded Ray ({e})") from None
    try:
        remote = ray.remote(num_cpus=1, max_retries=2)(_ray_job)
        pending = {remote.remote(fn, tuple(args)): i for i, args in enumerate(jobs)}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                value, node = ray.get(ref)
                done(JobResult(pending.pop(ref), value, node))
    finally:
        if started:
            ray.shutdown()
